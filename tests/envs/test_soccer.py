from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from reverie.envs import env_kwargs, make_env
from reverie.envs.soccer import (
    CAMERA_AHEAD,
    KEEPER_RANGE,
    KEEPER_X,
    PRIMITIVES,
    STATE_FIELDS,
    SoccerShootEnv,
)
from reverie.transforms.vision import BLOB_FIELDS, BLOB_INDEX, COLOR_CLASSES, ColorBlobs

FORWARD, STOP, BACKWARD = 0, 1, 2
EYE = torch.eye(len(PRIMITIVES), dtype=torch.bool)


def primitive(left: int, right: int) -> torch.Tensor:
    return EYE[3 * left + right]


def drive(env, td, actions):
    """Step ``actions`` (primitive indices); return the ``next`` tensordicts."""
    out = []
    for a in actions:
        td["action"] = EYE[a]
        td = env.step(td)["next"]
        out.append(td)
        if td["done"]:
            break
    return out


def random_actions(n: int, seed: int) -> torch.Tensor:
    return torch.randint(len(PRIMITIVES), (n,), generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("render", [False, True])
@pytest.mark.parametrize("keeper", [False, True])
def test_check_env_specs(render, keeper):
    env = SoccerShootEnv(render=render, keeper=keeper, seed=0, time_limit=20)
    check_env_specs(env, seed=0)
    keys = set(env.observation_spec.keys())
    assert ("pixels" in keys) == render
    assert {"blobs", "state", "scored", "collision"} <= keys


def test_registry_and_keyword_only_kwargs():
    env = make_env("soccer_shoot", render=False, seed=0)
    assert isinstance(env, SoccerShootEnv)
    for name in (
        "width",
        "height",
        "render",
        "keeper",
        "keeper_speed",
        "mission",
        "reward_mode",
        "time_limit",
        "frame_skip",
        "seed",
    ):
        assert name in env_kwargs("soccer_shoot")
    with pytest.raises(TypeError):
        SoccerShootEnv(64)  # noqa  (keyword-only)


def test_keys_dtypes_and_shapes():
    env = SoccerShootEnv(width=40, height=30, seed=0)
    reset = env.reset()
    step = drive(env, reset, [STOP])[0]
    for td in (reset, step):
        assert td["pixels"].dtype == torch.uint8 and td["pixels"].shape == (30, 40, 3)
        assert td["blobs"].dtype == torch.float32 and td["blobs"].shape == (len(BLOB_FIELDS),)
        assert td["state"].dtype == torch.float32 and td["state"].shape == (len(STATE_FIELDS),)
        assert td["scored"].dtype == torch.bool and td["scored"].shape == (1,)
        assert td["collision"].dtype == torch.bool and td["collision"].shape == (1,)
    assert step["reward"].shape == (1,)
    assert env.action_spec.shape == (9,) and env.action_spec.dtype == torch.bool
    assert "pixels" not in SoccerShootEnv(render=False, seed=0).reset().keys()


def test_primitives_order():
    assert len(PRIMITIVES) == 9
    assert PRIMITIVES[0][:2] == ("forward", "forward")
    assert PRIMITIVES[4][:2] == ("stop", "stop")
    assert PRIMITIVES[8][:2] == ("backward", "backward")
    assert PRIMITIVES[3 * FORWARD + BACKWARD][:2] == ("forward", "backward")
    for p in PRIMITIVES:
        sign = {"forward": 1, "stop": 0, "backward": -1}
        assert np.sign(p.left_speed) == sign[p.left] and np.sign(p.right_speed) == sign[p.right]
    # left wheel forward, right wheel back: the robot turns clockwise (to its right)
    env = SoccerShootEnv(render=False, mission=0.0, seed=0)
    td = env.reset()
    heading = td["state"][STATE_FIELDS.index("robot_heading")]
    after = drive(env, td, [3 * FORWARD + BACKWARD])[0]["state"][2]
    assert after < heading


def test_seeding_reproduces_and_seeds_differ():
    actions = random_actions(60, 0)

    def run(seed):
        env = SoccerShootEnv(render=False, keeper=True, seed=seed)
        td = env.reset()
        states = [td["state"]]
        for a in actions:
            td["action"] = EYE[a]
            _, td = env.step_and_maybe_reset(td)
            states.append(td["state"])
        return torch.stack(states)

    torch.testing.assert_close(run(3), run(3), rtol=0, atol=0)
    assert not torch.equal(run(3)[0], run(4)[0])


def _lockstep(envs, actions):
    """Step every env with the same actions; yield their ``"next"`` tensordicts at each step."""
    tds = [env.reset() for env in envs]
    for a in actions:
        outs = []
        for i, env in enumerate(envs):
            tds[i]["action"] = EYE[a]
            out, tds[i] = env.step_and_maybe_reset(tds[i])
            outs.append(out["next"])
        yield outs


def test_rendering_free_env_follows_the_same_trajectory():
    actions = random_actions(80, 1)
    envs = [SoccerShootEnv(render=r, keeper=True, seed=5) for r in (True, False)]
    for outs in _lockstep(envs, actions):
        assert torch.equal(outs[0]["state"], outs[1]["state"])
        assert torch.equal(outs[0]["blobs"], outs[1]["blobs"])
        assert torch.equal(outs[0]["reward"], outs[1]["reward"])


def test_forward_from_the_easiest_mission_scores():
    env = SoccerShootEnv(render=False, mission=0.0, seed=0)
    td = env.reset()
    state = dict(zip(STATE_FIELDS, td["state"].tolist()))
    # the ball straight ahead of the robot, in front of the goal's centre
    assert state["ball_y"] == state["robot_y"] == 0.0 and state["robot_heading"] == 0.0
    assert state["robot_x"] < state["ball_x"] < 2.0
    blobs = td["blobs"]
    assert blobs[BLOB_INDEX["ball_present"]] == 1 and abs(blobs[BLOB_INDEX["ball_x"]]) < 0.05
    assert blobs[BLOB_INDEX["goal_present"]] == 1 and abs(blobs[BLOB_INDEX["goal_x"]]) < 0.05
    assert blobs[BLOB_INDEX["goal_orientation"]] == 0
    steps = drive(env, td, [3 * FORWARD + FORWARD] * 100)
    rewards = torch.cat([s["reward"] for s in steps])
    assert steps[-1]["scored"].item() and steps[-1]["terminated"].item()
    assert not steps[-1]["truncated"].item()
    assert rewards.sum().item() == 3.0 and rewards[-1].item() == 3.0
    assert len(steps) < 60


def test_leaving_the_field_terminates_without_reward():
    env = SoccerShootEnv(render=False, mission=0.0, seed=0)
    env.reset()
    td = env.place(robot=(0.0, 1.0, math.pi / 2), ball=(-1.0, -1.0))
    steps = drive(env, td, [0] * 60)
    last = steps[-1]
    assert last["terminated"].item() and not last["truncated"].item()
    assert not last["scored"].item() and last["reward"].item() == 0.0
    assert last["state"][STATE_FIELDS.index("robot_y")] >= 1.5
    assert len(steps) < 40


def test_ball_out_terminates():
    env = SoccerShootEnv(render=False, seed=0)
    env.reset()
    # the ball just inside the side line, the robot pushing it over
    td = env.place(robot=(0.0, 1.05, math.pi / 2), ball=(0.0, 1.4))
    last = drive(env, td, [0] * 30)[-1]
    assert last["terminated"].item() and not last["scored"].item()
    assert last["state"][STATE_FIELDS.index("ball_y")] >= 1.5


def test_time_limit_truncates():
    env = SoccerShootEnv(render=False, time_limit=5, seed=0)
    steps = drive(env, env.reset(), [4] * 10)
    assert len(steps) == 5
    assert steps[-1]["truncated"].item() and not steps[-1]["terminated"].item()
    assert not any(s["done"].item() for s in steps[:-1])


@pytest.mark.parametrize("mode", ["avoid", "shoot"])
def test_keeper_collision(mode):
    env = SoccerShootEnv(render=False, keeper=True, keeper_speed=0.0, reward_mode=mode, seed=0)
    env.reset()
    td = env.place(robot=(1.2, 0.0, 0.0), ball=(-1.0, 1.0), keeper_y=0.0)
    steps = drive(env, td, [0] * 40)
    collision = torch.cat([s["collision"] for s in steps])
    reward = torch.cat([s["reward"] for s in steps])
    assert collision.any() and not steps[-1]["done"].item()  # a collision does not end a trial
    if mode == "avoid":
        assert torch.equal(reward, torch.where(collision, -1.0, 0.0))
    else:
        assert (reward == 0).all()
    # a still keeper stays put (up to the give of a contact)
    assert abs(steps[-1]["state"][STATE_FIELDS.index("keeper_y")]) < 1e-3
    assert steps[-1]["state"][STATE_FIELDS.index("keeper_x")] == pytest.approx(KEEPER_X)


def test_keeper_chases_the_robot_it_sees():
    env = SoccerShootEnv(render=False, keeper=True, keeper_speed=1.0, seed=0)
    env.reset()
    td = env.place(robot=(0.5, 1.0, 0.0), ball=(-1.0, -1.0), keeper_y=-KEEPER_RANGE)
    steps = drive(env, td, [4] * 40)
    ys = [s["state"][STATE_FIELDS.index("keeper_y")].item() for s in steps]
    assert ys[-1] > 0.0 and ys[-1] > ys[len(ys) // 2] > ys[0]  # it runs towards the robot
    assert all(abs(y) <= KEEPER_RANGE + 1e-6 for y in ys)


def test_mission_and_keeper_speed_apply_at_the_next_reset():
    env = SoccerShootEnv(render=False, keeper=True, mission=1.0, seed=0)
    starts = {tuple(env.reset()["state"][:5].tolist()) for _ in range(3)}
    assert len(starts) == 3  # arbitrary starts
    env.set_mission(0.0)
    env.set_keeper_speed(0.0)
    assert env.mission == 1.0 and env.keeper_speed == 1.0
    easy = env.reset()["state"]
    assert env.mission == 0.0 and env.keeper_speed == 0.0
    assert easy[1] == 0.0 and easy[4] == 0.0 and easy[2] == 0.0
    # a keeper at speed 0 never moves
    start = env.reset()["state"][STATE_FIELDS.index("keeper_y")]
    td = drive(env, env.place(), [4] * 10)[-1]
    assert abs(td["state"][STATE_FIELDS.index("keeper_y")] - start) < 1e-6
    # a middle mission starts between the two
    env.set_mission(0.5)
    mid = torch.stack([env.reset()["state"][3] for _ in range(20)])
    assert (mid != easy[3]).all() and mid.min() > -1.8


def test_bad_values_are_refused_with_the_allowed_ones():
    for kwargs, words in [
        ({"reward_mode": "score"}, ["'score'", "shoot", "avoid"]),
        ({"mission": 1.5}, ["mission", "1.5", "[0, 1]"]),
        ({"keeper_speed": -0.1}, ["keeper_speed", "[0, 1]"]),
        ({"time_limit": 0}, ["time_limit", ">= 1"]),
        ({"frame_skip": 0}, ["frame_skip"]),
        ({"width": 4}, ["width", ">= 8"]),
    ]:
        with pytest.raises(ValueError) as err:
            SoccerShootEnv(render=False, **kwargs)
        for word in words:
            assert word in str(err.value), (kwargs, str(err.value))
    env = SoccerShootEnv(render=False)
    with pytest.raises(ValueError, match="mission"):
        env.set_mission(2.0)
    with pytest.raises(ValueError, match="keeper"):
        env.place(keeper_y=0.0)


def test_geometric_labels_are_the_rendered_pixels():
    """The rendering-free view is, pixel for pixel, what MuJoCo draws (colour by colour)."""
    env = SoccerShootEnv(keeper=True, mission=0.5, seed=2)
    colors = ColorBlobs()
    td = env.reset()
    mismatched, seen = 0, 0
    for a in random_actions(100, 2):
        td["action"] = EYE[a]
        out, td = env.step_and_maybe_reset(td)
        masks = colors.class_masks(out["next", "pixels"]).numpy()
        labels = env.labels
        geometric = np.stack([labels == k + 1 for k in range(len(COLOR_CLASSES))])
        mismatched += int((masks != geometric).sum())
        seen += int(geometric.sum())
    assert seen > 5_000  # objects were in view
    assert mismatched <= 0.002 * seen  # a few edge pixels of the tessellated ball


def test_a_wider_lens_sees_what_the_default_one_misses():
    ball_at_50_degrees = {"robot": (0.0, 0.0, 0.0), "ball": (1.0, math.tan(math.radians(50)))}
    narrow = SoccerShootEnv(render=False, seed=0)
    wide = SoccerShootEnv(render=False, seed=0, fovy=120.0, width=96, height=72)
    assert narrow.fov[1] == 45.0 and narrow.fov[0] == pytest.approx(57.8, abs=0.1)
    assert wide.fov[0] == pytest.approx(133.2, abs=0.1)
    seen = []
    for env in (narrow, wide):
        env.reset()
        blobs = env.place(**ball_at_50_degrees)["blobs"]
        seen.append(blobs[BLOB_INDEX["ball_present"]].item())
        if seen[-1]:
            # on the left, where a 133-degree lens puts the ball's bearing from the camera
            ahead, side = 1.0 - CAMERA_AHEAD, ball_at_50_degrees["ball"][1]
            expected = -(side / ahead) / math.tan(math.radians(wide.fov[0] / 2))
            assert blobs[BLOB_INDEX["ball_x"]].item() == pytest.approx(expected, abs=0.05)
    assert seen == [0.0, 1.0]
    for bad in (0.0, 171.0, "wide"):
        with pytest.raises(ValueError, match="fovy"):
            SoccerShootEnv(render=False, fovy=bad)


def test_goal_shape_needs_both_posts_in_view():
    env = SoccerShootEnv(render=False, seed=0)
    env.reset()
    # near the goal, off its axis to the left, facing its centre: both posts seen, the left
    # one nearer and taller
    whole = env.place(robot=(1.0, 0.6, math.atan2(-0.6, 1.2)), ball=(-1.5, -1.0))["blobs"]
    assert whole[BLOB_INDEX["goal_shape"]] < 0
    assert whole[BLOB_INDEX["goal_shape"]] == whole[BLOB_INDEX["goal_orientation"]]
    # the goal at the image's left edge: only the right post in view reads +1, the shape 0
    edge = env.place(robot=(0.0, 0.0, math.radians(-20)), ball=(-1.5, -1.0))["blobs"]
    assert edge[BLOB_INDEX["goal_present"]] == 1
    assert edge[BLOB_INDEX["goal_orientation"]] in (-1.0, 1.0)
    assert edge[BLOB_INDEX["goal_shape"]] == 0


@pytest.mark.slow
def test_wide_lens_pixels_agree_with_the_rendering_free_blobs():
    actions = random_actions(50, 3)
    kwargs = {"fovy": 140.0, "width": 96, "height": 72, "camera_height": 0.25}
    kwargs.update(mission=0.5, seed=4)
    envs = [SoccerShootEnv(render=r, **kwargs) for r in (True, False)]
    colors = ColorBlobs()
    close = 0
    for outs in _lockstep(envs, actions):
        found = colors._apply_transform(outs[0]["pixels"])
        close += int((found - outs[1]["blobs"]).abs().max() < 0.05)
    assert close >= 0.97 * len(actions), close


def test_a_raised_camera_looks_down_on_the_ball_it_pushes():
    touching = {"robot": (0.0, 0.0, 0.0), "ball": (0.26, 0.0)}  # against the robot's face
    views, labels = [], []
    for height in (0.2, 0.25):
        env = SoccerShootEnv(
            render=False, seed=0, fovy=140.0, width=128, height=96, camera_height=height
        )
        env.reset()
        views.append(env.place(**touching)["blobs"])
        labels.append(env.labels)
    for blobs in views:  # straight ahead either way
        assert blobs[BLOB_INDEX["ball_present"]] == 1 and abs(blobs[BLOB_INDEX["ball_x"]]) < 0.05
    # from 0.25 m the whole ball lies below the horizon, lower in the image than from 0.2 m
    assert views[1][BLOB_INDEX["ball_y"]] > views[0][BLOB_INDEX["ball_y"]] + 0.03
    assert not (labels[1][: 96 // 2] == 1).any()
    for bad in (0.0, 0.3, None):
        with pytest.raises(ValueError, match="camera_height"):
            SoccerShootEnv(render=False, camera_height=bad)


def test_keep_ball_in_bounces_the_ball_and_ends_only_when_the_robot_leaves():
    env = SoccerShootEnv(render=False, seed=0, keep_ball_in=True)
    env.reset()
    # the robot pushing the ball at the side line: the ball stays in, the trial goes on
    td = env.place(robot=(0.0, 0.95, math.pi / 2), ball=(0.0, 1.25))
    steps = drive(env, td, [0] * 20)
    ball_y = [s["state"][STATE_FIELDS.index("ball_y")].item() for s in steps]
    assert max(ball_y) > 1.3 and max(ball_y) < 1.5  # it reached the line, and stayed in
    assert not any(s["done"].item() for s in steps)
    # the robot crossing the line ends it
    env.reset()
    out = drive(env, env.place(robot=(0.0, 1.2, math.pi / 2), ball=(-1.0, -1.0)), [0] * 40)
    assert out[-1]["terminated"].item() and not out[-1]["scored"].item()
    assert out[-1]["state"][STATE_FIELDS.index("robot_y")] >= 1.5
    # the goal's mouth stays open
    env.reset()
    goal = drive(env, env.place(robot=(1.1, 0.0, 0.0), ball=(1.45, 0.0)), [0] * 60)
    assert goal[-1]["scored"].item()
    # a missed shot beside the goal does not end the trial
    env.reset()
    miss = drive(env, env.place(robot=(1.1, 0.9, 0.0), ball=(1.45, 0.9)), [0] * 20)
    assert not any(s["done"].item() for s in miss)
    assert miss[-1]["state"][STATE_FIELDS.index("ball_x")] < 2.0


def test_the_walls_are_unseen():
    envs = [SoccerShootEnv(seed=1, keep_ball_in=k, mission=1.0) for k in (True, False)]
    tds = [env.reset() for env in envs]
    for a in random_actions(10, 5):
        outs = []
        for i, env in enumerate(envs):
            tds[i]["action"] = EYE[a]
            out, tds[i] = env.step_and_maybe_reset(tds[i])
            outs.append(out["next"])
        assert torch.equal(outs[0]["state"], outs[1]["state"])  # no wall met yet
        assert torch.equal(outs[0]["pixels"], outs[1]["pixels"])
