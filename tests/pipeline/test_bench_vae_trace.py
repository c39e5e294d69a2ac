"""The VAE trace benchmark on real reacher frames (MUJOCO_GL=egl)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import torch
from hydra import compose, initialize_config_module

from reverie.envs import make_env
from reverie.pipeline.cli import _register

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import rig_vae_trace  # noqa: E402


def test_the_trace_records_the_posterior_every_few_steps():
    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        cfg = compose("config", overrides=["recipe=rig_reacher", "algo.vae_depth=8"])
    env = make_env("dmc", seed=0, domain="reacher", task="easy", size=cfg.env.size, camera=0)
    torch.manual_seed(0)
    frames = env.rollout(24, break_when_any_done=False)["next", "pixels"]
    env.close()
    rows = rig_vae_trace.trace(cfg, frames, steps=4, every=2, seed=0)
    assert [r["step"] for r in rows] == [2, 4]
    for row in rows:
        assert row["kl_max"] > 0 and row["posterior_std_min"] > 0
        assert all(math.isfinite(v) for v in row.values())
