"""Tabular Q-learning on the RoboCup shooting task: the paper's Table 1, Table 2 and Fig. 10.

For each seed it runs, through :func:`reverie.pipeline.tabular.train_qlearn` on the
rendering-free env (blobs from the camera geometry):

- ``grid_lem``: the hand-designed ball-goal states, with Learning from Easy Missions;
- ``grid_nolem``: the same from arbitrary starts throughout (Fig. 10's "without LEM");
- ``actions``: the action-based states (grid learned for half the budget, cells merged by their
  greedy action, then learned again) with LEM;
- ``avoid``: the keeper-avoiding table on the keeper states (gamma 0.1);
- ``sum``, ``switch``: the coordinations of ``grid_lem``'s Q_g and ``avoid``'s Q_k, evaluated;
- ``learn``: a new table on the combined state from Q_g + Q_k, with the keeper scheduled
  still -> half -> full speed;
- ``only Q_g``: ``grid_lem``'s table playing against the keeper.

Writes ``benchmarks/results/soccer_qlearn.json`` and ``soccer_qlearn_lem.png``.

Usage::

    nice .venv/bin/python benchmarks/soccer_qlearn.py --seeds 0 1 2 --frames 4000 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import statistics
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential

from reverie.modules.qtable import BoltzmannPolicy, QTable
from reverie.pipeline.checkpoint import load_checkpoint
from reverie.pipeline.config import QLearnConfig, RunConfig, SoccerEnvConfig
from reverie.pipeline.recorder import MetricsCSV
from reverie.pipeline.tabular import BALL_GOAL, evaluate_soccer, make_soccer_env, train_qlearn

RESULTS = Path(__file__).parent / "results"


def _cfg(run_dir: Path, seed: int, frames: int, eval_episodes: int, env=None, **algo):
    env = env or {}
    cfg = OmegaConf.structured(
        RunConfig(env=SoccerEnvConfig(render=False, **env), algo=QLearnConfig(**algo))
    )
    over = {
        "seed": seed,
        "total_frames": frames,
        "eval_every": max(frames // 4, 1),
        "eval_episodes": eval_episodes,
        "eval_max_steps": 40,
        "checkpoint_every": 0,
        "run_dir": str(run_dir),
        "collector": {"frames_per_batch": 10},
        "logger": {"log_every": max(frames // 10, 1), "video": False, "progress": False},
    }
    return OmegaConf.merge(cfg, over)


def _final(run: Path) -> dict[str, float]:
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("eval/success_rate")]
    return {k: float(v) for k, v in rows[-1].items() if k.startswith("eval/") and v != ""}


def _curve(run: Path) -> list[tuple[int, float]]:
    rows = MetricsCSV(run / "metrics.csv").rows
    return [
        (int(r["frames"]), float(r["eval/success_rate"]))
        for r in rows
        if r.get("eval/success_rate")
    ]


def _primitive_steps(run: Path) -> float:
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("train/primitive_steps")]
    return float(rows[-1]["train/primitive_steps"]) if rows else float("nan")


def run_seed(args: tuple[int, int, int, str]) -> dict:
    """All runs of one seed; returns their final evaluations and curves."""
    seed, frames, episodes, root = args
    torch.set_num_threads(1)
    root = Path(root) / f"seed{seed}"
    out: dict = {"seed": seed}
    t0 = time.perf_counter()
    lem = {"lem": True, "lem_window": 20, "lem_threshold": 0.5, "temperature_frames": frames}
    plain = {"temperature_frames": frames}
    specs = {
        "grid_lem": ({}, lem, frames),
        "grid_nolem": ({}, plain, frames),
        "actions": ({}, {**lem, "states": "actions", "construct_frames": frames // 2}, frames),
        "avoid": ({"keeper": True, "reward_mode": "avoid"}, {"gamma": 0.1}, frames // 3),
    }
    for name, (env, algo, budget) in specs.items():
        train_qlearn(_cfg(root / name, seed, budget, episodes, env, **algo), root / name)
        out[name] = _final(root / name) if name != "avoid" else {}
        out[name]["primitive_steps"] = _primitive_steps(root / name)
        out[name]["curve"] = _curve(root / name)
    constructed = load_checkpoint(root / "actions")
    out["actions"]["num_states"] = int(constructed["partition"].max()) + 1
    keeper = {"keeper": True}
    tables = {"goal_run": str(root / "grid_lem"), "keeper_run": str(root / "avoid")}
    for name in ("sum", "switch"):
        cfg = _cfg(root / name, seed, 0, episodes, keeper, coordination=name, **tables)
        train_qlearn(cfg, root / name)
        out[name] = _final(root / name)
    learn = {**tables, **lem, "lem_start": 1.0, "lem_keeper_speeds": [0.0, 0.5, 1.0]}
    cfg = _cfg(root / "learn", seed, frames // 2, episodes, keeper, coordination="learn", **learn)
    train_qlearn(cfg, root / "learn")
    out["learn"] = _final(root / "learn")
    # Q_g alone against the keeper: the shooting table, blind to the keeper
    env = make_soccer_env(
        OmegaConf.structured(SoccerEnvConfig(render=False, keeper=True)),
        (BALL_GOAL,),
        seed=seed + 1_000_003,
        max_repeats=30,
    )
    q = QTable(319, 9)
    q.table.data.copy_(load_checkpoint(root / "grid_lem")["tables"]["main"])
    policy = TensorDictSequential(q, BoltzmannPolicy(9))
    out["only_q_g"] = evaluate_soccer(env, policy, episodes=episodes, max_steps=40)
    out["seconds"] = time.perf_counter() - t0
    return out


def _stat(values: list[float]) -> dict[str, float]:
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return {"mean": statistics.fmean(values), "std": std, "n": len(values)}


def _plot(per_seed: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, label in (("grid_lem", "with LEM"), ("grid_nolem", "without LEM")):
        curves = [s[name]["curve"] for s in per_seed]
        xs = [x for x, _ in curves[0]]
        ys = [[c[i][1] for c in curves if i < len(c)] for i in range(len(xs))]
        mean = [statistics.fmean(y) for y in ys]
        ax.plot(xs, mean, marker="o", label=label)
        ax.fill_between(xs, [min(y) for y in ys], [max(y) for y in ys], alpha=0.2)
    ax.set_xlabel("actions learned")
    ax.set_ylabel("success rate (arbitrary starts)")
    ax.set_title("Shooting, hand-designed states")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    """Run the seeds, then write the tables and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=4000, help="actions per shooting run")
    parser.add_argument("--episodes", type=int, default=30, help="evaluation trials")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as root:
        jobs = [(s, args.frames, args.episodes, root) for s in args.seeds]
        if args.jobs == 1:
            per_seed = [run_seed(job) for job in jobs]
        else:
            # fork: the workers inherit the parent's imports and env registry
            with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
                per_seed = pool.map(run_seed, jobs)
    table1 = {
        "hand_grid": {
            "num_states": 319,
            "learning_actions": args.frames,
            "primitive_steps": _stat([s["grid_lem"]["primitive_steps"] for s in per_seed]),
            "success_rate": _stat([s["grid_lem"]["eval/success_rate"] for s in per_seed]),
        },
        "action_based": {
            "num_states": _stat([s["actions"]["num_states"] for s in per_seed]),
            "learning_actions": args.frames,
            "primitive_steps": _stat([s["actions"]["primitive_steps"] for s in per_seed]),
            "success_rate": _stat([s["actions"]["eval/success_rate"] for s in per_seed]),
        },
    }
    table2 = {}
    for name in ("only_q_g", "sum", "switch", "learn"):
        table2[name] = {
            key: _stat([s[name][f"eval/{key}"] for s in per_seed])
            for key in ("success_rate", "steps_between_collisions", "steps_to_success")
        }
    RESULTS.mkdir(exist_ok=True)
    _plot(per_seed, RESULTS / "soccer_qlearn_lem.png")
    result = {
        "command": "nice .venv/bin/python benchmarks/soccer_qlearn.py "
        + " ".join(
            [f"--seeds {' '.join(map(str, args.seeds))}", f"--frames {args.frames}"]
            + [f"--episodes {args.episodes}", f"--jobs {args.jobs}"]
        ),
        "mode": "rendering-free (render=false: blobs from the camera geometry)",
        "date": time.strftime("%Y-%m-%d"),
        "wall_seconds": time.perf_counter() - t0,
        "table1": table1,
        "table2": table2,
        "lem_curves": {
            name: [s[name]["curve"] for s in per_seed] for name in ("grid_lem", "grid_nolem")
        },
        "per_seed": per_seed,
    }
    (RESULTS / "soccer_qlearn.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({"table1": table1, "table2": table2}, indent=2))


if __name__ == "__main__":
    main()
