"""RIG and the paper's comparisons on Visual Reacher: final true distance against env steps.

Runs rig_reacher, her_reacher, rig_pixel_mse, oracle_reacher and random_reacher for the same
seeds through the CLI, one run at a time with one torch thread, in an order that puts what
the targets read first (every method on the first seed, then rig, oracle and random on the
others, then RIG at utd 4, then HER and pixel MSE on the other seeds).
After each finished run it rewrites ``rig_reacher.json`` (and the plot) from every run done so
far, so a stop loses at most the run in flight; a run whose folder holds a finished checkpoint
is not run again. ``--utd4`` adds RIG at 4 updates per env step (rlkit's setting) for the
first seed. ``--task pusher`` or ``jaco`` runs RIG's recipe for that task against the same
recipe acting at random and on true states (the oracle), into ``rig_pusher.json`` or
``rig_jaco.json``.

    python benchmarks/rig_reacher.py --seeds 0 1 2 --frames 50000 --utd4
    python benchmarks/rig_reacher.py --task pusher --seeds 0 --frames 20000
    python benchmarks/rig_reacher.py --merge A/rig_reacher.json B/rig_reacher.json

``--merge`` joins the results of calls run side by side (each with its own ``--results``)
into one ``rig_<task>.json`` under ``--results`` (``--name`` names the file instead).

Hydra overrides after the flags apply to every method of the call. ``--variant NAME`` files
the call's runs as ``METHOD_NAME`` with those overrides as the variant's setting, so that a
comparison of methods under one changed setting can be merged beside the recipe's:

    python benchmarks/rig_reacher.py --methods her --variant isometry_8d --out D --results D \
        algo.vae_isometry=100 algo.latent_dim=8 algo.beta=0.05
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

from reverie.pipeline.recorder import MetricsCSV

# method -> (recipe, extra overrides)
METHODS = {
    "rig": ("rig_reacher", []),
    "her": ("her_reacher", []),
    "pixel_mse": ("rig_pixel_mse", []),
    "oracle": ("oracle_reacher", []),
    "random": ("random_reacher", []),
    "rig_utd4": ("rig_reacher", ["algo.utd=4"]),
}
LABELS = {
    "rig": "RIG",
    "her": "HER (future only)",
    "pixel_mse": "pixel MSE",
    "oracle": "oracle (state)",
    "random": "random",
    "rig_utd4": "RIG, utd 4",
}
# rig, oracle and random first on each seed: the targets read those three
ORDER = ["rig", "oracle", "random", "her", "pixel_mse"]
#: The other tasks (``--task``): RIG's recipe, and the same recipe acting at random, which
#: shares its env, goals, evaluation and success threshold.
TASKS = {
    "reacher": {"title": "Visual Reacher", "threshold": 0.05},
    "pusher": {"title": "manipulator bring_ball", "recipe": "rig_pusher", "threshold": 0.1},
    "jaco": {"title": "Jaco reach", "recipe": "rig_jaco", "threshold": 0.05},
}


def task_methods(task: str) -> dict[str, tuple[str, list[str]]]:
    """Method -> (recipe, overrides) for ``task``: all five on reacher; else rig, random, oracle.

    The other tasks' oracle is their RIG recipe on true states with the true distance as the
    reward (as ``oracle_reacher`` is reacher's): the ceiling of TD3 on the task's control.
    """
    if task == "reacher":
        return METHODS
    recipe = TASKS[task]["recipe"]
    return {
        "rig": (recipe, []),
        "random": (recipe, ["algo.random_policy=true"]),
        "oracle": (recipe, ["algo.reward=state", "algo.relabel=[0.5,0.5,0.0,0.0]"]),
    }


#: the goals of ``--final-eval``: ``reverie eval``'s seed (its goals are those of seed + 7)
FINAL_EVAL_SEED = 1000


def final_eval(run_dir: Path, goals: int) -> dict:
    """The run's last checkpoint on ``goals`` goals of :data:`FINAL_EVAL_SEED` (kept on disk)."""
    path = run_dir / f"final_eval_{goals}.json"
    if not path.exists():
        from reverie.pipeline.evaluate_run import evaluate_run

        out = evaluate_run(run_dir, {"episodes": goals, "seed": FINAL_EVAL_SEED, "video": False})
        metrics = out["metrics"]
        path.write_text(json.dumps({
            "final_distance": metrics["eval/final_distance"],
            "success": metrics["eval/success_rate"],
            "frames": out["frames"],
        }))  # fmt: skip
    return json.loads(path.read_text())


def run(
    method: str, seed: int, frames: int, out: Path, extra: list[str], task: str = "reacher",
    final_goals: int = 0,
) -> dict:  # fmt: skip
    """Train one method and seed (unless already done) and read its metrics."""
    recipe, overrides = task_methods(task)[method]
    run_dir = out / method / f"seed{seed}"
    if not (run_dir / "wall_seconds.txt").exists():
        cmd = [
            sys.executable,
            "-m",
            "reverie.pipeline.cli",
            "train",
            f"recipe={recipe}",
            f"seed={seed}",
            f"total_frames={frames}",
            f"eval_every={max(frames // 10, 1)}",
            f"checkpoint_every={max(frames // 5, 1)}",
            f"buffer.size={max(frames, 1000)}",
            "logger.progress=false",
            "logger.video=false",
            "threads=1",
            f"run_dir={run_dir}",
            *overrides,
            *extra,
        ]
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{method} seed {seed} failed:\n{done.stderr[-3000:]}")
        (run_dir / "wall_seconds.txt").write_text(f"{time.perf_counter() - t:.1f}\n")
    rows = MetricsCSV(run_dir / "metrics.csv").rows

    def last(key: str) -> float | None:
        values = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
        return values[-1] if values else None

    curve = [
        (int(r["frames"]), float(r["eval/final_distance"]), float(r["eval/success_rate"]))
        for r in rows
        if r.get("eval/final_distance") not in (None, "")
    ]
    spreads = [last(f"train/vae_spread_{d}") for d in range(64)]
    finals = {}
    if final_goals:
        finals["final_eval"] = {"goals": final_goals, **final_eval(run_dir, final_goals)}
    return {
        **finals,
        "method": method,
        "seed": seed,
        "curve": curve,
        "fps": last("perf/fps"),
        "wall_s": float((run_dir / "wall_seconds.txt").read_text()),
        "vae_spread": [s for s in spreads if s is not None] or None,
        "vae_active_dims": last("train/vae_active_dims"),
        "vae_restarts_last_round": last("train/vae_restarts"),
        "final_latent_distance": last("eval/final_latent_distance"),
    }


def methods_of(results: list[dict]) -> list[str]:
    """The methods in ``results``: the fixed ones in :data:`METHODS` order, then variants."""
    found = list(dict.fromkeys(r["method"] for r in results))
    return [m for m in METHODS if m in found] + [m for m in found if m not in METHODS]


def label(method: str) -> str:
    """A method's legend name; a variant ``METHOD_NAME`` reads ``LABEL, NAME``."""
    if method in LABELS:
        return LABELS[method]
    base = max((m for m in LABELS if method.startswith(f"{m}_")), key=len, default=None)
    return f"{LABELS[base]}, {method[len(base) + 1 :]}" if base else method


def summarise(results: list[dict]) -> dict:
    """Method -> per-seed finals (final distance in metres, success share of the goals).

    ``last3_distance`` is the mean final distance of each run's last three evaluations, a
    steadier figure than the last one alone (8 goals, one episode each). With ``--final-eval
    N`` on every seed: ``final_distance_N`` and ``success_N``.
    """
    summary = {}
    for method in methods_of(results):
        runs = sorted((r for r in results if r["method"] == method), key=lambda r: r["seed"])
        if runs:
            summary[method] = {
                "seeds": [r["seed"] for r in runs],
                "final_distance": [r["curve"][-1][1] for r in runs],
                "success": [r["curve"][-1][2] for r in runs],
                "last3_distance": [statistics.mean(p[1] for p in r["curve"][-3:]) for r in runs],
            }
            # the many-goal evaluation, where every seed has it on the same number of goals
            evals = [r.get("final_eval") for r in runs]
            goals = {e["goals"] for e in evals if e}
            if all(evals) and len(goals) == 1:
                n = goals.pop()
                summary[method][f"final_distance_{n}"] = [e["final_distance"] for e in evals]
                summary[method][f"success_{n}"] = [e["success"] for e in evals]
    return summary


def plot(results: list[dict], path: Path, frames: int, title: str = "Visual Reacher") -> None:
    """Mean ± std of the final distance against env steps, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for method in methods_of(results):
        runs = [r for r in results if r["method"] == method]
        if not runs:
            continue
        length = min(len(r["curve"]) for r in runs)
        steps = [runs[0]["curve"][i][0] for i in range(length)]
        values = [[r["curve"][i][1] for r in runs] for i in range(length)]
        mean = [statistics.mean(v) for v in values]
        std = [statistics.pstdev(v) for v in values]
        ax.plot(steps, mean, marker="o", ms=3, label=f"{label(method)} ({len(runs)} seeds)")
        low = [m - s for m, s in zip(mean, std)]
        ax.fill_between(steps, low, [m + s for m, s in zip(mean, std)], alpha=0.15)
    if title == TASKS["reacher"]["title"]:
        ax.axhline(0.05, color="grey", lw=0.8, ls="--", label="success (0.05 m)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("final distance to goal (m)")
    ax.set_title(f"{title}, {frames} env steps (mean ± std over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def goal_demo(run_dir: Path, results_dir: Path, *, seed: int, episodes: int) -> dict:
    """``reverie eval RUN_DIR goal_image=PATH`` on a goal image rendered from a known pose.

    The env (the run's own config, goals on) draws a goal pose at reset and renders it; that
    image is written as a PNG and handed to the CLI's ``eval``, and the fingertip's final
    distance to the pose's fingertip is measured in metres.
    """
    import imageio.v2 as imageio
    from omegaconf import OmegaConf

    from reverie.algos.rig import reach_goal_image
    from reverie.pipeline import builders

    cfg = OmegaConf.load(run_dir / "config.yaml")
    env = builders.make_env(cfg.env, seed=seed)
    td = env.reset()
    env.close()
    path = results_dir / "rig_goal_pose.png"
    imageio.imwrite(path, td["goal", "pixels"].numpy())
    goal = td["goal", "state"]
    out = reach_goal_image(run_dir, path, episodes=episodes)
    import torch

    dists = [float((torch.tensor(a) - goal).norm()) for a in out["final_achieved_goal"]]
    return {
        "command": f"reverie eval {run_dir} goal_image={path} episodes={episodes}",
        "goal_seed": seed,
        "goal_position": goal.tolist(),
        "final_distance": dists,
        "final_latent_distance": out["final_latent_distance"],
    }


def print_table(summary: dict) -> None:
    """The summary as a Markdown table: final distance (mean ± std, per seed) and success."""
    print("\n| method | final distance (mean ± std) | per seed | success (mean) |")
    print("|---|---|---|---|")
    for method, row in summary.items():
        finals = row["final_distance"]
        std = statistics.pstdev(finals) if len(finals) > 1 else 0.0
        seeds = ", ".join(f"{f:.3f}" for f in finals)
        print(
            f"| {label(method)} | {statistics.mean(finals):.3f} ± {std:.3f} | {seeds} | "
            f"{statistics.mean(row['success']):.2f} |"
        )


def merge(paths: list[Path], out: Path, title: str) -> dict:
    """One results file from several calls' files (e.g. two run side by side).

    Every call must have the same budget of env steps. A (method, seed) run found in two
    files is taken from the later one. The commands are joined with `` ; ``; a file merged
    before brings its own calls, so merging it again does not nest its ``machine``.
    """
    parts = [json.loads(Path(p).read_text()) for p in paths]
    steps = {p["budget"]["env_steps"] for p in parts}
    if len(steps) != 1:
        raise SystemExit(f"--merge needs files of one budget, got env_steps {sorted(steps)}.")
    runs = {}
    for part in parts:
        runs.update({(r["method"], r["seed"]): r for r in part["runs"]})
    results = sorted(runs.values(), key=lambda r: (r["method"], r["seed"]))
    budget = {**parts[0]["budget"], "runs_done": len(results)}
    budget["seeds"] = sorted({r["seed"] for r in results})
    settings = {k: v for p in parts for k, v in p["budget"].get("settings", {}).items()}
    if settings:
        budget["settings"] = settings
    budget.pop("runs_planned", None)
    # a file merged before counts its own calls (one command each), and its machine once
    commands = [c for p in parts for c in p["command"].split(" ; ")]
    machine = parts[0]["machine"].split(" per call; ")[0]
    payload = {
        "command": " ; ".join(commands),
        "date": str(date.today()),
        "machine": f"{machine} per call; {len(commands)} calls merged, which may "
        "have run side by side",
        "budget": budget,
        "summary": summarise(results),
        "total_wall_s": sum(p.get("total_wall_s", 0.0) for p in parts),
        "runs": results,
    }
    out.write_text(json.dumps(payload, indent=2))
    plot(results, out.with_suffix(".png"), budget["env_steps"], title)
    return payload


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=50000)
    parser.add_argument("--methods", nargs="+", default=None, choices=list(METHODS))
    parser.add_argument(
        "--task", default="reacher", choices=list(TASKS), help="pusher, jaco: rig, random, oracle"
    )
    parser.add_argument("--utd4", action="store_true", help="also RIG at utd=4, first seed")
    parser.add_argument("--out", default="runs/bench_rig_reacher")
    parser.add_argument("--results", default="benchmarks/results")
    parser.add_argument("--utd4-frames", type=int, default=None, help="its budget (default all)")
    parser.add_argument("--goal-demo", default=None, help="RUN_DIR: only the goal-image demo")
    parser.add_argument(
        "--merge", nargs="+", default=None, help="FILE...: join calls' results into --results"
    )
    parser.add_argument("--variant", default=None, help="NAME: file runs as METHOD_NAME")
    parser.add_argument("--name", default=None, help="the results file's stem (rig_<task>)")
    parser.add_argument("--final-eval", type=int, default=0, help="N: each run on N goals too")
    args, extra = parser.parse_known_args()
    out, results_dir = Path(args.out), Path(args.results)
    allowed = list(task_methods(args.task))
    args.methods = args.methods or [m for m in ORDER if m in allowed]
    if set(args.methods) - set(allowed):
        parser.error(f"--task {args.task} runs only {allowed}, got --methods {args.methods}.")
    name = args.name or f"rig_{args.task}"
    if args.variant is not None and not args.variant.isidentifier():
        parser.error(f"--variant must be a name of letters, digits and _, got {args.variant!r}.")
    if args.task != "reacher":
        out = out.parent / f"{out.name}_{args.task}"
    results_dir.mkdir(parents=True, exist_ok=True)
    if args.merge:
        payload = merge([Path(p) for p in args.merge], results_dir / f"{name}.json",
                        TASKS[args.task]["title"])  # fmt: skip
        print_table(payload["summary"])
        return
    if args.goal_demo:
        demo = goal_demo(Path(args.goal_demo), results_dir, seed=123, episodes=5)
        (results_dir / "rig_goal_demo.json").write_text(json.dumps(demo, indent=2))
        print(json.dumps(demo, indent=2))
        return
    # every method on the first seed; then the three the targets read on the other seeds;
    # then RIG at utd 4; then HER and pixel MSE on the other seeds
    first, rest = args.seeds[0], args.seeds[1:]
    core = [m for m in args.methods if m in ("rig", "oracle", "random")]
    jobs = [(m, first) for m in args.methods] + [(m, s) for s in rest for m in core]
    if args.utd4:
        jobs.append(("rig_utd4", first))
    jobs += [(m, s) for s in rest for m in args.methods if m not in core]
    command = " ".join(["python", Path(sys.argv[0]).as_posix(), *sys.argv[1:]])
    results, t0 = [], time.perf_counter()
    for method, seed in jobs:
        frames = args.utd4_frames if method == "rig_utd4" and args.utd4_frames else args.frames
        results.append(run(method, seed, frames, out, extra, args.task, args.final_eval))
        r = results[-1]
        if args.variant:
            r["method"], r["setting"] = f"{method}_{args.variant}", " ".join(extra)
        print(
            f"{method} seed {seed}: final distance {r['curve'][-1][1]:.3f} m, "
            f"success {r['curve'][-1][2]:.2f}, {r['wall_s'] / 60:.1f} min",
            flush=True,
        )
        payload = {
            "command": command,
            "date": str(date.today()),
            "machine": f"{platform.machine()} CPU, {os.cpu_count()} cores, 1 torch thread, "
            f"one run at a time",
            "budget": {
                "env_steps": args.frames,
                "seeds": args.seeds,
                "eval_goals": 8,
                "success_threshold_m": TASKS[args.task]["threshold"],
                "runs_done": len(results),
                "runs_planned": len(jobs),
                # a variant's setting, under each method's name (methods' recipes differ)
                **(
                    {"settings": {f"{m}_{args.variant}": " ".join(extra) for m in args.methods}}
                    if args.variant
                    else {}
                ),
            },
            "summary": summarise(results),
            "total_wall_s": time.perf_counter() - t0,
            "runs": results,
        }
        (results_dir / f"{name}.json").write_text(json.dumps(payload, indent=2))
        plot(results, results_dir / f"{name}.png", args.frames, TASKS[args.task]["title"])
    print_table(summarise(results))


if __name__ == "__main__":
    main()
