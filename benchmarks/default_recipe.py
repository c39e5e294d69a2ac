"""``make train``'s default recipe learns within 10 minutes here (issue 16, item 6).

For each seed, one ``reverie train recipe=RECIPE seed=S`` (the recipe as shipped, one run at a
time, timed from the command's start to its end: demonstrations, training and every
evaluation). Then, from the run folder:

- ``first``: the recipe's first evaluation (the untrained policy, step 0);
- ``final``: its last evaluation;
- ``random``: a uniform random policy under the same evaluation (the run's own config: its
  seeded worlds, episodes, step cap and task metrics; sampled, as the learner's primary
  evaluation is).

Writes ``benchmarks/results/default_recipe.json`` (after every seed, so a stopped run keeps what
it measured) and ``default_recipe.png``, the learning curve of every seed with random's mean.

Usage::

    .venv/bin/python benchmarks/default_recipe.py --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import RandomPolicy

from reverie.pipeline import builders
from reverie.pipeline.evaluate import eval_seed, evaluate_crafter_run
from reverie.pipeline.recorder import MetricsCSV

RESULTS = Path(__file__).parent / "results"
#: the task metrics compared (a wood recipe's), and the one the curve shows
METRICS = ("collect_wood_rate", "wood_per_episode", "crafter_score")
CURVE = "collect_wood_rate"


def train(recipe: str, seed: int, run: Path) -> float:
    """One run of the recipe as shipped; returns its wall-clock seconds."""
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", f"recipe={recipe}"]
    cmd += [f"seed={seed}", f"run_dir={run}", "logger.progress=false"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{recipe} seed {seed} failed:\n{out.stderr[-3000:]}")
    return time.perf_counter() - t0


def evaluations(run: Path) -> list[dict[str, float]]:
    """The run's evaluation rows: step and the task metrics."""
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get(f"eval/{CURVE}")]
    return [
        {"step": int(float(r["frames"])), **{m: float(r[f"eval/{m}"]) for m in METRICS}}
        for r in rows
    ]


def random_baseline(run: Path) -> dict[str, float]:
    """A uniform random policy under the run's own evaluation."""
    cfg = OmegaConf.load(run / "config.yaml")
    cfg.algo.eval_greedy = False  # a uniform policy has no mode to play
    torch.manual_seed(cfg.seed)
    env = builders.make_env(cfg.env, seed=eval_seed(cfg.seed))
    metrics, _ = evaluate_crafter_run(cfg, env, RandomPolicy(env.action_spec))
    env.close()
    return {m: float(metrics[f"eval/{m}"]) for m in METRICS}


def plot(runs: dict, path: Path) -> None:
    """Each seed's curve of the task metric, with random's mean across seeds dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for seed, row in sorted(runs.items()):
        curve = row["curve"]
        ax.plot([c["step"] for c in curve], [c[CURVE] for c in curve], "o-", label=f"seed {seed}")
    chance = statistics.mean(r["random"][CURVE] for r in runs.values())
    ax.axhline(chance, color="grey", linestyle="--", label="random (mean)")
    ax.set_xlabel("gradient steps")
    ax.set_ylabel(CURVE.replace("_", " "))
    ax.set_ylim(0, 1.05)
    ax.legend()
    ax.set_title("make train's default recipe (bc_wood), sampled evaluation")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    """Run the seeds one at a time, then write the results file and the curve."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="bc_wood")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    path = RESULTS / "default_recipe.json"
    runs: dict[int, dict] = {}
    with tempfile.TemporaryDirectory() as root:
        for seed in args.seeds:
            run = Path(root) / f"seed{seed}"
            seconds = train(args.recipe, seed, run)
            curve = evaluations(run)
            cfg = OmegaConf.load(run / "config.yaml")
            runs[seed] = {
                "seconds": round(seconds, 1),
                "curve": curve,
                "first": curve[0],
                "final": curve[-1],
                "random": random_baseline(run),
            }
            summary = {
                name: {m: [runs[s][key][m] for s in sorted(runs)] for m in METRICS}
                for name, key in (("final", "final"), ("first", "first"), ("random", "random"))
            }
            summary["final"]["seconds"] = [runs[s]["seconds"] for s in sorted(runs)]
            record = {
                "command": "python benchmarks/default_recipe.py " + " ".join(sys.argv[1:]),
                "date": date.today().isoformat(),
                "machine": f"{platform.machine()}, {os.cpu_count()} cores, {cfg.threads} torch "
                "thread per run (the recipe's threads), one run at a time",
                "recipe": args.recipe,
                "budget": {
                    "gradient_steps": int(cfg.algo.steps),
                    "demo_episodes": int(cfg.algo.demo_episodes),
                    "eval_episodes": int(cfg.eval_episodes),
                    "eval_every": int(cfg.eval_every),
                    "eval_exploration": str(cfg.algo.eval_exploration),
                    "seconds_cap": 600,
                },
                "summary": summary,
                "runs": {str(s): r for s, r in runs.items()},
            }
            RESULTS.mkdir(exist_ok=True)
            path.write_text(json.dumps(record, indent=1))
            print(seed, json.dumps({k: runs[seed][k] for k in ("seconds", "first", "final")}))
    plot(runs, RESULTS / "default_recipe.png")


if __name__ == "__main__":
    main()
