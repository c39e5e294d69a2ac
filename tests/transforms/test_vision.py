"""Contract tests of ColorBlobs and DiscretizeState on the real soccer env."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from reverie.envs.soccer import PRIMITIVES, SoccerShootEnv
from reverie.transforms.vision import (
    BLOB_FIELDS,
    BLOB_INDEX,
    SOCCER_COLORS,
    ColorBlobs,
    DiscretizeState,
    blob_features,
)

EYE = torch.eye(len(PRIMITIVES), dtype=torch.bool)


def blobs(**fields) -> torch.Tensor:
    out = torch.zeros(len(BLOB_FIELDS))
    for name, value in fields.items():
        out[BLOB_INDEX[name]] = value
    return out


def frames(env, n: int, seed: int) -> TensorDict:
    """``n`` random steps (with resets), stacked: the ``next`` entries of each step."""
    actions = torch.randint(len(PRIMITIVES), (n,), generator=torch.Generator().manual_seed(seed))
    td = env.reset()
    out = []
    for a in actions:
        td["action"] = EYE[a]
        step, td = env.step_and_maybe_reset(td)
        out.append(step["next"])
    return torch.stack(out)


# ---------------------------------------------------------------- ColorBlobs
def test_color_blobs_find_the_ball_and_goal_where_the_geometry_puts_them():
    env = SoccerShootEnv(mission=0.0, seed=0)
    td = env.reset()
    found = ColorBlobs()._apply_transform(td["pixels"])
    expected = td["blobs"]
    assert found[BLOB_INDEX["ball_present"]] == 1 and found[BLOB_INDEX["goal_present"]] == 1
    assert found[BLOB_INDEX["keeper_present"]] == 0
    torch.testing.assert_close(found, expected, atol=0.02, rtol=0)
    # off-centre: turn left a little, the ball moves right in the image
    for _ in range(2):
        td["action"] = EYE[3 * 2 + 0]  # left wheel back, right forward: turn left
        td = env.step(td)["next"]
    found = ColorBlobs()._apply_transform(td["pixels"])
    assert found[BLOB_INDEX["ball_x"]] > 0.2
    torch.testing.assert_close(found, td["blobs"], atol=0.02, rtol=0)


def test_color_blobs_on_a_batch_equal_one_by_one_and_keep_the_input():
    env = SoccerShootEnv(keeper=True, mission=0.5, seed=1)
    pixels = frames(env, 12, 1)["pixels"].reshape(3, 4, 48, 64, 3)
    before = pixels.clone()
    colors = ColorBlobs()
    batch = colors._apply_transform(pixels)
    assert batch.shape == (3, 4, len(BLOB_FIELDS))
    single = torch.stack([colors._apply_transform(p) for p in pixels.reshape(-1, 48, 64, 3)])
    torch.testing.assert_close(batch.reshape(12, -1), single)
    assert torch.equal(pixels, before)


def test_color_blobs_features_of_a_drawn_frame():
    # a hand-drawn 8x10 frame: a 2x3 ball at rows 1-2, cols 0-2; posts of heights 4 and 2
    pixels = torch.zeros(8, 10, 3, dtype=torch.uint8)
    pixels[1:3, 0:3] = torch.tensor(SOCCER_COLORS["ball"])
    pixels[2:6, 5] = torch.tensor(SOCCER_COLORS["left_post"])
    pixels[3:5, 9] = torch.tensor(SOCCER_COLORS["right_post"])
    pixels[3:5, 6:9] = torch.tensor(SOCCER_COLORS["goal"]) + 10  # within the tolerance
    out = dict(zip(BLOB_FIELDS, ColorBlobs()._apply_transform(pixels).tolist()))
    assert out["ball_present"] == 1
    assert out["ball_x"] == pytest.approx((1 + 0.5) / 10 * 2 - 1)
    assert out["ball_y"] == pytest.approx((1.5 + 0.5) / 8 * 2 - 1)
    assert out["ball_size"] == pytest.approx(2 / 8) and out["ball_width"] == pytest.approx(3 / 10)
    assert out["goal_size"] == pytest.approx(4 / 8) and out["goal_width"] == pytest.approx(5 / 10)
    # the left post looks taller: the robot is nearer it
    assert out["goal_orientation"] == pytest.approx((2 - 4) / (2 + 4))
    assert out["keeper_present"] == 0 and out["keeper_x"] == 0


def test_color_blobs_colours_are_configurable():
    pixels = torch.zeros(4, 4, 3, dtype=torch.uint8)
    pixels[0, 0] = torch.tensor([0, 255, 0])
    assert ColorBlobs()._apply_transform(pixels)[BLOB_INDEX["ball_present"]] == 0
    green = ColorBlobs(colors={"ball": [(0, 250, 0), (9, 9, 9)]}, tolerance=10)
    assert green._apply_transform(pixels)[BLOB_INDEX["ball_present"]] == 1
    with pytest.raises(ValueError, match="'goalie'"):
        ColorBlobs(colors={"goalie": (1, 2, 3)})
    with pytest.raises(ValueError, match="tolerance"):
        ColorBlobs(tolerance=300)


def test_blob_features_min_pixels():
    rows = torch.zeros(5, 6)
    cols = torch.zeros(5, 6)
    rows[0, 2], cols[0, 3] = 2, 2
    assert blob_features(rows, cols, min_pixels=2)[BLOB_INDEX["ball_present"]] == 1
    assert blob_features(rows, cols, min_pixels=3)[BLOB_INDEX["ball_present"]] == 0


# ---------------------------------------------------------------- DiscretizeState
def test_number_of_states_and_the_visible_grid_first():
    plain = DiscretizeState()
    assert plain.num_states == 11 * 29 and plain.num_visible_states == 243
    assert DiscretizeState(lost="single").num_states == 10 * 28
    assert DiscretizeState(objects=("keeper",), out_keys=["keeper_state"]).num_states == 11
    assert DiscretizeState(objects=("ball", "goal", "keeper"), occluded=True).num_states == (
        12 * 29 * 11
    )
    # indices 0 .. 242: both objects in view, in (ball pos, ball size, goal pos, size, turn)
    grid = list(itertools.product(range(3), repeat=5))
    for index in (0, 1, 2, 3, 100, 242):
        sub = plain.decode(index)
        assert "lost" not in sub["ball"] and "lost" not in sub["goal"]
        b, s, g, t, o = grid[index]
        assert sub["ball"] == (("left", "centre", "right")[b], ("small", "medium", "large")[s])
        assert sub["goal"][2] == ("left", "front", "right")[o]
    assert all("lost" in sum(plain.decode(i).values(), ()) for i in range(243, 319))


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"lost": "single"},
        {"objects": ("keeper",)},
        {"objects": ("goal", "ball", "keeper"), "occluded": True},
    ],
)
def test_decode_encode_round_trip(kwargs):
    ds = DiscretizeState(**kwargs)
    names = [ds.decode(i) for i in range(ds.num_states)]
    assert len({tuple(sorted(n.items())) for n in names}) == ds.num_states
    assert [ds.encode(n) for n in names] == list(range(ds.num_states))
    with pytest.raises(ValueError):
        ds.decode(ds.num_states)


def test_state_index_of_hand_made_blobs():
    ds = DiscretizeState(objects=("ball", "goal", "keeper"), occluded=True)
    seen = blobs(
        ball_present=1,
        ball_x=-0.6,
        ball_size=0.05,
        goal_present=1,
        goal_x=0.0,
        goal_size=0.5,
        goal_orientation=0.3,
        keeper_present=1,
        keeper_x=0.5,
        keeper_size=0.2,
        keeper_width=0.1,
    )
    assert ds.decode(int(ds.state_index(seen))) == {
        "ball": ("left", "small"),
        "goal": ("centre", "large", "right"),
        "keeper": ("right", "medium"),
    }
    gone = blobs(keeper_present=1, keeper_x=0.1, keeper_size=0.4, keeper_width=0.2)
    memory = torch.tensor([0.15, -0.9, 0.1])  # ball last seen behind the keeper, goal left
    sub = ds.decode(int(ds.state_index(gone, memory)))
    assert sub == {"ball": ("occluded",), "goal": ("lost", "left"), "keeper": ("centre", "large")}
    memory = torch.tensor([0.8, 0.9, 0.1])  # the ball was last seen on the right, clear of it
    assert ds.decode(int(ds.state_index(gone, memory)))["ball"] == ("lost", "right")
    # batched blobs give a batch of indices
    both = ds.state_index(torch.stack([seen, gone]), torch.stack([memory, memory]))
    assert both.shape == (2,) and both.dtype == torch.int64


def test_the_bounds_are_the_design_s_constants():
    # the bounds and the lookup are fixed at construction: no state to load, nothing a move
    # changes, as the sub-state names that follow from them cannot change either
    ball = blobs(ball_present=1, ball_x=0.2, ball_size=0.05, goal_present=1, goal_size=0.5)
    assert DiscretizeState().decode(int(DiscretizeState().state_index(ball)))["ball"] == (
        "centre",
        "small",
    )
    ds = DiscretizeState(position_bounds=(-0.5, 0.1))
    assert ds.decode(int(ds.state_index(ball)))["ball"] == ("right", "small")
    assert ds.state_dict() == {}
    ds = ds.to(torch.float64).to(torch.float32)
    assert ds.decode(int(ds.state_index(ball)))["ball"] == ("right", "small")
    # replay samples of any batch shape, and memory, still index as in the env
    batch = torch.stack([ball, blobs(goal_present=1, goal_size=0.5)]).expand(3, 2, -1)
    memory = torch.tensor([[0.2, 0.0], [-0.4, 0.0]]).expand(3, 2, -1)
    index = ds.state_index(batch, memory)
    assert index.shape == (3, 2) and index.dtype == torch.int64
    assert ds.decode(int(index[1, 1]))["ball"] == ("lost", "left")


def test_every_sub_state_is_reached():
    """With the default thresholds, each sub-state of ball and goal occurs in random play."""
    ds = DiscretizeState()
    reached = {o: set() for o in ds.objects}
    for mission in (0.3, 1.0):  # near the ball and goal, and far from them
        base = SoccerShootEnv(render=False, keeper=True, mission=mission, seed=3, time_limit=100)
        td = frames(TransformedEnv(base, ds), 700, 3)
        for index in td["discrete_state"].unique().tolist():
            for o, sub in ds.decode(index).items():
                reached[o].update([sub] if sub[0] == "lost" else enumerate(sub))
    for o in ds.objects:
        assert {(0, "left"), (0, "centre"), (0, "right")} <= reached[o], o
        assert {(1, "small"), (1, "medium"), (1, "large")} <= reached[o], o
        assert {("lost", "left"), ("lost", "right")} <= reached[o], o
    assert {(2, "left"), (2, "front"), (2, "right")} <= reached["goal"]


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="'net'"):
        DiscretizeState(objects=("ball", "net"))
    with pytest.raises(ValueError, match="lost"):
        DiscretizeState(lost="forgotten")
    with pytest.raises(ValueError, match="occluded"):
        DiscretizeState(objects=("goal",), occluded=True)
    with pytest.raises(ValueError, match="position_bounds"):
        DiscretizeState(position_bounds=(0.3, -0.3))


def test_lost_side_is_remembered_in_an_env():
    env = TransformedEnv(SoccerShootEnv(render=False, mission=0.0, seed=0), DiscretizeState())
    ds = env.transform
    td = env.reset()
    assert ds.decode(int(td["discrete_state"]))["ball"][0] == "centre"
    # turn right in place until the ball leaves the image on the left
    subs = []
    for _ in range(20):
        td["action"] = EYE[3 * 0 + 2]
        td = env.step(td)["next"]
        subs.append(ds.decode(int(td["discrete_state"]))["ball"])
    assert ("lost", "left") in subs and ("lost", "right") not in subs
    assert td["discrete_state_last_x"][0] < 0


# ---------------------------------------------------------------- in env, Compose and buffer
@pytest.mark.parametrize("keeper", [False, True])
def test_specs_in_a_transformed_env(keeper):
    objects = ("ball", "goal", "keeper") if keeper else ("ball", "goal")
    env = TransformedEnv(
        SoccerShootEnv(keeper=keeper, seed=0, time_limit=20),
        Compose(
            ColorBlobs(out_keys=["pixel_blobs"]),
            DiscretizeState(in_keys=["pixel_blobs"], objects=objects, occluded=keeper),
            DiscretizeState(objects=("keeper",), out_keys=["keeper_state"], lost="single"),
        ),
    )
    check_env_specs(env, seed=0)
    spec = env.observation_spec
    assert spec["discrete_state"].space.n == env.transform[1].num_states
    assert spec["pixel_blobs"].shape == (len(BLOB_FIELDS),)
    assert "keeper_state_last_x" not in spec.keys()  # no memory needed


def test_in_a_replay_buffer():
    env = TransformedEnv(SoccerShootEnv(mission=0.5, seed=2, time_limit=30), ColorBlobs())
    td = env.rollout(30)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(64), batch_size=8)
    rb.append_transform(ColorBlobs(in_keys=[("next", "pixels")], out_keys=[("next", "found")]))
    rb.append_transform(
        DiscretizeState(in_keys=[("next", "found")], out_keys=[("next", "state_index")])
    )
    rb.extend(td)
    sample = rb.sample()
    torch.testing.assert_close(sample["next", "found"], sample["next", "blobs"])
    reference = DiscretizeState()
    memory = sample["next", "state_index_last_x"]
    expected = reference.state_index(sample["next", "blobs"], memory)
    assert torch.equal(sample["next", "state_index"], expected)
    assert "found" not in rb.storage[:]["next"].keys()  # the storage is left as it was


@pytest.mark.slow
@pytest.mark.parametrize("keeper", [False, True])
def test_rendering_free_state_agrees_with_the_pixel_path(keeper):
    """Discrete states from the env's geometry and from ColorBlobs on pixels agree >= 95%."""
    objects = ("ball", "goal", "keeper") if keeper else ("ball", "goal")
    pixel_env = TransformedEnv(
        SoccerShootEnv(keeper=keeper, mission=0.5, seed=7, time_limit=150),
        Compose(
            ColorBlobs(out_keys=["pixel_blobs"]),
            DiscretizeState(
                in_keys=["pixel_blobs"], out_keys=["pixel_state"], objects=objects, occluded=keeper
            ),
        ),
    )
    free_env = TransformedEnv(
        SoccerShootEnv(render=False, keeper=keeper, mission=0.5, seed=7, time_limit=150),
        DiscretizeState(objects=objects, occluded=keeper),
    )
    steps = 600
    pixel, free = frames(pixel_env, steps, 7), frames(free_env, steps, 7)
    assert torch.equal(pixel["state"], free["state"])  # the same trajectories
    assert int(free["done"].sum()) >= 3  # a few episodes
    visible = (
        free["blobs"][:, BLOB_INDEX["ball_present"]] + free["blobs"][:, BLOB_INDEX["goal_present"]]
    )
    assert (visible > 0).float().mean() > 0.3  # not only "lost" states
    agreement = (pixel["pixel_state"] == free["discrete_state"]).float().mean().item()
    assert agreement >= 0.95, agreement
    # and the features themselves: ColorBlobs measures what the geometry predicts
    close = ((pixel["pixel_blobs"] - free["blobs"]).abs().amax(-1) < 0.05).float().mean()
    assert close >= 0.99, close


