"""The thesis's Crafter tables: Dreamer + AIL against DreamerV3, BC and random, sampled evaluation.

For ``--task wood`` (the default) it runs ``dreamer_ail_wood``, ``dreamer_crafter`` (on
crafter's reward, with the Wood metrics; method ``dreamer``), ``dreamer_wood`` (on the Wood
task's reward, +1 per wood; method ``dreamer_task_reward``), ``bc_wood`` and a uniform random
policy; for ``circle``
and ``survival``, Dreamer + AIL, BC and random. Each method plays the same seeded evaluation
worlds (``eval_seed(seed)``) by sampling its policy, as DreamerV3 evaluates and the random
policy acts; the learners' greedy figures are reported beside, under names ending in
``_greedy``. Runs go through the CLI, ``--workers`` at a time with one torch thread each;
finished run folders in ``--out`` are reused, and the results file is rewritten after every
finished run, so a stop loses at most the runs in flight.

    python benchmarks/crafter_wood.py --task wood --seeds 0 1 2 --frames 30000 --episodes 16
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from datetime import date
from pathlib import Path

import torch
from torchrl.envs.utils import RandomPolicy

from reverie.envs.crafter import CrafterEnv
from reverie.pipeline.evaluate import crafter_evaluation, eval_seed
from reverie.pipeline.recorder import MetricsCSV

# the task's metrics: results-file name -> metrics.csv key
METRICS = {
    "wood": {
        "collect_wood": "eval/collect_wood_rate",
        "wood_per_episode": "eval/wood_per_episode",
        "crafter_score": "eval/crafter_score",
    },
    "circle": {
        "loops_per_episode": "eval/loops_per_episode",
        "crafter_score": "eval/crafter_score",
    },
    "survival": {"crafter_score": "eval/crafter_score"},
}
LENGTH = 500  # every episode's step cap, the demonstrations' length


def recipes(task: str) -> dict[str, str]:
    """Method name -> recipe of the learners compared on ``task``."""
    out = {"dreamer_ail": f"dreamer_ail_{task}", "bc": f"bc_{task}"}
    if task == "wood":
        out["dreamer"] = "dreamer_crafter"
        out["dreamer_task_reward"] = "dreamer_wood"
    return out


def overrides(method: str, task: str, frames: int, every: int) -> list[str]:
    """The CLI overrides of a method's runs: the budget, and the same evaluation for all."""
    common = [f"eval_max_steps={LENGTH}", f"env.length={LENGTH}"]
    if method == "bc":
        # the tables' BC: 2000 gradient steps, evaluated at the start and the end only
        return [*common, "algo.steps=2000", "eval_every=2000"]
    dreamer = [*common, f"total_frames={frames}", f"eval_every={every}"]
    if method == "dreamer":  # DreamerV3 on the env's reward, scored by the task's metrics
        dreamer.append(f"algo.task={task}")
    return dreamer


def train(name: str, seed: int, out: Path, episodes: int, extra: list[str]) -> Path:
    """Run recipe ``name`` for ``seed`` unless its run folder has finished already."""
    run = out / f"{name}_seed{seed}"
    done_flag = run / "benchmark_done"  # the CLI returned 0: the run is complete
    if not done_flag.exists():
        cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", f"recipe={name}"]
        cmd += [f"seed={seed}", f"eval_episodes={episodes}", "logger.progress=false"]
        cmd += ["logger.video=false", "threads=1", f"run_dir={run}", *extra]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{name} seed {seed} failed:\n{done.stderr[-3000:]}")
        done_flag.write_text(" ".join(cmd[3:]))
    return run


def evaluations(run: Path, task: str) -> list[dict[str, float]]:
    """Every evaluation row of a run: frames plus the task's metrics, sampled and greedy."""
    keys = METRICS[task]
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("eval/crafter_score")]
    out = []
    for r in rows:
        row = {"frames": int(r["frames"])}
        for name, key in keys.items():
            row[name] = float(r[key])
            if r.get(f"{key}_greedy") not in (None, ""):
                row[f"{name}_greedy"] = float(r[f"{key}_greedy"])
        out.append(row)
    return out


def random_policy(task: str, seed: int, episodes: int, size: int = 64) -> dict[str, float]:
    """A uniform random policy on the learners' evaluation worlds."""
    torch.manual_seed(seed)
    env = CrafterEnv(size=size, length=LENGTH, seed=eval_seed(seed))
    metrics, _ = crafter_evaluation(
        env,
        RandomPolicy(env.action_spec),
        task,
        episodes=episodes,
        max_steps=LENGTH,
        greedy=False,
        seed=eval_seed(seed),
    )
    return {name: metrics[key] for name, key in METRICS[task].items()}


