"""The Jaco camera check: the same goal poses seen by each camera, on the real env."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import jaco_cameras  # noqa: E402

from reverie.pipeline.cli import compose_run_config  # noqa: E402


def test_each_camera_sees_the_same_goal_poses():
    cfg = compose_run_config(["recipe=rig_jaco", "env.size=24"])
    front = jaco_cameras.goal_frames(cfg, "front_close", 3, seed=0)
    steep = jaco_cameras.goal_frames(cfg, "steep", 3, seed=0)
    assert front["pixels"].shape == (3, 24, 24, 3) and front["pixels"].dtype == torch.uint8
    assert torch.equal(front["achieved_goal"], steep["achieved_goal"])  # the same arm poses
    assert len({tuple(g.tolist()) for g in front["achieved_goal"]}) == 3
    assert not torch.equal(front["pixels"], steep["pixels"])