# ---------------------------------------------------------------- state designs
def _scene(env, robot, ball):
    env.reset()
    return env.place(robot=robot, ball=ball)


def test_bins_in_degrees_mean_the_same_on_any_lens():
    narrow = SoccerShootEnv(render=False, seed=0)
    wide = SoccerShootEnv(render=False, seed=0, fovy=120.0, width=96, height=72)
    # the ball 15 degrees to the right of the camera's axis, 1.2 m away
    ahead = 1.2
    ball = (0.16 + ahead, -ahead * math.tan(math.radians(15)))
    in_degrees, in_pixels = [], []
    for env in (narrow, wide):
        blobs = _scene(env, (0.0, 0.0, 0.0), ball)["blobs"]
        degrees = DiscretizeState(fov=env.fov, position_bounds=(-10.0, 10.0))
        in_degrees.append(degrees.decode(int(degrees.state_index(blobs)))["ball"])
        pixels = DiscretizeState()
        in_pixels.append(pixels.decode(int(pixels.state_index(blobs)))["ball"])
    assert in_degrees[0] == in_degrees[1] == ("right", "medium")
    assert in_pixels[0][0] == "right" and in_pixels[1][0] == "centre"  # the confound
    # today's image-unit bins are the default lens's degrees
    blobs = _scene(narrow, (0.0, 0.0, 0.0), ball)["blobs"]
    default, same = DiscretizeState(), DiscretizeState(fov=narrow.fov)
    assert int(default.state_index(blobs)) == int(same.state_index(blobs))


