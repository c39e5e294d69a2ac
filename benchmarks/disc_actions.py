"""Does a Dreamer + AIL run's state-action discriminator judge the action, or only the state?

For each run folder, the run's own expert demonstrations are filtered through its world model
(posterior states, as the discriminator's expert samples are made). At every expert step whose
next action is a move, the discriminator scores the state with each of the four moves in turn.
It reports how often the expert's own move scores highest (chance: 0.25) and the spread of the
four logits. A discriminator that ignores the action gives the expert's move no edge, and then
the actor is rewarded for the state it reaches, not for the move it takes there.

    python benchmarks/disc_actions.py RUN_DIR [RUN_DIR ...] --steps 1500

With ``--fresh N`` it asks instead whether the run's model states let a discriminator judge the
move at all: fresh discriminators of each head (``concat``, ``per_action``, with and without
standardised inputs) train for N steps on the first three quarters of the expert's steps, with
the expert's move as the positive and another of its moves as the negative (as
``disc_action_negatives`` draws them), at the run's learning rate and gradient penalty. It
reports how often the expert's move ranks first on the last quarter.

    python benchmarks/disc_actions.py RUN_DIR --steps 4000 --fresh 1000

With ``--turns`` it asks whether a Circle run's discriminator rewards the loop's pattern (after
a move, the same move or a clockwise turn: 96% of the expert's pairs) and whether the actor
follows it. On the expert's states, on the agent's own replay states (its last 1500 steps in
one env) and on states imagined from those, it reports D's favourite of the four moves
relative to the move just made (``same``, ``cw``, ``reverse``, ``ccw``), the same for the
agent's and the actor's own moves, the spread of D's four logits and the return scale that
divides every advantage.

    python benchmarks/disc_actions.py RUN_DIR --steps 3000 --turns
"""

from __future__ import annotations

import argparse

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import OneHot

from reverie.algos.dreamer import (
    STORED,
    build_dreamer,
    expert_sequences,
    other_action_negatives,
)
from reverie.data.demos import load_demos
from reverie.envs.crafter import ACTIONS
from reverie.losses.ail import DiscriminatorLoss
from reverie.modules.discriminator import make_discriminator
from reverie.pipeline.checkpoint import load_checkpoint

MOVES = [ACTIONS.index(n) for n in ("move_left", "move_right", "move_up", "move_down")]


@torch.no_grad()
def expert_states(run: str, steps: int, with_discriminator: bool = True):
    """The run's config, parts, and the expert's states each paired with its next action."""
    ckpt = load_checkpoint(run)
    cfg = OmegaConf.create(ckpt["config"])
    if not cfg.algo.disc_action:
        raise ValueError(f"{run}: its discriminator does not see the action (disc_action false).")
    parts = build_dreamer(cfg.algo, OneHot(len(ACTIONS), dtype=torch.bool), image_size=cfg.env.size)
    parts.world_model.load_state_dict(ckpt["world_model"])
    if with_discriminator:
        parts.discriminator.load_state_dict(ckpt["discriminator"])
    rows = expert_sequences(load_demos(f"{run}/demos"), first_step=cfg.algo.expert_first_step)
    rows = rows[: steps + 1].select(*STORED).reshape(1, -1)
    rows.set("action", rows.get("action").float())
    nxt = parts.world_model(rows).get("next")
    # the state after action t is judged with action t + 1, as the loop pairs them
    states = nxt.select("deter", "stoch")[0, :-1]
    taken = rows.get("action")[0, 1:].argmax(-1)
    return ckpt, cfg, parts, states, taken


@torch.no_grad()
def move_logits(disc, states, n_actions: int = len(ACTIONS)) -> torch.Tensor:
    """``disc``'s logit of each of the four moves at every state: ``(N, 4)``."""
    logits = []
    for move in MOVES:
        action = torch.zeros(states.shape[0], n_actions)
        action[:, move] = 1.0
        scored = disc(states.clone().set("action", action))
        logits.append(scored.get("discriminator_logit").reshape(-1))
    return torch.stack(logits, -1)


def ranked_first(logits: torch.Tensor, taken: torch.Tensor) -> float:
    """How often the expert's move has the highest of the four logits, over its moves."""
    is_move = torch.isin(taken, torch.tensor(MOVES))
    best = torch.tensor(MOVES)[logits.argmax(-1)]
    return float((best == taken)[is_move].float().mean())


