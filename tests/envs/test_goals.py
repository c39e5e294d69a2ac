from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy, check_env_specs, step_mdp

from reverie.envs import make_env
from reverie.envs.dmc import DMCEnv
from reverie.envs.goals import GoalSampler, ReacherGoal
from reverie.envs.jaco import JacoEnv

SIZE = 32
GOAL_KEYS = [("goal", "pixels"), ("goal", "state")]


def _reacher(**kwargs):
    return DMCEnv(domain="reacher", task="easy", size=SIZE, goals=True, **kwargs)


def _manipulator(**kwargs):
    return DMCEnv(domain="manipulator", task="bring_ball", size=SIZE, goals=True, **kwargs)


def _jaco(**kwargs):
    return JacoEnv(task="reach_site_vision", size=SIZE, goals=True, **kwargs)


MAKERS = {"reacher": _reacher, "manipulator": _manipulator, "jaco": _jaco}
DIMS = {"reacher": 2, "manipulator": 2, "jaco": 3}


@pytest.fixture(scope="module")
def envs():
    made = {name: make(seed=0) for name, make in MAKERS.items()}
    yield made
    for env in made.values():
        env.close()


def _rollout(env, steps, seed=0):
    """Reset, then step with seeded random actions; returns the reset td and the steps."""
    gen = torch.Generator().manual_seed(seed)
    spec = env.action_spec
    td = env.reset()
    first, out = td.clone(), []
    for _ in range(steps):
        td["action"] = spec.low + (spec.high - spec.low) * torch.rand(spec.shape, generator=gen)
        td = env.step(td)
        out.append(td["next"].clone())
        td = step_mdp(td)
    return first, torch.stack(out)


def _reacher_fingertip(qpos: np.ndarray) -> np.ndarray:
    """The reacher's fingertip (x, y) by hand: two 0.12 m links from the origin."""
    a, b = qpos[0], qpos[0] + qpos[1]
    return 0.12 * np.array([np.cos(a) + np.cos(b), np.sin(a) + np.sin(b)])


@pytest.mark.parametrize("name", list(MAKERS))
def test_check_env_specs(envs, name):
    env = envs[name]
    check_env_specs(env)
    spec = env.observation_spec
    assert spec["goal", "pixels"].shape == (SIZE, SIZE, 3)
    assert spec["goal", "pixels"].dtype == torch.uint8
    assert spec["goal", "state"].shape == (DIMS[name],)
    assert spec["achieved_goal"].shape == (DIMS[name],)
    assert spec["achieved_goal"].dtype == torch.float32


def test_check_env_specs_batched():
    env = _reacher(seed=0, num_envs=2)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["next", "goal", "pixels"].shape == (2, 3, SIZE, SIZE, 3)
    assert td["next", "achieved_goal"].shape == (2, 3, 2)
    # Each instance draws its own goal.
    assert not torch.equal(td["goal", "state"][0, 0], td["goal", "state"][1, 0])


def test_goal_constant_within_episode_and_new_at_reset(envs):
    env = envs["reacher"]
    first, steps = _rollout(env, 4)
    for key in GOAL_KEYS:
        assert (steps[key] == first[key]).all(), key
    # The arm moves, so the achieved goal does.
    assert not torch.equal(steps["achieved_goal"][-1], first["achieved_goal"])
    again = env.reset()
    assert not torch.equal(again["goal", "state"], first["goal", "state"])
    assert not torch.equal(again["goal", "pixels"], first["goal", "pixels"])


def test_outputs_do_not_share_goal_memory(envs):
    env = envs["reacher"]
    td = env.reset()
    goal = td["goal", "pixels"].clone()
    td["goal", "pixels"].zero_()
    td["action"] = env.action_spec.zero()
    assert torch.equal(env.step(td)["next", "goal", "pixels"], goal)


def test_partial_reset_keeps_other_goals():
    env = _reacher(seed=0, num_envs=2)
    td = env.reset()
    before = td.clone()
    td["_reset"] = torch.tensor([[True], [False]])
    again = env.reset(td)
    for key in [*GOAL_KEYS, "achieved_goal"]:
        assert torch.equal(again[key][1], before[key][1]), key
        assert not torch.equal(again[key][0], before[key][0]), key
    # Stepping only instance 1 keeps instance 0's achieved goal.
    again["action"] = env.action_spec.rand()
    again["_step"] = torch.tensor([False, True])
    out = env.step(again)["next"]
    assert torch.equal(out["achieved_goal"][0], again["achieved_goal"][0])
    assert not torch.equal(out["achieved_goal"][1], again["achieved_goal"][1])
    assert torch.equal(out["goal", "state"], again["goal", "state"])