def test_alignment_says_the_side_of_the_ball_goal_line_and_remembers_it():
    env = TransformedEnv(
        SoccerShootEnv(render=False, seed=0, fovy=120.0, width=96, height=72),
        DiscretizeState(
            objects=("ball", "goal", "alignment"),
            fov=(133.17355110725893, 120.0),
            alignment_bounds=(-5.0, 5.0),
        ),
    )
    ds = env.transform
    assert ds.num_states == 11 * 29 * 5
    env.reset()

    def alignment(td):
        return ds.decode(int(td["discrete_state"]))["alignment"]

    # on the line behind the ball: aligned; beside it, the goal shows to one side of the ball
    behind = env.base_env.place(robot=(0.0, 0.0, 0.0), ball=(0.6, 0.0))
    assert alignment(env.transform._call(behind)) == ds.dims["alignment"][0][1:2]
    left_of_line = env.base_env.place(robot=(0.0, 0.7, 0.0), ball=(0.8, 0.7))
    assert alignment(env.transform._call(left_of_line)) == ("alignment 2",)  # goal to the right
    right_of_line = env.base_env.place(robot=(0.0, -0.7, 0.0), ball=(0.8, -0.7))
    assert alignment(env.transform._call(right_of_line)) == ("alignment 0",)
    # in an episode: seen right of the line (the goal left of the ball), then turned away
    td = env.reset()
    td.update(env.transform._call(env.base_env.place(robot=(0.0, -0.7, 0.0), ball=(0.8, -0.7))))
    for _ in range(8):  # spin right: the goal leaves the image on the left
        td["action"] = EYE[3 * 0 + 2]
        td = env.step(td)["next"]
    assert ds.decode(int(td["discrete_state"]))["goal"][0] == "lost"
    assert alignment(td) == ("lost", "left")
    with pytest.raises(ValueError, match="'alignment' needs"):
        DiscretizeState(objects=("ball", "alignment"))
    with pytest.raises(ValueError, match="fov"):
        DiscretizeState(fov=(200.0, 45.0))
    with pytest.raises(ValueError, match="inside the lens"):
        DiscretizeState(fov=(60.0, 45.0), position_bounds=(-40.0, 40.0))
    with pytest.raises(ValueError, match="orientation"):
        DiscretizeState(orientation="trapezoid")


