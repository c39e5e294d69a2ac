"""``reverie eval RUN_DIR`` on a tiny real run of every family, in-process, and its refusals.

Each family trains once (module scope) at the smallest budget its recipe allows, on its real
env; the evaluation then runs through ``reverie.pipeline.cli.main`` as a user would call it.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from reverie.pipeline import cli
from reverie.pipeline.recorder import MetricsCSV
from tests.pipeline.refusals import refused

pytestmark = pytest.mark.slow

QUIET = ["logger.log_every=1000", "logger.progress=false", "threads=1", "eval_episodes=1"]
CRAFTER = ["env.size=32", "env.length=100", "eval_max_steps=20"]
#: the smallest run of each family: its recipe, then the overrides that make it tiny
RUNS = {
    "dqn": [
        "recipe=dqn_crafter_cpu",
        *CRAFTER,
        "algo.init_random_frames=100",
        "algo.depth=8",
        "algo.hidden=32",
        "algo.updates_per_batch=1",
        "collector.frames_per_batch=50",
        "buffer.size=1000",
        "total_frames=200",
        "eval_every=0",
        "checkpoint_every=150",  # two checkpoints: 150 (previous.pt) and 200 frames
    ],
    "dreamer": [  # Dreamer + AIL: the family's largest recipe, expert data included
        "recipe=dreamer_ail_wood",
        *CRAFTER,
        "algo.size=tiny",
        "algo.batch_size=2",
        "algo.batch_length=16",
        "algo.init_random_frames=64",
        "algo.demo_episodes=1",
        "algo.demo_length=40",
        "algo.horizon=4",
        "algo.disc_hidden=32",
        "algo.expert_share=0.5",
        "collector.frames_per_batch=64",
        "env.num_envs=2",
        "buffer.size=1000",
        "total_frames=128",
        "eval_every=0",
    ],
    "bc": [
        "recipe=bc_wood",
        *CRAFTER,
        "algo.demo_episodes=1",
        "algo.demo_length=30",
        "algo.depth=8",
        "algo.hidden=32",
        "algo.steps=10",
        "checkpoint_every=0",
    ],
    "qlearn": [
        "recipe=qlearn_shoot",
        "env.time_limit=60",
        "collector.frames_per_batch=10",
        "eval_max_steps=5",
        "total_frames=20",
        "eval_every=0",
        "checkpoint_every=0",
    ],
    "rig": [
        "recipe=rig_reacher",
        "total_frames=150",
        "algo.explore_frames=100",
        "algo.vae_pretrain_steps=5",
        "algo.vae_every=100",
        "algo.vae_steps=2",
        "algo.utd=0.04",
        "algo.batch_size=16",
        "algo.hidden=32",
        "algo.vae_depth=8",
        "algo.eval_goals=1",
        "eval_max_steps=20",
        "eval_every=0",
        "checkpoint_every=0",
    ],
}
RENDERS = {"dqn", "dreamer", "bc", "rig"}  # qlearn's recipes are rendering-free


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``trained(family)``: the folder of that family's tiny run, trained on first use."""
    runs: dict[str, Path] = {}

    def get(family: str) -> Path:
        if family not in runs:
            run = tmp_path_factory.mktemp(family) / "run"
            cli.main(["train", *RUNS[family], *QUIET, f"run_dir={run}"])
            runs[family] = run
        return runs[family]

    return get


def _eval(capsys, run: Path, *options: str) -> tuple[dict, str]:
    """Run ``reverie eval RUN OPTIONS``; the JSON it wrote and what it printed."""
    capsys.readouterr()
    before = set((run / "eval").glob("*.json"))
    cli.main(["eval", str(run), *options])
    out = capsys.readouterr().out
    written = set((run / "eval").glob("*.json")) - before
    assert len(written) == 1, written
    path = written.pop()
    assert f"metrics file: {path}" in out
    return json.loads(path.read_text()), out


