"""How greedy tabular soccer trials end, and which time-outs are two-state cycles (issue 12).

For each run folder (a ``qlearn_shoot_lem`` run, e.g. one of ``soccer_lem_probe.py``'s), its
final table plays ``--trials`` greedy trials from arbitrary starts (mission 1) on evaluation
seeds. A time-out counts as a cycle when its last ``--tail`` actions visit only two
(state, action) pairs: the robot flips between two states, each action lasting one primitive
or a few, until the time limit. For the states of each cycle it keeps their decoded bins, their
visit counts and the spread of their action values.

Writes ``benchmarks/results/NAME.json`` with ``summary``: variant (``PARENT/VARIANT`` of the run
folders ``PARENT/VARIANT_seedN``) -> ``scored``, ``out``, ``timeout``, ``cycles`` (% of trials)
and ``cycle_primitives`` (mean primitives per action in the cycles), and
``controller_agreement`` (% of the greedy actions that the true-state controller of
``reverie.envs.soccer_controller`` would also take there) -> per-seed values.

Usage::

    .venv/bin/python benchmarks/soccer_cycles.py RUN_DIR... --trials 40 --name soccer_cycles
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.envs import ExplorationType, set_exploration_type

from reverie.algos.tabular import BALL_GOAL, design_state, make_soccer_env
from reverie.envs.soccer_controller import shoot_action
from reverie.modules.qtable import BoltzmannPolicy, QTable
from reverie.pipeline.checkpoint import load_checkpoint
from reverie.pipeline.evaluate import eval_seed
from reverie.transforms.vision import DiscretizeState

RESULTS = Path(__file__).parent / "results"


def trials(run: Path, count: int, tail: int) -> dict:
    """Play ``count`` greedy trials of the run's final table; classify how each ended."""
    cfg = OmegaConf.load(run / "config.yaml")
    ckpt = load_checkpoint(run)
    table, visits = ckpt["tables"]["main"], ckpt["tables"]["main_visits"]
    q = QTable(table.shape[0], table.shape[1], in_keys=[BALL_GOAL])
    q.table.data.copy_(table)
    policy = TensorDictSequential(q, BoltzmannPolicy(table.shape[1]))
    design = design_state(str(cfg.algo.design), cfg.env)
    bins = DiscretizeState(**{"objects": ("ball", "goal"), **design})
    env = make_soccer_env(
        cfg.env,
        (BALL_GOAL,),
        seed=eval_seed(int(cfg.seed)),
        max_repeats=int(cfg.algo.max_repeats),
        design=design,
        mission=1.0,
    )
    torch.manual_seed(int(cfg.seed))
    ends = {"scored": 0, "out": 0, "timeout": 0, "cycles": 0}
    primitives, examples, agree, steps = [], [], 0, 0
    for _ in range(count):
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            ro = env.rollout(int(cfg.eval_max_steps), policy, break_when_any_done=True)
        # how often the greedy table picks what the true-state controller would
        taken = ro["action"].float().argmax(-1).reshape(-1).tolist()
        agree += sum(a == shoot_action(s) for a, s in zip(taken, ro["state"].unbind(0)))
        steps += len(taken)
        if bool(ro["next", "scored"].any()):
            ends["scored"] += 1
            continue
        if bool(ro["next", "terminated"][-1].any()):
            ends["out"] += 1
            continue
        ends["timeout"] += 1
        states = ro[BALL_GOAL].reshape(-1).tolist()[-tail:]
        actions = ro["action"].float().argmax(-1).reshape(-1).tolist()[-tail:]
        pairs = set(zip(states, actions))
        if len(pairs) <= 2:
            ends["cycles"] += 1
            primitives += ro["next", "repeats"].reshape(-1)[-tail:].tolist()
            if len(examples) < 3:
                examples.append(
                    [
                        {
                            "state": s,
                            "bins": {k: list(v) for k, v in bins.decode(s).items()},
                            "action": a,
                            "visits": float(visits[s]),
                            "values": [float(v) for v in table[s]],
                        }
                        for s, a in sorted(pairs)
                    ]
                )
    env.close()
    share = {k: 100.0 * v / count for k, v in ends.items()}
    share["cycle_primitives"] = statistics.mean(primitives) if primitives else float("nan")
    share["controller_agreement"] = 100.0 * agree / max(steps, 1)
    return {"summary": share, "examples": examples}


def summarise(runs: dict) -> dict[str, dict[str, list[float]]]:
    """Variant (the run folder's name without ``_seedN``) -> metric -> per-seed values."""
    out: dict[str, dict[str, list[float]]] = {}
    for label in sorted(runs):
        variant = label.rsplit("_seed", 1)[0]
        for metric, value in runs[label]["summary"].items():
            out.setdefault(variant, {}).setdefault(metric, []).append(value)
    return out


def main() -> None:
    """Classify the trial ends of every run folder given; write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run folders")
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--tail", type=int, default=12, help="actions that make a cycle")
    parser.add_argument("--name", default="soccer_cycles")
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = RESULTS / f"{args.name}.json"
    kept = json.loads(path.read_text()) if path.exists() else {"runs": {}}
    for run in args.runs:
        label = f"{run.parent.name}/{run.name}"
        kept["runs"][label] = trials(run, args.trials, args.tail)
        kept.update(
            command="python benchmarks/soccer_cycles.py DIR... "
            + " ".join(a for a in sys.argv[1:] if Path(a) not in args.runs),
            date=date.today().isoformat(),
            machine=f"{platform.machine()}, 1 torch thread",
            budget={"trials": args.trials, "tail_actions": args.tail, "mission": 1.0},
            summary=summarise(kept["runs"]),
        )
        path.write_text(json.dumps(kept, indent=1))
        print(label, json.dumps(kept["runs"][label]["summary"]), flush=True)


if __name__ == "__main__":
    main()