def test_more_bins_and_their_names():
    ds = DiscretizeState(
        position_bounds={"ball": (-0.6, -0.2, 0.2, 0.6)}, size_bounds={"ball": (0.1, 0.2, 0.3)}
    )
    assert ds.dims["ball"][0] == ("far left", "left", "centre", "right", "far right")
    assert ds.dims["ball"][1] == ("size 0", "size 1", "size 2", "size 3")
    assert ds.num_states == (5 * 4 + 2) * 29
    seen = blobs(ball_present=1, ball_x=0.7, ball_size=0.25, goal_present=1, goal_size=0.5)
    index = int(ds.state_index(seen))
    assert ds.decode(index)["ball"] == ("far right", "size 2")
    assert ds.digits(index)["ball"] == (4, 2) and ds.digits(index)["goal"] == (1, 2, 1)
    with pytest.raises(ValueError, match="position_bounds"):
        DiscretizeState(position_bounds={"ball": (0.2, 0.1)})


def test_the_one_step_path_gives_the_states_of_the_batched_path():
    ds = DiscretizeState(
        objects=("ball", "goal", "alignment", "keeper"),
        fov=(149.5, 140.0),
        position_bounds={"ball": (-40.0, -20.0, -6.0, 6.0, 20.0, 40.0)},
        alignment_bounds=(-40.0, -15.0, -5.0, 5.0, 15.0, 40.0),
        orientation="shape",
        occluded=True,
    )
    base = SoccerShootEnv(render=False, keeper=True, mission=0.5, seed=1, fovy=140.0)
    td = frames(TransformedEnv(base, ds), 150, 1)
    blobs, memory = td["blobs"].numpy(), td["discrete_state_last_x"].numpy()
    tables = ds._tables()
    kinds = set()
    for row in range(len(blobs)):
        # the memory after a step holds what the step saw, and the earlier memory elsewhere
        last, index = ds._scalar(tables, blobs[row].tolist(), memory[row].tolist())
        assert index == int(td["discrete_state"][row]), row
        assert np.array_equal(np.array(last, np.float32), memory[row])
        kinds.add(tuple(sub[0] in ("lost", "occluded") for sub in ds.decode(index).values()))
    assert len(kinds) >= 3  # objects in view and out of it
    # the whole batch at once, as replay samples are indexed
    index = ds.state_index(td["blobs"], td["discrete_state_last_x"])
    assert torch.equal(index, td["discrete_state"])


def test_reset_memory_is_what_a_reset_writes():
    ds = DiscretizeState(lost="side")  # remembers where each object was last seen
    assert ds.needs_memory
    env = TransformedEnv(SoccerShootEnv(render=False, mission=1.0, seed=5, time_limit=50), ds)
    seen = 0
    for seed in range(12):  # starts with and without the ball or the goal in view
        env.set_seed(seed)
        td = env.reset()
        memory = ds.reset_memory(td["blobs"].numpy())
        assert np.array_equal(memory, td[ds.memory_key].numpy())
        seen += bool(np.any(memory != 0))
    assert 0 < seen < 12
