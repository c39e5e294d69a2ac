"""RIG and the paper's comparisons on Visual Reacher: final true distance against env steps.

Runs rig_reacher, her_reacher, rig_pixel_mse, oracle_reacher and random_reacher for the same
seeds through the CLI (two runs at a time, one torch thread each), then reads every run's
metrics.csv and writes a plot, a JSON file and a markdown table.

    python benchmarks/rig_reacher.py --seeds 0 1 2 --frames 15000
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import date
from pathlib import Path

from reverie.pipeline.recorder import MetricsCSV

METHODS = ["rig_reacher", "her_reacher", "rig_pixel_mse", "oracle_reacher", "random_reacher"]
LABELS = {
    "rig_reacher": "RIG",
    "her_reacher": "HER (future only)",
    "rig_pixel_mse": "pixel MSE",
    "oracle_reacher": "oracle (state)",
    "random_reacher": "random",
}


def run(method: str, seed: int, frames: int, out: Path, extra: list[str]) -> dict:
    run_dir = out / method / f"seed{seed}"
    if not (run_dir / "checkpoints" / "last.pt").exists():
        cmd = [
            sys.executable,
            "-m",
            "reverie.pipeline.cli",
            "train",
            f"recipe={method}",
            f"seed={seed}",
            f"total_frames={frames}",
            f"eval_every={frames // 5}",
            f"checkpoint_every={frames // 5}",
            "logger.progress=false",
            "logger.video=false",
            "threads=1",
            f"run_dir={run_dir}",
            *extra,
        ]
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{method} seed {seed} failed:\n{done.stderr[-3000:]}")
        (run_dir / "wall_seconds.txt").write_text(f"{time.perf_counter() - t:.1f}\n")
    rows = MetricsCSV(run_dir / "metrics.csv").rows
    curve = [
        (int(r["frames"]), float(r["eval/final_distance"]), float(r["eval/success_rate"]))
        for r in rows
        if r.get("eval/final_distance") not in (None, "")
    ]
    fps = [float(r["perf/fps"]) for r in rows if r.get("perf/fps") not in (None, "")]
    wall = float((run_dir / "wall_seconds.txt").read_text())
    return {
        "method": method,
        "seed": seed,
        "curve": curve,
        "fps": fps[-1] if fps else None,
        "wall_s": wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=15000)
    parser.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="runs/bench_rig_reacher")
    parser.add_argument("--results", default="benchmarks/results")
    args, extra = parser.parse_known_args()
    out = Path(args.out)
    t0 = time.perf_counter()
    jobs = [(m, s) for m in args.methods for s in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda j: run(j[0], j[1], args.frames, out, extra), jobs))
    total = time.perf_counter() - t0

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    table = []
    for method in args.methods:
        runs = [r for r in results if r["method"] == method]
        steps = [f for f, _, _ in runs[0]["curve"]]
        per_step = [[r["curve"][i][1] for r in runs] for i in range(len(steps))]
        mean = [statistics.mean(v) for v in per_step]
        std = [statistics.pstdev(v) for v in per_step]
        ax.plot(steps, mean, marker="o", label=LABELS[method])
        ax.fill_between(
            steps, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)], alpha=0.2
        )
        finals = [r["curve"][-1][1] for r in runs]
        success = [r["curve"][-1][2] for r in runs]
        table.append(
            {
                "method": method,
                "final_distance_mean": statistics.mean(finals),
                "final_distance_std": statistics.pstdev(finals),
                "finals": finals,
                "success_mean": statistics.mean(success),
                "fps": statistics.mean(r["fps"] for r in runs if r["fps"]),
                "wall_s": statistics.mean(r["wall_s"] for r in runs),
            }
        )
    ax.set_xlabel("env steps")
    ax.set_ylabel("final distance to goal (m)")
    ax.set_title(f"Visual Reacher, {len(args.seeds)} seeds (mean ± std)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    results_dir = Path(args.results)
    results_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(results_dir / "rig_reacher.png", dpi=110)
    (results_dir / "rig_reacher.json").write_text(
        json.dumps(
            {
                "date": str(date.today()),
                "frames": args.frames,
                "seeds": args.seeds,
                "total_wall_s": total,
                "table": table,
                "runs": results,
            },
            indent=2,
        )
    )
    print(
        f"\n{date.today()} · {args.frames} env steps · seeds {args.seeds} · "
        f"{total / 60:.1f} min in all\n"
    )
    print("| method | final distance (mean ± std) | per seed | success | env steps/s |")
    print("|---|---|---|---|---|")
    for row in table:
        seeds = ", ".join(f"{f:.3f}" for f in row["finals"])
        print(
            f"| {LABELS[row['method']]} | {row['final_distance_mean']:.3f} ± "
            f"{row['final_distance_std']:.3f} | {seeds} | {row['success_mean']:.2f} | "
            f"{row['fps']:.0f} |"
        )


if __name__ == "__main__":
    main()
