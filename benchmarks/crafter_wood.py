"""Crafter Wood: Dreamer + AIL, the BC baseline and a random policy (the thesis's Wood table).

Runs ``dreamer_ail_wood`` and ``bc_wood`` through the CLI for each seed (two runs at a time, one
torch thread each) and evaluates a uniform random policy on the same number of episodes and
seeds, then prints the collect_wood success rate, the wood collected per episode and the
Crafter score, and plots Dreamer + AIL's evaluations over its env steps. Finished runs in
``--out`` are reused.

    python benchmarks/crafter_wood.py --seeds 0 1 2 --dreamer-frames 100000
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


# Dreamer + AIL at a CPU budget: a smaller batch and fewer updates than the recipe's defaults
DREAMER_CPU = [
    "algo.batch_size=8",
    "algo.batch_length=32",
    "collector.frames_per_batch=128",
    "eval_every=20000",
]


def recipe(name: str, seed: int, out: Path, episodes: int, extra: list[str]) -> dict[str, float]:
    """Run ``name`` for ``seed`` (unless finished already) and return its last evaluation."""
    run = out / f"{name}_seed{seed}"
    if not (run / "checkpoints" / "last.pt").exists():
        cmd = [
            sys.executable,
            "-m",
            "reverie.pipeline.cli",
            "train",
            f"recipe={name}",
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


def plot_curves(out: Path, seeds: list[int], path: Path, references: dict) -> None:
    """Dreamer + AIL's collect_wood rate and Crafter score at each evaluation, one line a seed.

    ``references`` maps a method's name to its runs' final metrics, drawn as dashed means.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for seed in seeds:
        rows = MetricsCSV(out / f"dreamer_ail_wood_seed{seed}" / "metrics.csv").rows
        rows = [r for r in rows if r.get(KEYS[0]) not in (None, "")]
        frames = [int(r["frames"]) for r in rows]
        for ax, key in zip(axes, (KEYS[0], KEYS[2])):
            ax.plot(
                [f / 1000 for f in frames],
                [float(r[key]) for r in rows],
                marker="o",
                label=f"seed {seed}",
            )
    for (name, runs), style in zip(references.items(), (":", "--")):
        for ax, key in zip(axes, (KEYS[0], KEYS[2])):
            mean = statistics.mean(r[key] for r in runs)
            ax.axhline(mean, color="gray", linestyle=style, label=f"{name} (mean)")
    for ax, title in zip(axes, ("collect_wood success rate", "Crafter score (%)")):
        ax.set_xlabel("env steps (thousands)")
        ax.set_title(f"Dreamer + AIL, Wood: {title}", fontsize=9)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--dreamer-frames", type=int, default=100_000)
    parser.add_argument("--out", default="runs/bench_crafter_wood")
    args, extra = parser.parse_known_args()
    out = Path(args.out)
    dreamer = [*DREAMER_CPU, f"total_frames={args.dreamer_frames}", *extra]
    jobs = [("dreamer_ail_wood", s, dreamer) for s in args.seeds]
    jobs += [("bc_wood", s, extra) for s in args.seeds]
    with ThreadPoolExecutor(2) as pool:
        done = list(pool.map(lambda j: recipe(j[0], j[1], out, args.episodes, j[2]), jobs))
    dreamers, bcs = done[: len(args.seeds)], done[len(args.seeds) :]
    rnd = [random_policy(s, args.episodes, 500) for s in args.seeds]
    print(f"\n{date.today()} · seeds {args.seeds} · {args.episodes} episodes each, 500 steps")
    print(f"Dreamer + AIL: {args.dreamer_frames} env steps, {' '.join(dreamer)}\n")
    print("| method | collect_wood rate | wood per episode | Crafter score (%) |")
    print("|---|---|---|---|")
    result = {"dreamer_frames": args.dreamer_frames, "dreamer_overrides": dreamer}
    methods = (("Dreamer + AIL (dreamer_ail_wood)", dreamers), ("BC (bc_wood)", bcs))
    for name, runs in (*methods, ("random", rnd)):
        cells = []
        for k in KEYS:
            vals = [r[k] for r in runs]
            cells.append(f"{statistics.mean(vals):.2f} ± {statistics.pstdev(vals):.2f}")
        result[name] = runs
        print(f"| {name} | " + " | ".join(cells) + " |")
    Path("benchmarks/results").mkdir(parents=True, exist_ok=True)
    Path("benchmarks/results/crafter_wood.json").write_text(json.dumps(result, indent=2))
    plot_curves(
        out,
        args.seeds,
        Path("benchmarks/results/crafter_wood.png"),
        {"BC": bcs, "random": rnd},
    )


if __name__ == "__main__":
    main()