def fresh(run: str, steps: int, updates: int, seed: int = 0) -> dict[str, float]:
    """Expert move ranked first on held-out steps by fresh discriminators of each head."""
    _, cfg, parts, states, taken = expert_states(run, steps, with_discriminator=False)
    algo = cfg.algo
    n = states.shape[0]
    train, test = torch.arange(int(0.75 * n)), torch.arange(int(0.75 * n), n)
    expert = states.clone().set("action", torch.nn.functional.one_hot(taken, len(ACTIONS)).float())
    size = parts.world_model.rssm.feature_size
    out = {"expert_steps": n, "updates": updates, "disc_lr": float(algo.disc_optim.lr)}
    for head, normalize in (
        ("concat", False),
        ("concat", True),
        ("per_action", False),
        ("per_action", True),
    ):
        torch.manual_seed(seed)
        per_action = head == "per_action"
        disc = make_discriminator(
            ["deter", "stoch", "action"],
            size + (0 if per_action else len(ACTIONS)),
            hidden=algo.disc_hidden,
            depth=algo.disc_layers,
            actions=len(ACTIONS) if per_action else 0,
            normalize=normalize,
        )
        loss = DiscriminatorLoss(disc, gradient_penalty=algo.gradient_penalty)
        optim = torch.optim.Adam(disc.parameters(), lr=algo.disc_optim.lr)
        for _ in range(updates):
            batch = expert[train[torch.randint(len(train), (256,))]]
            sample = TensorDict(
                expert=batch, policy=other_action_negatives(batch, 256), batch_size=[]
            )
            optim.zero_grad()
            loss(sample)["loss_discriminator"].backward()
            optim.step()
        held_out = states[test]
        name = f"{head}{'_standardised' if normalize else ''}"
        out[name] = ranked_first(move_logits(disc, held_out), taken[test])
        print(run, name, out[name], flush=True)
    return out


def _linear_probe(x: torch.Tensor, y: torch.Tensor, split: int, steps: int = 1500) -> float:
    """Held-out accuracy of softmax regression from ``x`` to the labels ``y``."""
    x = (x - x[:split].mean(0)) / (x[:split].std(0) + 1e-6)
    lin = torch.nn.Linear(x.shape[1], len(ACTIONS))
    optim = torch.optim.Adam(lin.parameters(), lr=1e-2)
    with torch.enable_grad():
        for _ in range(steps):
            loss = torch.nn.functional.cross_entropy(lin(x[:split]), y[:split])
            optim.zero_grad()
            (loss + 1e-4 * lin.weight.pow(2).sum()).backward()
            optim.step()
    return float((lin(x[split:]).argmax(-1) == y[split:]).float().mean())


@torch.no_grad()
def probe(run: str, steps: int, seed: int = 0) -> dict[str, float]:
    """Does the model state hold the last and the next move? Linear probes, held-out accuracy."""
    torch.manual_seed(seed)
    ckpt, cfg, parts, states, taken = expert_states(run, steps, with_discriminator=False)
    rows = expert_sequences(load_demos(f"{run}/demos"), first_step=cfg.algo.expert_first_step)
    last = rows.get("action")[: states.shape[0]].float().argmax(-1).reshape(-1)
    deter, stoch = states.get("deter"), states.get("stoch").flatten(1)
    split = int(0.75 * states.shape[0])
    one_hot = torch.nn.functional.one_hot(last, len(ACTIONS)).float()
    return {
        "frames": int(ckpt["frames"]),
        "expert_steps": int(states.shape[0]),
        "deter_to_last_move": _linear_probe(deter, last, split),
        "stoch_to_last_move": _linear_probe(stoch, last, split),
        "state_to_next_move": _linear_probe(torch.cat([deter, stoch], -1), taken, split),
        "last_move_to_next_move": _linear_probe(one_hot, taken, split),
    }


# the loop's headings in clockwise order: a turn is the step from one to the next
CLOCKWISE = [ACTIONS.index(n) for n in ("move_right", "move_down", "move_left", "move_up")]
TURNS = ("same", "cw", "reverse", "ccw")


