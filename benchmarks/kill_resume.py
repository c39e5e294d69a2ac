"""The checks of ``benchmarks/kill_resume.sh``: a run killed with SIGKILL, resumed, and compared.

``--at-kill RUN`` records what the killed folder holds before the resume: the checkpoint's
frames and buffer state, a digest of the buffer's rows up to the checkpoint, and the metrics
rows logged after it. ``--compare OUT`` then checks the resumed run against that record and
against the uninterrupted seeds, and writes ``benchmarks/results/kill_resume.json``:

- ``rows_match``: the resumed run's ``metrics.csv`` has exactly the uninterrupted seed 0's
  frames, row for row (no row twice, none missing);
- ``buffer_frames``: the final buffer holds the run's frames, one row each (none twice);
- ``kept_rows_unchanged``: the rows up to the checkpoint are the bytes they were at the kill;
- ``prefix_as_uninterrupted``: those rows equal the uninterrupted seed 0's first rows;
- ``within_spread``: the resumed run's final evaluation (``--metric``, the Crafter score by
  default) lies within the uninterrupted seeds' range;
- ``within_2std``: it lies within their mean plus or minus two standard deviations. With three
  seeds, a fourth run of the same recipe falls inside their range only half of the time, so
  the range alone is a coin toss, not a test.

``--name`` names the results file (``kill_resume`` by default), so that runs of other recipes
keep theirs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import statistics
import sys
from datetime import date
from pathlib import Path

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reverie.pipeline.checkpoint import load_checkpoint  # noqa: E402
from reverie.pipeline.recorder import MetricsCSV  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
SCORE = "eval/crafter_score"


def _digest(run: Path, rows: int) -> str:
    """A digest of the buffer's first ``rows`` rows (every stored entry)."""
    stored = TensorDict.load_memmap(run / "buffer")[:rows]
    h = hashlib.sha256()
    for key in sorted(stored.keys(True, True), key=str):
        h.update(str(key).encode())
        h.update(stored.get(key).contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _frames(run: Path) -> list[int]:
    return [int(float(r["frames"])) for r in MetricsCSV(run / "metrics.csv").rows]


def _final_score(run: Path, metric: str = SCORE) -> float:
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get(metric) not in (None, "")]
    if not rows:
        raise SystemExit(f"{run / 'metrics.csv'} has no {metric!r} row.")
    return float(rows[-1][metric])


def at_kill(run: Path) -> None:
    """Record the killed folder's checkpoint, buffer digest and late rows."""
    ckpt = load_checkpoint(run)
    frames, state = int(ckpt["frames"]), ckpt["buffer"]
    record = {
        "checkpoint_frames": frames,
        "buffer_state": state,
        "rows_after_checkpoint": sum(f > frames for f in _frames(run)),
        "last_row_frames": max(_frames(run)),
        "digest": _digest(run, state["len"]),
    }
    (run.parent / "at_kill.json").write_text(json.dumps(record, indent=1))
    print(json.dumps(record))


def compare(
    out: Path, frames: int, kill: int, command: str, metric: str = SCORE, name: str = "kill_resume"
) -> None:
    """Check the resumed run and write ``benchmarks/results/NAME.json``."""
    record = json.loads((out / "at_kill.json").read_text())
    killed = out / "killed"
    kept = record["checkpoint_frames"]
    final = load_checkpoint(killed)
    seeds = [out / f"seed{s}" for s in (0, 1, 2)]
    scores = [_final_score(s, metric) for s in seeds]
    resumed = _final_score(killed, metric)
    mean, std = statistics.mean(scores), statistics.stdev(scores)
    checks = {
        "rows_match": _frames(killed) == _frames(seeds[0]),
        "buffer_frames": final["frames"] == frames and final["buffer"]["len"] == frames,
        "kept_rows_unchanged": _digest(killed, kept) == record["digest"],
        "prefix_as_uninterrupted": _digest(seeds[0], kept) == record["digest"],
        "within_spread": min(scores) <= resumed <= max(scores),
        "within_2std": abs(resumed - mean) <= 2 * std,
    }
    short = metric.split("/")[-1]
    result = {
        "command": command,
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()}, {platform.system()}, 1 torch thread per run",
        "budget": {"env_steps": frames, "kill_after_frames": kill},
        "metric": metric,
        "at_kill": {k: v for k, v in record.items() if k != "digest"},
        "checks": checks,
        "summary": {
            "uninterrupted": {short: scores},
            "killed_resumed": {short: [resumed]},
        },
    }
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    # the folder's integrity must hold; the other two are measurements
    broken = [k for k in ("rows_match", "buffer_frames", "kept_rows_unchanged") if not checks[k]]
    if broken:
        sys.exit(f"failed checks: {broken}")


def main() -> None:
    """``--at-kill RUN`` or ``--compare OUT``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--at-kill", type=Path)
    parser.add_argument("--compare", type=Path)
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--kill", type=int, default=12500)
    parser.add_argument("--command", default="benchmarks/kill_resume.sh")
    parser.add_argument("--metric", default=SCORE, help="the metrics.csv column compared")
    parser.add_argument("--name", default="kill_resume", help="the results file's name")
    args = parser.parse_args()
    if args.at_kill:
        at_kill(args.at_kill)
    elif args.compare:
        compare(args.compare, args.frames, args.kill, args.command, args.metric, args.name)
    else:
        parser.error("give --at-kill RUN or --compare OUT")


if __name__ == "__main__":
    main()
