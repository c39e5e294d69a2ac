"""Smoke runs of the RIG family through the CLI on real dm_control reacher."""

from __future__ import annotations

import subprocess
import sys

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from reverie.algos.rig import load_goal_image
from reverie.pipeline.cli import main
from reverie.pipeline.recorder import MetricsCSV

pytestmark = pytest.mark.slow

TINY = [
    "total_frames=300",
    "algo.explore_frames=100",
    "algo.vae_pretrain_steps=10",
    "algo.vae_every=100",
    "algo.vae_steps=2",
    "algo.utd=0.04",
    "algo.batch_size=16",
    "algo.hidden=32",
    "algo.vae_depth=8",
    "algo.eval_goals=2",
    "eval_every=0",
    "checkpoint_every=0",
    "logger.log_every=100",
    "logger.progress=false",
]


def _cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("rig") / "run"
    out = _cli("train", "recipe=rig_reacher", *TINY, f"run_dir={run}")
    assert out.returncode == 0, out.stderr[-3000:]
    return run


def test_rig_reacher_smoke_run(rig_run):
    ckpt = torch.load(rig_run / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["frames"] == 300 and ckpt["vae_pretrained"]
    rows = MetricsCSV(rig_run / "metrics.csv").rows
    final = [r for r in rows if r.get("eval/final_distance") not in (None, "")]
    assert final and 0 <= float(final[-1]["eval/final_distance"]) < 1.0
    assert 0 <= float(final[-1]["eval/success_rate"]) <= 1
    assert any(r.get("loss/qvalue") not in (None, "") for r in rows)
    assert any(r.get("loss/vae") not in (None, "") for r in rows)
    assert list((rig_run / "videos").glob("eval_goal_video_*.mp4"))


@pytest.mark.parametrize(
    "recipe", ["oracle_reacher", "rig_pixel_mse", "random_reacher", "rig_pusher", "rig_jaco"]
)
def test_comparison_recipes_run(recipe, tmp_path):
    run = tmp_path / "run"
    out = _cli("train", f"recipe={recipe}", *TINY, "total_frames=200", f"run_dir={run}")
    assert out.returncode == 0, out.stderr[-3000:]
    rows = MetricsCSV(run / "metrics.csv").rows
    assert any(r.get("eval/final_distance") not in (None, "") for r in rows)


def test_eval_reaches_a_goal_image_file(rig_run, tmp_path):
    goal = np.zeros((48, 48, 3), np.uint8)
    goal[10:20, 10:20] = 200
    path = tmp_path / "goal.png"
    imageio.imwrite(path, goal)
    out = _cli("eval", str(rig_run), f"goal_image={path}")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "final latent distance" in out.stdout
    assert (rig_run / "videos" / "goal_image_eval.mp4").exists()


def test_eval_rejects_bad_goal_images(rig_run, tmp_path, capsys):
    def fails(path) -> str:
        with pytest.raises(SystemExit) as err:
            main(["eval", str(rig_run), f"goal_image={path}"])
        assert err.value.code == 2
        return capsys.readouterr().err

    wrong = tmp_path / "wrong.png"
    imageio.imwrite(wrong, np.zeros((32, 40, 3), np.uint8))
    msg = fails(wrong)
    assert "40x32" in msg and "48x48" in msg
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    assert "could not be read" in fails(junk)
    assert "is not a file" in fails(tmp_path / "missing.png")
    with pytest.raises(SystemExit):
        main(["eval", str(rig_run), "goal=x"])
    assert "goal_image=PATH" in capsys.readouterr().err


def test_load_goal_image_drops_alpha(tmp_path):
    rgba = np.full((48, 48, 4), 7, np.uint8)
    path = tmp_path / "rgba.png"
    imageio.imwrite(path, rgba)
    image = load_goal_image(path, 48)
    assert image.shape == (48, 48, 3) and image.dtype == torch.uint8 and int(image[0, 0, 0]) == 7


def test_rig_resumes_with_vae_and_buffer(tmp_path):
    run = tmp_path / "run"
    first = _cli("train", "recipe=rig_reacher", *TINY, "total_frames=200", f"run_dir={run}")
    assert first.returncode == 0, first.stderr[-3000:]
    again = _cli("train", "recipe=rig_reacher", *TINY, "total_frames=300", f"resume={run}")
    assert again.returncode == 0, again.stderr[-3000:]
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["frames"] == 300 and ckpt["buffer"]["len"] == 300 and ckpt["vae_pretrained"]
    frames = [int(r["frames"]) for r in MetricsCSV(run / "metrics.csv").rows]
    assert frames == sorted(frames)


@pytest.mark.parametrize("goals", ["replay", "skew"])
def test_replay_goals_are_stored_frames_latents(tmp_path, goals):
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from reverie.algos.rig import build_vae

    run = tmp_path / "run"
    # no VAE change after pretraining
    frozen = ["algo.vae_every=100000", f"algo.train_goals={goals}"]
    out = _cli("train", "recipe=rig_reacher", *TINY, *frozen, f"run_dir={run}")
    assert out.returncode == 0, out.stderr[-3000:]
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    vae = build_vae(OmegaConf.create(ckpt["config"]))
    vae.load_state_dict(ckpt["vae"])
    stored = TensorDict.load_memmap(run / "buffer")[:300]
    with torch.no_grad():
        seen = vae.encode(stored["pixels"])[0]
    gap = torch.cdist(stored["goal", "latent"], seen).min(1).values
    # the third episode's goal was drawn before the pretraining at frame 100; from the fourth
    # on, every goal is the latent of a frame stored before it; the exploration's are not
    assert gap[150:].max() < 1e-3, gap[150:].max()  # batched and single encodings differ a little
    assert gap[:100].min() > 0.1, gap[:100].min()
