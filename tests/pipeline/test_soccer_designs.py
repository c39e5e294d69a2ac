"""The ball-goal state designs of the tabular recipes (``tabular.DESIGNS``), on the real env."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from reverie.algos.tabular import BALL_GOAL, DESIGNS, design_state
from reverie.envs.soccer import PRIMITIVES, SoccerShootEnv
from reverie.pipeline import builders
from reverie.transforms.vision import ColorBlobs, DiscretizeState

WIDE = {"fovy": 140.0, "width": 128, "height": 96, "camera_height": 0.25}


def _states(name: str, **kwargs) -> DiscretizeState:
    return DiscretizeState(**{"objects": ("ball", "goal"), **design_state(name, WIDE), **kwargs})


def test_design_state_counts_and_lens():
    assert sorted(DESIGNS) == ["grid", "wide", "wide_near"]
    assert _states("grid").num_states == 319 and _states("grid").fov is None
    assert _states("wide").num_states == 6003
    near = _states("wide_near")
    assert near.num_states == 11484 and near.num_visible_states == 7 * 6 * 27 * 7
    # the bins in degrees take the env's lens: 150 degrees across at 128 x 96
    assert near.fov == pytest.approx((149.46, 140.0), abs=0.01)
    with pytest.raises(ValueError, match="design must be one of"):
        design_state("fine", WIDE)
    with pytest.raises(ValueError, match="inside the lens"):  # its bearings need the wide lens
        DiscretizeState(**design_state("wide_near", {}))


def test_wide_near_tells_a_ball_at_the_front_from_one_to_go_round():
    env = SoccerShootEnv(render=False, seed=0, **WIDE)
    env.reset()
    wide, near = _states("wide"), _states("wide_near")
    sizes = {"wide": [], "wide_near": []}
    for distance in (0.3, 0.45, 0.6, 1.2):  # from the robot's centre, straight ahead
        blobs = env.place(robot=(-1.0, 0.0, math.pi), ball=(-1.0 - distance, 0.0))["blobs"]
        for name, states in (("wide", wide), ("wide_near", near)):
            state = int(states.state_index(blobs))
            sizes[name].append(states.digits(state)["ball"][1])
    env.close()
    # the wide design's "large" runs from the robot's front to 0.8 m; wide_near splits it
    assert sizes["wide"][:3] == [2, 2, 2]
    assert sizes["wide_near"] == sorted(sizes["wide_near"], reverse=True)
    assert len(set(sizes["wide_near"][:3])) == 3


def test_wide_near_from_pixels_equals_the_rendering_free_state():
    design = design_state("wide_near", WIDE)
    env = builders.make_env(
        {"name": "soccer_shoot", "render": True, "mission": 0.5, "time_limit": 40, **WIDE},
        seed=3,
        transforms=[
            ColorBlobs(out_keys=["pixel_blobs"]),
            DiscretizeState(**design),
            DiscretizeState(in_keys=["pixel_blobs"], out_keys=["pixel_state"], **design),
        ],
    )
    rng = np.random.default_rng(0)
    td, same, seen = env.reset(), 0, set()
    eye = torch.eye(len(PRIMITIVES), dtype=torch.bool)
    for _ in range(30):
        td["action"] = eye[int(rng.integers(len(PRIMITIVES)))]
        out, td = env.step_and_maybe_reset(td)
        same += int(out["next", BALL_GOAL] == out["next", "pixel_state"])
        seen.add(int(out["next", BALL_GOAL]))
    env.close()
    assert same >= 29 and len(seen) > 3  # and the states did change


def test_the_hand_written_controller_shoots_on_wide_near():
    # the ceiling check's controller that reads only the state's bins (benchmarks/); on the
    # wide design, without the near sizes, it scored 7 of these 15 starts
    sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
    import soccer_ceiling

    design = soccer_ceiling.design_of("wide_near", [], [])
    states = DiscretizeState(**design["state"])
    table = soccer_ceiling.geometric_table(states, design["env"])
    choose = soccer_ceiling.table_chooser(table)
    assert soccer_ceiling.play(design, choose, seed=77, trials=10)["success"] >= 70.0


def test_the_goal_memory_of_the_ceiling_check_follows_the_true_bearing():
    # --memory goal: 0 while the goal is in view; out of view, the goal mouth's true bearing
    # sector, on the side it lies (left: classes 1-3, right: 4-6)
    sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
    import soccer_ceiling

    design = {**soccer_ceiling.design_of("wide_near", [], []), "memory": "goal"}
    player = soccer_ceiling.Player(design, seed=5)
    memory = player.memory
    assert player.kinds == 7 and player.num_states == 7 * 11484
    goal_x = soccer_ceiling.GOAL_X
    # the robot at the field's centre facing the goal, then facing away, left and right
    for heading, lost, expected in (
        (0.0, False, 0),  # in view
        (-0.9 * math.pi, True, 3),  # facing back and right: the goal 162 degrees on the left
        (0.9 * math.pi, True, 6),  # the mirror image: 162 degrees on the right
        (-0.7 * math.pi, True, 2),  # 126 degrees on the left, the middle sector
        (-math.pi / 2, True, 1),  # facing right: the goal 90 degrees on the left
        (math.pi / 2, True, 4),  # facing left: the goal 90 degrees on the right
    ):
        plain = next(i for i in range(11484) if memory.lost[i] == lost)
        true = np.array([goal_x - 1.0, 0.0, heading, 0, 0, 0, 0], np.float32)
        assert memory.kind(plain, true, 0, start=True) == expected, heading
    # in play: every state's class is 0 where the goal is in view, and some are not 0
    classes = []
    player.trial(lambda s, _: 2, lambda s, _: classes.append((s % 7, memory.lost[s // 7])))
    player.env.close()
    assert all(kind == 0 for kind, lost in classes if not lost)
    assert any(kind > 0 for kind, lost in classes if lost)


def test_the_ball_memory_of_the_ceiling_check_reads_how_the_ball_moves():
    # --memory ball: 0 for a still ball, else the way it rolls from the robot's heading
    # (1 ahead, 2 left, 3 behind, 4 right), read from the real env's physics
    sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
    import soccer_ceiling

    design = {**soccer_ceiling.design_of("wide_near", [], []), "memory": "ball"}
    player = soccer_ceiling.Player(design, seed=5)
    memory, qvel = player.memory, player.base.data.qvel
    assert player.kinds == 5 and player.num_states == 5 * 11484
    player.env.reset()
    dof = memory.ball_dof
    for heading, velocity, expected in (
        (0.0, (0.0, 0.0), 0),
        (0.0, (0.05, 0.05), 0),  # under BALL_STILL
        (0.0, (1.0, 0.1), 1),
        (0.0, (0.0, 0.8), 2),
        (0.0, (-0.5, 0.1), 3),
        (0.0, (0.1, -0.6), 4),
        (math.pi / 2, (0.0, 0.8), 1),  # facing +y, the ball rolling that way: ahead
        (math.pi / 2, (0.8, 0.0), 4),  # facing +y, rolling to +x: on the robot's right
    ):
        qvel[dof : dof + 2] = velocity
        true = np.array([0.0, 0.0, heading, 0, 0, 0, 0], np.float32)
        assert memory.kind(0, true, 0, start=False) == expected, (heading, velocity)
    player.env.close()
