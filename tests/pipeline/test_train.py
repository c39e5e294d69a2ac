"""Smoke runs of the dqn_crafter recipe through the CLI, in subprocesses, on real Crafter."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from reverie.pipeline.recorder import MetricsCSV

pytestmark = pytest.mark.slow

TINY = [
    "recipe=dqn_crafter_cpu",
    "env.size=32",
    "env.length=100",
    "algo.init_random_frames=200",
    "algo.depth=8",
    "algo.hidden=32",
    "algo.updates_per_batch=1",
    "eval_episodes=1",
    "eval_max_steps=40",
    "logger.log_every=200",
    "logger.progress=false",
    "threads=1",
]


def _cli(*args: str, env: dict | None = None) -> list[str]:
    return [sys.executable, "-m", "reverie.pipeline.cli", "train", *TINY, *args]


def _run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    out = subprocess.run(_cli(*args), capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def _ckpt(run: Path) -> dict:
    return torch.load(run / "checkpoints" / "last.pt", weights_only=False)


def test_tiny_run_writes_the_run_folder(tmp_path):
    run = tmp_path / "run"
    out = _run("total_frames=600", "eval_every=600", "checkpoint_every=300", f"run_dir={run}")
    assert f"run folder: {run}" in out.stdout
    assert "eval/crafter_score" in out.stdout
    # the buffer's cost is said before the work: the recipe's rows of 32 px Crafter frames
    assert f"on disk in {run / 'buffer'}" in out.stdout
    for name in ["config.yaml", "metrics.csv", "report.png", "achievements.csv"]:
        assert (run / name).stat().st_size > 0, name
    assert list((run / "videos").glob("*.mp4"))
    ckpt = _ckpt(run)
    assert ckpt["frames"] == 600 and ckpt["buffer"]["len"] == 600
    rows = MetricsCSV(run / "metrics.csv").rows
    assert any(r.get("loss/dqn") not in (None, "") for r in rows)
    assert any(r.get("eval/crafter_score") not in (None, "") for r in rows)
    table = (run / "achievements.csv").read_text().splitlines()
    assert table[0].startswith("frames,episodes,collect_coal") and len(table) == 2


def test_interrupted_then_resumed_matches_uninterrupted(tmp_path):
    common = ["total_frames=1500", "eval_every=0", "checkpoint_every=300", "buffer.size=4000"]
    whole = tmp_path / "whole"
    _run(*common, f"run_dir={whole}")

    part = tmp_path / "part"
    proc = subprocess.Popen(
        _cli(*common, f"run_dir={part}"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 300
    while not (part / "checkpoints" / "last.pt").exists():
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.time() < deadline
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=300)
    assert proc.returncode == 0
    stopped = _ckpt(part)
    assert 300 <= stopped["frames"] < 1500
    assert stopped["buffer"]["len"] == stopped["frames"]

    _run(*common, f"resume={part}")
    resumed, reference = _ckpt(part), _ckpt(whole)
    assert resumed["frames"] == reference["frames"] == 1500
    assert resumed["buffer"]["len"] == reference["buffer"]["len"] == 1500
    frames = [int(r["frames"]) for r in MetricsCSV(part / "metrics.csv").rows]
    assert frames == sorted(frames) and len(frames) == len(set(frames))
    assert frames == [int(r["frames"]) for r in MetricsCSV(whole / "metrics.csv").rows]


def test_wandb_defaults_to_offline_and_writes_run_files(tmp_path):
    run = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != "WANDB_MODE"}
    env["WANDB_SILENT"] = "true"
    _run(
        "total_frames=400",
        "eval_every=400",
        "checkpoint_every=0",
        "logger=wandb",
        f"run_dir={run}",
        env=env,
    )
    offline = list((run / "wandb").glob("offline-run-*"))
    assert len(offline) == 1
    assert list(offline[0].glob("*.wandb"))
    assert (offline[0] / "files").exists()


def test_user_recipe_from_config_dir_and_sweep_through_submitit_then_resume(tmp_path):
    """A 2-job sweep through Hydra's submitit launcher (local executor: the Slurm path without
    Slurm) of a recipe of one's own; every job leaves a whole run folder, and one resumes."""
    recipes = tmp_path / "my_recipes" / "recipe"
    recipes.mkdir(parents=True)
    (recipes / "tiny_mine.yaml").write_text(
        "# @package _global_\n"
        "# my own tiny Crafter recipe\n"
        "defaults:\n  - override /env: crafter\n  - override /algo: dqn\n"
        "total_frames: 300\neval_every: 0\ncheckpoint_every: 0\n"
    )
    sweep = tmp_path / "sweep"
    args = [a for a in TINY if not a.startswith("recipe=")]
    cmd = [
        sys.executable,
        "-m",
        "reverie.pipeline.cli",
        "train",
        "-m",
        "--config-dir",
        str(tmp_path / "my_recipes"),
        "hydra/launcher=submitit_local",
        "recipe=tiny_mine",
        *args,
        "seed=0,1",
        f"hydra.sweep.dir={sweep}",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (sweep / ".submitit").is_dir()  # the jobs went through submitit
    for job in ("0", "1"):
        ckpt = _ckpt(sweep / job)
        assert ckpt["frames"] == 300
        assert ckpt["config"]["seed"] == int(job)
        for name in ("config.yaml", "metrics.csv", "report.png"):
            assert (sweep / job / name).stat().st_size > 0, (job, name)
    # resume= continues one job of the sweep, in its own folder
    resume = [*cmd[:4], "--config-dir", str(tmp_path / "my_recipes"), "recipe=tiny_mine"]
    resume += [*args, "seed=1", "total_frames=500", f"resume={sweep / '1'}"]
    out = subprocess.run(resume, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert _ckpt(sweep / "1")["frames"] == 500 and _ckpt(sweep / "0")["frames"] == 300


def _children(pid: int) -> list[int]:
    """The pids whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _env_workers(pid: int) -> list[int]:
    """The collector's env worker processes under ``pid`` (multiprocessing spawn children)."""
    workers = []
    for child in _children(pid):
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            workers.append(child)
    return sorted(workers)


def test_a_killed_env_worker_stops_the_run_naming_it_and_keeps_the_checkpoint(tmp_path):
    run = tmp_path / "run"
    args = ["collector.workers=2", "total_frames=100000", "eval_every=0", "checkpoint_every=200"]
    proc = subprocess.Popen(
        _cli(*args, f"run_dir={run}"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.time() + 300
        while not (run / "checkpoints" / "last.pt").exists() or len(_env_workers(proc.pid)) < 2:
            assert proc.poll() is None, proc.stderr.read()[-3000:]
            assert time.time() < deadline
            time.sleep(0.2)
        workers = _env_workers(proc.pid)
        victim = workers[-1]
        os.kill(victim, signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    # not a user's error (status 2), and not a hang: the run stops with a message naming it
    assert proc.returncode not in (0, 2), err[-3000:]
    assert f"pid {victim}, killed by signal 9" in err and "env worker" in err
    assert "last good checkpoint" in err and "resume=" in err
    ckpt = _ckpt(run)
    assert ckpt["frames"] >= 200 and ckpt["frames"] % 200 == 0
    # the other worker was stopped, not left running as an orphan
    for pid in workers:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
