"""The RIG ceiling check's set-up on real Jaco: a VAE for the latent view, and its task's views."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import rig_ceiling  # noqa: E402


def test_the_latent_view_pretrains_a_vae_on_the_oracle_s_jaco_recipe():
    oracle, _, views = rig_ceiling.TASKS["jaco"]
    cfg = rig_ceiling.compose(
        [*oracle, "env.size=48", "algo.latent_dim=3", "algo.explore_frames=60",
         "algo.vae_pretrain_steps=2", "algo.vae_depth=4"]
    )  # fmt: skip
    assert cfg.algo.reward == "state"  # the oracle's recipe has no VAE of its own
    vae, info = rig_ceiling.pretrain_vae(cfg, seed=0)
    mean = vae.encode(torch.zeros(2, 48, 48, 3, dtype=torch.uint8))[0]
    assert mean.shape == (2, 3) and len(info["spread"]) == 3
    assert "latent" in views and "pose" not in views


def test_a_view_that_reads_reacher_s_joints_is_refused_on_jaco(monkeypatch, capsys):
    argv = ["rig_ceiling.py", "--task", "jaco", "--views", "latent", "pose"]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit):
        rig_ceiling.main()
    assert "views ['pose'] need reacher's joints" in capsys.readouterr().err


def test_views_default_to_every_view_of_the_task():
    assert rig_ceiling.parse_args(["--task", "jaco"]).views == list(rig_ceiling.TASKS["jaco"][2])
    assert rig_ceiling.parse_args([]).views == list(rig_ceiling.VIEWS)


def test_final_eval_takes_only_the_view_that_trains_rig_s_own_agent(capsys):
    args = rig_ceiling.parse_args(["--views", "rig_image_goals", "--final-eval", "64"])
    assert args.final_eval == 64
    with pytest.raises(SystemExit):
        rig_ceiling.parse_args(["--views", "latent", "rig_image_goals", "--final-eval", "64"])
    assert "only --views rig_image_goals" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        rig_ceiling.parse_args(["--views", "rig_image_goals", "--final-eval", "-1"])
    assert "--final-eval must be >= 0" in capsys.readouterr().err