@pytest.mark.parametrize("family", sorted(RUNS))
def test_eval_gives_the_familys_metrics_for_the_episodes_asked(family, trained, capsys):
    run = trained(family)
    record, out = _eval(capsys, run, "episodes=3", "eval_max_steps=12")
    assert record["family"] == family and record["episodes"] == 3
    assert record["checkpoint"] == str(run / "checkpoints" / "last.pt")
    assert record["settings"]["eval_max_steps"] == 12
    metrics = record["metrics"]
    # the names the training loop logged under eval/ (dreamer leaves out per-achievement rates)
    logged = {c for c in MetricsCSV(run / "metrics.csv").columns if c.startswith("eval/")}
    assert logged and logged <= set(metrics)
    assert all("/success/" in k for k in set(metrics) - logged)
    for key, value in metrics.items():
        if value is None:  # JSON's NaN: no goal scored, so no mean steps to one
            assert key == "eval/steps_to_success" and metrics["eval/success_rate"] == 0
        else:
            assert math.isfinite(value), key
        if "/success/" not in key:
            assert f"{key}: " in out
    for values in record.get("per_episode", {}).values():
        assert len(values) == 3
    if family == "qlearn":  # no per-episode list: each rate counts the same 3 trials
        rates = [metrics[f"eval/{k}_rate"] * 3 for k in ("success", "timeout", "out")]
        assert all(abs(r - round(r)) < 1e-9 for r in rates) and round(sum(rates)) == 3
    else:
        assert len(record["per_episode"]) == 1
    if family == "dqn":
        assert metrics["eval/episode_length"] <= 12
    if family in RENDERS:
        video = Path(record["video"])
        assert video.parent == run / "eval" and video.stat().st_size > 0
        assert f"video: {video}" in out
    else:
        assert "rendering-free" in record["no_video"] and "rendering-free" in out
        assert not list((run / "eval").glob("*.mp4"))


def test_eval_takes_a_checkpoint_by_frames_or_by_path(trained, capsys):
    run = trained("dqn")
    record, out = _eval(capsys, run, "checkpoint=150", "video=false")
    assert record["frames"] == 150 and record["checkpoint"] == str(run / "checkpoints/previous.pt")
    assert "(150 frames)" in out and "video=false" in out and "video" not in record
    record, _ = _eval(capsys, run, f"checkpoint={run / 'checkpoints' / 'last.pt'}", "seed=5")
    assert record["frames"] == 200 and record["settings"]["seed"] == 5


def test_eval_overrides_the_runs_exploration(trained, capsys):
    record, _ = _eval(capsys, trained("bc"), "eval_exploration=deterministic", "video=false")
    assert record["settings"]["eval_exploration"] == "deterministic"
    # a greedy evaluation has no second, greedy pass
    assert not [k for k in record["metrics"] if k.endswith("_greedy")]
    config = (trained("bc") / "config.yaml").read_text()
    assert "eval_exploration: random" in config  # the run's own settings stay as they were


def test_a_rig_run_still_reaches_a_goal_image(trained, capsys, tmp_path):
    run = trained("rig")
    goal = np.zeros((48, 48, 3), np.uint8)
    goal[10:20, 10:20] = 200
    imageio.imwrite(tmp_path / "goal.png", goal)
    record, out = _eval(capsys, run, f"goal_image={tmp_path / 'goal.png'}", "episodes=2")
    assert "final latent distance" in out and out.count("final achieved position") == 2
    assert math.isfinite(record["metrics"]["eval/final_latent_distance"])
    assert (run / "videos" / "goal_image_eval.mp4").stat().st_size > 0


def _refused(capsys, argv: list[str]) -> str:
    line = refused(capsys, argv)
    assert line.startswith("reverie eval: ")
    return line


def test_a_folder_that_is_no_run_or_has_no_checkpoint_is_refused(trained, capsys, tmp_path):
    assert "is not a run folder (no config.yaml)" in _refused(capsys, ["eval", str(tmp_path)])
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(trained("dqn") / "config.yaml", bare / "config.yaml")
    line = _refused(capsys, ["eval", str(bare)])
    assert "has no checkpoint to evaluate" in line and "last.pt" in line
    assert not (bare / "eval").exists()


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        (["checkpoint=999"], "no checkpoint of "),
        (["checkpoint=no_such.pt"], "neither a file nor a frame count"),
        (["colour=red"], "allowed options are goal_image=PATH (rig), checkpoint=PATH|FRAMES"),
        (["episodes=0"], "episodes must be a positive integer, got '0'"),
        (["episodes=many"], "episodes must be a positive integer, got 'many'"),
        (["video=maybe"], "video must be true or false"),
        (["eval_exploration=sometimes"], "allowed: random, deterministic"),
        (["eval_exploration=random"], "not an evaluation setting of a dqn run; allowed for dqn:"),
        (["goal_image=x.png"], "goal_image= is for rig runs"),
        (["episodes"], "options are KEY=VALUE"),
    ],
)
def test_bad_options_are_refused_in_one_line(trained, capsys, options, expected):
    run = trained("dqn")
    before = sorted((run / "eval").glob("*")) if (run / "eval").exists() else []
    line = _refused(capsys, ["eval", str(run), *options])
    assert expected in line
    if options == ["checkpoint=999"]:  # it says which frames the run's checkpoints hold
        assert "150" in line and "200" in line
    after = sorted((run / "eval").glob("*")) if (run / "eval").exists() else []
    assert after == before


def test_another_runs_checkpoint_is_refused(trained, capsys):
    other = trained("dqn") / "checkpoints" / "last.pt"
    line = _refused(capsys, ["eval", str(trained("bc")), f"checkpoint={other}"])
    assert "'policy' does not fit this run's networks" in line
