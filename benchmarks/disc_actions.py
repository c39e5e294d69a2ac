"""Does a Dreamer + AIL run's state-action discriminator judge the action, or only the state?

For each run folder, the run's own expert demonstrations are filtered through its world model
(posterior states, as the discriminator's expert samples are made). At every expert step whose
next action is a move, the discriminator scores the state with each of the four moves in turn.
It reports how often the expert's own move scores highest (chance: 0.25) and the spread of the
four logits. A discriminator that ignores the action gives the expert's move no edge, and then
the actor is rewarded for the state it reaches, not for the move it takes there.

    python benchmarks/disc_actions.py RUN_DIR [RUN_DIR ...] --steps 1500
"""

from __future__ import annotations

import argparse

import torch
from omegaconf import OmegaConf
from torchrl.data import OneHot

from reverie.envs.crafter import ACTIONS
from reverie.pipeline.checkpoint import load_checkpoint
from reverie.pipeline.demos import load_demos
from reverie.pipeline.dreamer import STORED, build_dreamer, expert_sequences

MOVES = [ACTIONS.index(n) for n in ("move_left", "move_right", "move_up", "move_down")]


@torch.no_grad()
def judge(run: str, steps: int) -> dict[str, float]:
    """Rank of the expert's move among the four, and the logits' spread, on ``steps`` steps."""
    ckpt = load_checkpoint(run)
    cfg = OmegaConf.create(ckpt["config"])
    if not cfg.algo.disc_action:
        raise ValueError(f"{run}: its discriminator does not see the action (disc_action false).")
    spec_size = len(ACTIONS)
    parts = build_dreamer(cfg.algo, OneHot(spec_size, dtype=torch.bool), image_size=cfg.env.size)
    parts.world_model.load_state_dict(ckpt["world_model"])
    parts.discriminator.load_state_dict(ckpt["discriminator"])
    rows = expert_sequences(load_demos(f"{run}/demos"), first_step=cfg.algo.expert_first_step)
    rows = rows[: steps + 1].select(*STORED).reshape(1, -1)
    rows.set("action", rows.get("action").float())
    nxt = parts.world_model(rows).get("next")
    # the state after action t is judged with action t + 1, as the loop pairs them
    states = nxt.select("deter", "stoch")[0, :-1]
    taken = rows.get("action")[0, 1:].argmax(-1)
    logits = []
    for move in MOVES:
        action = torch.zeros(states.shape[0], spec_size)
        action[:, move] = 1.0
        scored = parts.discriminator(states.clone().set("action", action))
        logits.append(scored.get("discriminator_logit").reshape(-1))
    logits = torch.stack(logits, -1)
    is_move = torch.isin(taken, torch.tensor(MOVES))
    best = torch.tensor(MOVES)[logits.argmax(-1)]
    column = torch.tensor([MOVES.index(int(a)) if int(a) in MOVES else 0 for a in taken])
    own = logits.gather(-1, column.unsqueeze(-1)).squeeze(-1)
    return {
        "frames": int(ckpt["frames"]),
        "task": str(cfg.algo.task),
        "expert_moves": int(is_move.sum()),
        "expert_move_ranked_first": float((best == taken)[is_move].float().mean()),
        "logit_of_expert_move": float(own[is_move].mean()),
        "logit_mean_of_four": float(logits[is_move].mean()),
        "logit_spread_of_four": float(logits[is_move].std(-1).mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--steps", type=int, default=1500, help="expert steps scored per run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        print(run, judge(run, args.steps), flush=True)


if __name__ == "__main__":
    main()