def summarise(finals: dict[str, dict[int, dict]]) -> dict[str, dict[str, list[float]]]:
    """Method -> metric -> per-seed final values, in seed order."""
    summary = {}
    for method, by_seed in finals.items():
        runs = [by_seed[s] for s in sorted(by_seed)]
        names = sorted({k for r in runs for k in r if k != "frames"})
        summary[method] = {k: [r[k] for r in runs if k in r] for k in names}
    return summary


def plot(curves: dict, summary: dict[str, dict[str, list[float]]], task: str, path: Path) -> None:
    """Each learner's evaluations against env steps, one line a seed; BC and random dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = next(iter(METRICS[task]))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    colours = {
        "dreamer_ail": "tab:blue",
        "dreamer": "tab:orange",
        "dreamer_task_reward": "tab:red",
        "dreamer_task_reward_uniform": "tab:pink",
        "dreamer_ail_airl": "tab:purple",
        "dreamer_ail_per_action_airl": "tab:purple",
        "dreamer_ail_concat_airl": "tab:brown",
    }
    for method, seeds in curves.items():
        for seed, rows in sorted(seeds.items()):
            ax.plot(
                [r["frames"] / 1000 for r in rows],
                [r[metric] for r in rows],
                marker="o",
                color=colours.get(method, "tab:green"),
                alpha=0.8,
                label=f"{method} (sampled)" if seed == min(seeds, key=int) else None,
            )
    for method, style in (("bc", "--"), ("random", ":")):
        if summary.get(method, {}).get(metric):
            mean = statistics.mean(summary[method][metric])
            ax.axhline(mean, color="gray", linestyle=style, label=f"{method} (mean, sampled)")
    ax.set_xlabel("env steps (thousands)")
    ax.set_ylabel(metric)
    ax.set_title(f"Crafter {task}: {metric}, one line per seed", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="wood", choices=sorted(METRICS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--frames", type=int, default=30_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--methods", nargs="+", default=None, help="a subset of the learners")
    parser.add_argument("--out", default=None)
    parser.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="extra CLI overrides for every learner run (e.g. algo.ail_reward=gail)",
    )
    parser.add_argument("--results", default=None, help="results-file stem (default: crafter_TASK)")
    parser.add_argument(
        "--replot", action="store_true", help="only redraw the results file's curves (merged runs)"
    )
    args = parser.parse_args()
    task = args.task
    out = Path(args.out or f"runs/bench_crafter_{task}")
    learners = recipes(task)
    if args.methods:
        learners = {m: r for m, r in learners.items() if m in args.methods}
    results = Path(f"benchmarks/results/{args.results or f'crafter_{task}'}.json")
    if args.replot:
        doc = json.loads(results.read_text())
        plot(doc["curves"], doc["summary"], task, results.with_suffix(".png"))
        return
    results.parent.mkdir(parents=True, exist_ok=True)
    finals: dict[str, dict[int, dict]] = {m: {} for m in learners}
    curves: dict[str, dict[int, list[dict]]] = {m: {} for m in learners if m != "bc"}
    finals["random"] = {s: random_policy(task, s, args.episodes) for s in args.seeds}
    lock = threading.Lock()
    command = "python benchmarks/crafter_wood.py " + " ".join(sys.argv[1:])

    def write() -> None:
        doc = {
            "command": command,
            "date": str(date.today()),
            "machine": f"{platform.machine()} CPU, 2 cores, no GPU; one torch thread per run, "
            f"{args.workers} runs at a time",
            "budget": {
                "env_steps": args.frames,
                "eval_every": args.eval_every,
                "eval_episodes": args.episodes,
                "episode_steps": LENGTH,
                "seeds": args.seeds,
                "bc": "the recipe's gradient steps on its recorded demonstrations",
            },
            "eval_policy": "sampled",
            "overrides": args.set,
            "summary": summarise(finals),
            "curves": curves,
        }
        results.write_text(json.dumps(doc, indent=2))

    def job(method: str, seed: int) -> None:
        extra = overrides(method, task, args.frames, args.eval_every) + args.set
        run = train(learners[method], seed, out, args.episodes, extra)
        rows = evaluations(run, task)
        with lock:
            finals[method][seed] = rows[-1]
            if method in curves:
                curves[method][seed] = rows
            write()
        print(f"{method} seed {seed}: {rows[-1]}", flush=True)

    # the long Dreamer runs first, so that the short BC runs fill the gaps at the end
    order = sorted(learners, key=lambda m: m == "bc")
    with ThreadPoolExecutor(args.workers) as pool:
        jobs = [pool.submit(job, m, s) for m in order for s in args.seeds]
        for j in jobs:
            j.result()
    write()
    plot(curves, summarise(finals), task, results.with_suffix(".png"))
    print(f"\n{date.today()} · Crafter {task} · seeds {args.seeds} · {args.frames} env steps")
    for method, metrics in summarise(finals).items():
        cells = [
            f"{k} {statistics.mean(v):.3f} ± {statistics.pstdev(v):.3f}" for k, v in metrics.items()
        ]
        print(f"| {method} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