def test_collector_goal_per_episode():
    env = _reacher(seed=0, num_envs=2, time_limit=0.1)  # episodes of 5 steps
    collector = Collector(
        env, RandomPolicy(env.full_action_spec), frames_per_batch=24, total_frames=24
    )
    batch = next(iter(collector)).reshape(-1)
    collector.shutdown()
    ids = batch["collector", "traj_ids"]
    goals = []
    for traj in ids.unique():
        part = batch[ids == traj]
        assert (part["goal", "state"] == part["goal", "state"][0]).all()
        assert (part["next", "goal", "state"] == part["goal", "state"][0]).all()
        goals.append(part["goal", "state"][0])
    assert len(goals) == 6 and torch.stack(goals).unique(dim=0).shape[0] == 6


@pytest.mark.parametrize("name", list(MAKERS))
def test_goals_follow_the_seed(name):
    a, b, c = MAKERS[name](seed=3), MAKERS[name](seed=3), MAKERS[name](seed=4)
    ta, tb, tc = a.reset(), b.reset(), c.reset()
    for key in GOAL_KEYS:
        assert torch.equal(ta[key], tb[key]), key
        assert not torch.equal(ta[key], tc[key]), key
    # Re-seeding replays the same goals.
    second = a.reset()
    a.set_seed(3)
    assert torch.equal(a.reset()["goal", "state"], ta["goal", "state"])
    assert torch.equal(a.reset()["goal", "pixels"], second["goal", "pixels"])
    for env in (a, b, c):
        env.close()


@pytest.mark.parametrize("name", list(MAKERS))
def test_goal_configuration_matches_goal_state_and_image(envs, name):
    env = envs[name]
    td = env.reset()
    sampler: GoalSampler = env.goal_sampler
    model, data = env._physics_instance(0)
    saved = data.qpos.copy()
    data.qpos[:] = sampler.qpos[0]
    mujoco.mj_forward(model, data)
    achieved = np.empty(DIMS[name], np.float32)
    sampler.task.achieved(model, data, achieved)
    image = np.empty((SIZE, SIZE, 3), np.uint8)
    with env._renderer.current():
        env._renderer.render(model, data, image)
    data.qpos[:] = saved
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(achieved, td["goal", "state"].numpy())
    np.testing.assert_array_equal(image, td["goal", "pixels"].numpy())
    assert not torch.equal(td["goal", "pixels"], td["pixels"])
    assert not torch.allclose(td["goal", "state"], td["achieved_goal"])


def test_reacher_goal_and_achieved_are_the_fingertip(envs):
    env = envs["reacher"]
    first, steps = _rollout(env, 3)
    goal = _reacher_fingertip(env.goal_sampler.qpos[0])
    np.testing.assert_allclose(first["goal", "state"].numpy(), goal, atol=1e-6)
    for td in [first, *steps.unbind(0)]:
        position = td["state"][env.state_slices["position"]].numpy()
        np.testing.assert_allclose(
            td["achieved_goal"].numpy(), _reacher_fingertip(position), atol=1e-6
        )


def test_manipulator_goal_in_target_area_and_achieved_is_the_ball(envs):
    env = envs["manipulator"]
    td = env.reset()
    x, z = td["goal", "state"].tolist()
    assert -0.4 <= x <= 0.4 and 0.1 <= z <= 0.4
    ball = td["state"][env.state_slices["object_pos"]][:2]
    torch.testing.assert_close(td["achieved_goal"], ball)


def test_jaco_goal_in_workspace_and_achieved_is_the_pinch_site(envs):
    env = envs["jaco"]
    for _ in range(3):
        td = env.reset()
        goal = td["goal", "state"].numpy()
        assert (goal >= [-0.2, -0.2, 0.02]).all() and (goal <= [0.2, 0.2, 0.4]).all()
        torch.testing.assert_close(td["achieved_goal"], td["state"][env.state_slices["tcp_pos"]])


