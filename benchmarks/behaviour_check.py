"""A fingerprint of each family's training: one tiny run per family, its logged values hashed.

For a refactoring that must not change behaviour: run it under the code before and after (two
checkouts, each on ``PYTHONPATH``) and compare the hashes. Each run is the tests' tiny setting
of a recipe, on its fixed seed; the hash covers every ``loss/``, ``train/`` and ``eval/`` value
of ``metrics.csv``, and leaves out the throughput columns, which differ from run to run.

    PYTHONPATH=OLD_CHECKOUT python benchmarks/behaviour_check.py --out DIR/before
    PYTHONPATH=NEW_CHECKOUT python benchmarks/behaviour_check.py --out DIR/after

Where the newer checkout logs a new column (e.g. ``train/grad_norm_model``), ``--leave-out
grad_norm`` hashes both without it; a hash that then matches says only the logs grew.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import reverie

# the tests' tiny settings of the checkout under test (they live beside its package)
sys.path.insert(0, str(Path(reverie.__file__).parents[1]))
from tests.pipeline import test_bc_recipe, test_dreamer_recipe, test_rig, test_train  # noqa: E402

RUNS = {
    "dqn": [*test_train.TINY, "total_frames=600", "eval_every=600", "checkpoint_every=600"],
    "bc": [*test_bc_recipe.TINY, "recipe=bc_wood", "algo.steps=60"],
    "dreamer_ail": [
        *test_dreamer_recipe.TINY,
        "recipe=dreamer_ail_wood",
        "total_frames=384",
        "threads=1",
    ],
    "dreamer_env": [
        *test_dreamer_recipe.TINY,
        "recipe=dreamer_ail_wood",
        "algo.reward=env",
        "total_frames=384",
        "threads=1",
    ],
    "rig": ["recipe=rig_reacher", *test_rig.TINY, "threads=1"],
    "qlearn": [
        "recipe=qlearn_shoot_lem",
        "total_frames=1500",
        "eval_every=1500",
        "checkpoint_every=1500",
        "eval_episodes=3",
        "algo.demo_trials=5",
        "algo.failure_penalty=1.0",
        "logger.log_every=500",
        "logger.progress=false",
        "threads=1",
    ],
}
SKIPPED = ("per_second", "fps", "seconds")


def fingerprint(metrics: Path, leave_out: tuple[str, ...] = ()) -> str:
    """The hash of a run's logged values, less the throughput columns and ``leave_out``'s."""
    rows = list(csv.DictReader(metrics.open()))
    skipped = SKIPPED + tuple(leave_out)
    kept = [
        {
            k: v
            for k, v in row.items()
            if k.startswith(("loss/", "eval/", "train/")) and not any(s in k for s in skipped)
        }
        for row in rows
    ]
    return hashlib.sha1(json.dumps(kept, sort_keys=True).encode()).hexdigest()[:12]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="the runs' parent folder")
    parser.add_argument("--families", nargs="+", default=list(RUNS), choices=list(RUNS))
    parser.add_argument(
        "--leave-out",
        nargs="+",
        default=[],
        help="parts of column names to leave out too: a column the newer checkout adds",
    )
    args = parser.parse_args()
    for name in args.families:
        run = args.out / name
        cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", *RUNS[name]]
        out = subprocess.run([*cmd, f"run_dir={run}"], capture_output=True, text=True)
        if out.returncode:
            print(f"{name}: failed\n{out.stderr[-2000:]}")
            continue
        print(f"{name}: {fingerprint(run / 'metrics.csv', tuple(args.leave_out))}")


if __name__ == "__main__":
    main()