def turn_shares(chosen: torch.Tensor, last: torch.Tensor) -> dict[str, float]:
    """Shares of ``chosen`` moves relative to the ``last`` move, over pairs of two moves."""
    heading = {m: i for i, m in enumerate(CLOCKWISE)}
    keep = [
        i
        for i, (c, p) in enumerate(zip(chosen.tolist(), last.tolist()))
        if c in heading and p in heading
    ]
    if not keep:
        return dict.fromkeys(TURNS, float("nan"))
    rel = torch.tensor([(heading[int(chosen[i])] - heading[int(last[i])]) % 4 for i in keep])
    return {name: float((rel == k).float().mean()) for k, name in enumerate(TURNS)}


def favourite(logits: torch.Tensor) -> torch.Tensor:
    """The action index of the highest of the four move logits (columns in MOVES order)."""
    return torch.tensor(MOVES)[logits.argmax(-1)]


@torch.no_grad()
def turns(run: str, steps: int, agent_steps: int = 1500) -> dict[str, object]:
    """D's favourite move and the agent's own, relative to the last move, in three state sets."""
    ckpt, cfg, parts, states, taken = expert_states(run, steps)
    parts.behaviour.load_state_dict(ckpt["behaviour"])
    rows = expert_sequences(load_demos(f"{run}/demos"), first_step=cfg.algo.expert_first_step)
    last = rows.get("action")[: states.shape[0]].float().argmax(-1).reshape(-1)
    out: dict[str, object] = {"frames": int(ckpt["frames"])}
    out["expert_own"] = turn_shares(taken, last)
    out["d_at_expert_states"] = turn_shares(
        favourite(move_logits(parts.discriminator, states)), last
    )
    # the agent's replay is time-major, one row per env per step: env 0 is every num_envs-th
    replay = TensorDict.load_memmap(f"{run}/buffer")
    envs, end = int(cfg.env.num_envs or 1), int(ckpt["frames"])
    stream = replay[end - envs * agent_steps : end : envs].select(*STORED).reshape(1, -1)
    stream.set("action", stream.get("action").float())
    own = stream.get("action")[0].argmax(-1)
    agent = parts.world_model(stream).get("next").select("deter", "stoch")[0, :-1]
    out["agent_own"] = turn_shares(own[1:], own[:-1])
    out["d_at_agent_states"] = turn_shares(
        favourite(move_logits(parts.discriminator, agent)), own[:-1]
    )
    # imagination from the agent's states, as the actor learns it (step 0 is real)
    imagined = parts.behaviour.imagine(agent[torch.randperm(agent.shape[0])[:256]])
    acts = imagined.get("action").argmax(-1)
    dreamt = imagined[:, 1:-1].select("deter", "stoch").reshape(-1)
    logits = move_logits(parts.discriminator, dreamt)
    before = acts[:, :-2].reshape(-1)
    out["d_at_imagined_states"] = turn_shares(favourite(logits), before)
    out["actor_in_imagination"] = turn_shares(acts[:, 1:-1].reshape(-1), before)
    out["d_logit_spread_of_four_imagined"] = float(logits.std(-1).mean())
    behaviour = parts.behaviour
    out["return_scale"] = float(behaviour.return_high - behaviour.return_low)
    return out


@torch.no_grad()
def judge(run: str, steps: int) -> dict[str, float]:
    """Rank of the expert's move among the four, and the logits' spread, on ``steps`` steps."""
    ckpt, cfg, parts, states, taken = expert_states(run, steps)
    logits = move_logits(parts.discriminator, states)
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
    parser.add_argument(
        "--fresh", type=int, default=0, help="train fresh discriminators for this many updates"
    )
    parser.add_argument(
        "--turns", action="store_true", help="D's and the agent's moves relative to the last move"
    )
    parser.add_argument("--probe", action="store_true", help="linear probes for the moves")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        if args.probe:
            print(run, probe(run, args.steps), flush=True)
        elif args.turns:
            print(run, turns(run, args.steps), flush=True)
        elif args.fresh:
            print(run, fresh(run, args.steps, args.fresh), flush=True)
        else:
            print(run, judge(run, args.steps), flush=True)


if __name__ == "__main__":
    main()