@pytest.mark.parametrize("name", list(MAKERS))
def test_goal_sampling_leaves_the_trajectory_unchanged(name):
    make = MAKERS[name]
    with_goals = make(seed=5)
    # The same env that hides the target but draws no goal.
    hidden = make(seed=5)
    task = hidden.goal_sampler.task
    # hiding also moves the reacher's camera, which the next mj_forward takes up
    hidden.goal_sampler.reset = lambda i, model, data, *args: (
        task.hide(model),
        mujoco.mj_forward(model, data),
    )
    plain = make(seed=5)
    plain.goal_sampler = None
    runs = [_rollout(env, 3) for env in (with_goals, hidden, plain)]
    for first, steps in runs[1:]:
        assert torch.equal(first["state"], runs[0][0]["state"])
        assert torch.equal(steps["state"], runs[0][1]["state"])
        assert torch.equal(steps["reward"], runs[0][1]["reward"])
    assert torch.equal(runs[1][0]["pixels"], runs[0][0]["pixels"])
    assert torch.equal(runs[1][1]["pixels"], runs[0][1]["pixels"])
    for env in (with_goals, hidden, plain):
        env.close()


def test_reacher_target_hidden(envs):
    env = envs["reacher"]
    td = env.reset()
    model, data = env._physics_instance(0)
    target = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "target")
    assert model.geom_rgba[target, 3] == 0.0
    # The image does not change when the task's target moves.
    before = np.empty((SIZE, SIZE, 3), np.uint8)
    after = np.empty_like(before)
    saved = model.geom_pos[target].copy()
    with env._renderer.current():
        env._renderer.render(model, data, before)
        model.geom_pos[target, :2] = -saved[:2] if saved[:2].any() else (0.1, 0.1)
        mujoco.mj_forward(model, data)
        env._renderer.render(model, data, after)
    model.geom_pos[target] = saved
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(before, after)
    np.testing.assert_array_equal(before, td["pixels"].numpy())
    # Without goals the target is drawn.
    plain = DMCEnv(domain="reacher", task="easy", size=SIZE, seed=0)
    plain.reset()
    model = plain._physics_instance(0)[0]
    assert model.geom_rgba[target, 3] > 0.0


def test_manipulator_and_jaco_targets_hidden(envs):
    envs["manipulator"].reset()
    model = envs["manipulator"]._physics_instance(0)[0]
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "target_ball")
    assert model.geom_rgba[ball, 3] == 0.0
    envs["jaco"].reset()
    model = envs["jaco"]._physics_instance(0)[0]
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "target_site")
    assert model.site_rgba[site, 3] == 0.0


def test_same_arm_pose_same_goal_image_whatever_the_target():
    # Two instances whose task targets differ render the same goal for the same arm pose.
    task = ReacherGoal()
    env = _reacher(seed=0, num_envs=2)
    env.reset()
    images = []
    for i in range(2):
        model, data = env._physics_instance(i)
        sampler = GoalSampler(task, 1, SIZE, SIZE)
        with env._renderer.current():
            sampler.reset(0, model, data, np.random.RandomState(7), env._renderer)
        images.append(sampler.pixels[0])
    target = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "target")
    targets = [env._physics_instance(i)[0].geom_pos[target] for i in range(2)]
    assert not np.array_equal(targets[0], targets[1])
    np.testing.assert_array_equal(images[0], images[1])


@pytest.mark.parametrize(
    ("name", "kwargs", "value"),
    [
        ("dmc", {"domain": "cheetah", "task": "run"}, "cheetah"),
        ("dmc", {"domain": "manipulator", "task": "bring_peg"}, "bring_peg"),
        ("jaco", {"task": "lift_brick_vision"}, "lift_brick_vision"),
    ],
)
def test_unsupported_task_raises(name, kwargs, value):
    with pytest.raises(ValueError, match=value) as info:
        make_env(name, size=SIZE, goals=True, **kwargs)
    message = str(info.value)
    assert "Supported" in message
    assert ("reacher" in message) if name == "dmc" else ("reach_site_vision" in message)


def test_make_env_passes_goals():
    env = make_env("dmc", domain="reacher", task="easy", size=SIZE, goals=True, seed=0)
    assert ("goal", "pixels") in env.reset().keys(True)
    plain = make_env("dmc", domain="reacher", task="easy", size=SIZE, seed=0)
    assert "goal" not in plain.reset().keys() and plain.goal_sampler is None


def test_episode_still_truncates():
    env = _reacher(seed=0, frame_skip=2, time_limit=0.2)  # 10 suite steps, 5 env steps
    td = env.rollout(20, break_when_any_done=True)
    assert td.batch_size == torch.Size([5])
    assert td["next", "truncated"][-1].item() and not td["next", "terminated"].any()
    assert not td["next", "done"][:-1].any()
    assert (td["next", "goal", "state"] == td["goal", "state"][0]).all()
    # The next episode gets a new goal.
    assert not torch.equal(env.reset()["goal", "state"], td["goal", "state"][0])
