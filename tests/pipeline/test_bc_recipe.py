"""Smoke runs of the BC baselines through the CLI on real Crafter."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from reverie.data.demos import load_demos
from reverie.pipeline.recorder import MetricsCSV

pytestmark = pytest.mark.slow

TINY = [
    "algo.demo_episodes=2",
    "algo.demo_length=60",
    "algo.depth=8",
    "algo.hidden=32",
    "env.size=32",
    "eval_episodes=2",
    "eval_max_steps=60",
    "logger.log_every=20",
    "logger.progress=false",
]


def _train(*args):
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", *TINY, *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_bc_wood_records_demos_trains_evaluates_and_resumes(tmp_path):
    run = tmp_path / "run"
    _train("recipe=bc_wood", "algo.steps=40", f"run_dir={run}")
    assert load_demos(run / "demos")["is_first"].sum() == 2
    _train("recipe=bc_wood", "algo.steps=80", f"resume={run}")
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["frames"] == 80
    rows = MetricsCSV(run / "metrics.csv").rows
    assert [int(r["frames"]) for r in rows if r.get("loss/bc")] == [20, 40, 60, 80]
    evals = [r for r in rows if r.get("eval/wood_per_episode") not in (None, "")]
    # the untrained policy first, then the end of each run; the resume does not redo step 0
    assert [int(r["frames"]) for r in evals] == [0, 40, 80]
    assert 0.0 <= float(evals[-1]["eval/collect_wood_rate"]) <= 1.0
    assert (run / "achievements.csv").exists()


def test_bc_circle_reports_loops(tmp_path):
    out = _train("recipe=bc_circle", "algo.steps=20", f"run_dir={tmp_path / 'run'}")
    assert "eval/loops_per_episode" in out.stdout
