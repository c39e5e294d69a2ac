"""Crafter Wood: the BC baseline against a random policy (the thesis's Table for Wood).

Runs ``bc_wood`` through the CLI for each seed (two at a time, one torch thread each) and
evaluates a uniform random policy on the same number of episodes and seeds, then prints the
collect_wood success rate, the wood collected per episode and the Crafter score.
Dreamer+AIL joins this table when its recipe exists.

    python benchmarks/crafter_wood.py --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from datetime import date
from pathlib import Path

import torch
from torchrl.envs.utils import RandomPolicy

from reverie.envs.crafter import CrafterEnv
from reverie.pipeline.evaluate import crafter_task_metrics
from reverie.pipeline.recorder import MetricsCSV

KEYS = ["eval/collect_wood_rate", "eval/wood_per_episode", "eval/crafter_score"]


def bc(seed: int, out: Path, episodes: int, extra: list[str]) -> dict[str, float]:
    run = out / f"bc_wood_seed{seed}"
    if not (run / "checkpoints" / "last.pt").exists():
        cmd = [
            sys.executable,
            "-m",
            "reverie.pipeline.cli",
            "train",
            "recipe=bc_wood",
            f"seed={seed}",
            f"eval_episodes={episodes}",
            "logger.progress=false",
            "logger.video=false",
            "threads=1",
            f"run_dir={run}",
            *extra,
        ]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(done.stderr[-3000:])
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get(KEYS[0]) not in (None, "")]
    return {k: float(rows[-1][k]) for k in KEYS}


def random_policy(seed: int, episodes: int, steps: int) -> dict[str, float]:
    torch.manual_seed(seed)
    env = CrafterEnv(size=64, length=steps, seed=seed + 1_000_003)
    eps = [
        env.rollout(steps, RandomPolicy(env.action_spec), break_when_any_done=True)
        for _ in range(episodes)
    ]
    metrics = crafter_task_metrics("wood", eps)
    return {k: metrics[k] for k in KEYS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--out", default="runs/bench_crafter_wood")
    args, extra = parser.parse_known_args()
    out = Path(args.out)
    with ThreadPoolExecutor(2) as pool:
        bcs = list(pool.map(lambda s: bc(s, out, args.episodes, extra), args.seeds))
    rnd = [random_policy(s, args.episodes, 500) for s in args.seeds]
    print(f"\n{date.today()} · seeds {args.seeds} · {args.episodes} episodes each, 500 steps\n")
    print("| method | collect_wood rate | wood per episode | Crafter score (%) |")
    print("|---|---|---|---|")
    result = {}
    for name, runs in (("BC (bc_wood)", bcs), ("random", rnd)):
        cells = []
        for k in KEYS:
            vals = [r[k] for r in runs]
            cells.append(f"{statistics.mean(vals):.2f} ± {statistics.pstdev(vals):.2f}")
        result[name] = runs
        print(f"| {name} | " + " | ".join(cells) + " |")
    Path("benchmarks/results").mkdir(parents=True, exist_ok=True)
    Path("benchmarks/results/crafter_wood.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
