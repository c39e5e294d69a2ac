from __future__ import annotations

import numpy as np
import pytest
import torch
from dm_control import suite
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy, check_env_specs, step_mdp

from reverie.envs import make_env
from reverie.envs.dmc import DMCEnv
from tests.envs.helpers import random_actions as _actions
from tests.envs.helpers import rollout_frames as _frames

SIZE = 32


def test_check_env_specs_unbatched():
    env = DMCEnv(size=SIZE, seed=0)
    check_env_specs(env)
    assert env.batch_size == torch.Size([])


def test_check_env_specs_batched():
    env = DMCEnv(size=SIZE, seed=0, num_envs=2)
    check_env_specs(env)
    td = env.rollout(3)
    assert td.batch_size == torch.Size([2, 3])
    assert td["next", "pixels"].shape == (2, 3, SIZE, SIZE, 3)


@pytest.mark.parametrize(
    ("domain", "task", "state_dim", "action_dim"),
    [("reacher", "easy", 6, 2), ("point_mass", "easy", 4, 2), ("cheetah", "run", 17, 6)],
)
def test_pixels_state_action(domain, task, state_dim, action_dim):
    env = DMCEnv(domain=domain, task=task, size=SIZE, seed=0)
    td = env.rollout(2)
    pixels = td["next", "pixels"]
    assert pixels.dtype == torch.uint8
    assert pixels.shape == (2, SIZE, SIZE, 3)
    assert pixels.float().std() > 0  # an actual image, not a blank buffer
    assert td["next", "state"].shape == (2, state_dim)
    assert td["next", "state"].dtype == torch.float32
    assert td["action"].shape == (2, action_dim)
    assert td["next", "reward"].shape == (2, 1)
    assert td["next", "reward"].dtype == torch.float32
    assert env.state_slices[next(reversed(env.state_slices))].stop == state_dim


def test_reacher_state_matches_suite_layout():
    env = DMCEnv(size=SIZE, seed=0)
    assert list(env.state_slices) == ["position", "to_target", "velocity"]
    state = env.reset()["state"]
    physics = env._envs[0].physics
    torch.testing.assert_close(
        state[env.state_slices["position"]],
        torch.as_tensor(physics.position(), dtype=torch.float32),
    )


def test_seed_reproducible():
    a = DMCEnv(size=SIZE, seed=3)
    b = DMCEnv(size=SIZE, seed=3)
    c = DMCEnv(size=SIZE, seed=4)
    actions = _actions(a, 49)
    frames = _frames(a, actions)
    assert frames.shape[0] == 50
    assert torch.equal(frames, _frames(b, actions))
    assert not torch.equal(frames[0], _frames(c, actions)[0])
    c.set_seed(3)
    assert torch.equal(frames, _frames(c, actions))


@pytest.mark.parametrize(
    "kwargs", [{"time_limit": 0.1}, {"environment_kwargs": {"time_limit": 0.1}}]
)
def test_time_limit_truncates(kwargs):
    # reacher's control step is 0.02 s.
    env = DMCEnv(size=SIZE, seed=0, **kwargs)
    td = env.rollout(20, break_when_any_done=True)
    assert td.shape == (5,)
    assert td["next", "truncated"][-1].item()
    assert not td["next", "terminated"].any()
    assert td["next", "done"][-1].item()
    assert not td["next", "done"][:-1].any()


def test_frame_skip_sums_rewards():
    # cartpole swingup's reward is smooth and positive, so a sum differs from either term.
    one = DMCEnv(domain="cartpole", task="swingup", size=SIZE, seed=1)
    two = DMCEnv(domain="cartpole", task="swingup", size=SIZE, seed=1, frame_skip=2)
    action = torch.tensor([0.5])
    td1, td2 = one.reset(), two.reset()
    rewards = []
    for _ in range(2):
        td1["action"] = action
        td1 = one.step(td1)
        rewards.append(td1["next", "reward"])
        td1 = step_mdp(td1)
    assert rewards[0].item() > 0 and rewards[1].item() > 0
    td2["action"] = action
    td2 = two.step(td2)["next"]
    torch.testing.assert_close(td2["reward"], rewards[0] + rewards[1])
    assert torch.equal(td2["pixels"], td1["pixels"])
    assert torch.equal(td2["state"], td1["state"])


def test_partial_reset_keeps_other_instances():
    env = DMCEnv(size=SIZE, seed=0, num_envs=2)
    alone = DMCEnv(size=SIZE, seed=1)  # what instance 1 (seed 0 + 1) does on its own
    actions = _actions(env, 2)
    td, ref = env.reset(), alone.reset()
    assert torch.equal(td["pixels"][1], ref["pixels"])
    td["action"], ref["action"] = actions[0], actions[0, 1]
    td, ref = step_mdp(env.step(td)), step_mdp(alone.step(ref))
    before = td.clone()
    td["_reset"] = torch.tensor([[True], [False]])
    out = env.reset(td)
    assert not out["done"].any()
    assert torch.equal(out["pixels"][1], before["pixels"][1])
    assert torch.equal(out["state"][1], before["state"][1])
    assert not torch.equal(out["state"][0], before["state"][0])
    # The instance that was not reset goes on from where it was.
    out["action"], ref["action"] = actions[1], actions[1, 1]
    after, ref = env.step(out)["next"], alone.step(ref)["next"]
    assert torch.equal(after["state"][1], ref["state"])
    assert torch.equal(after["pixels"][1], ref["pixels"])


def test_collector_resets_on_time_limit():
    env = DMCEnv(size=SIZE, seed=0, num_envs=2, time_limit=0.1)
    collector = Collector(
        env, RandomPolicy(env.full_action_spec), frames_per_batch=24, total_frames=24
    )
    batch = next(iter(collector))
    collector.shutdown()
    assert batch["next", "truncated"].sum() == 4  # 12 steps per instance, episodes of 5
    # The step after a time limit starts a new episode.
    steps = batch["collector", "traj_ids"]
    assert steps[0].unique().numel() == 3


def test_pixels_match_dm_control_render():
    # The same image as dm_control's physics.render with the same fast settings, with both
    # renderers used in turn on one thread.
    raw = suite.load("cheetah", "run", task_kwargs={"random": 5})
    raw.physics.model.vis.quality.shadowsize = 0
    raw.physics.model.vis.quality.offsamples = 0
    env = DMCEnv(domain="cheetah", task="run", size=SIZE, seed=5)
    raw.reset()
    td = env.reset()
    assert np.array_equal(raw.physics.render(SIZE, SIZE, camera_id=0), td["pixels"].numpy())
    for action in _actions(env, 4):
        ts = raw.step(action.numpy())
        td["action"] = action
        td = env.step(td)["next"]
        assert np.array_equal(raw.physics.render(SIZE, SIZE, camera_id=0), td["pixels"].numpy())
        assert td["reward"].item() == pytest.approx(ts.reward, abs=1e-6)
    raw.close()


def test_unknown_domain_and_task():
    with pytest.raises(ValueError, match="Allowed domains: .*reacher"):
        DMCEnv(domain="nope")
    with pytest.raises(ValueError, match="Allowed tasks: easy, hard"):
        DMCEnv(domain="reacher", task="nope")


def test_make_env_and_camera_by_name():
    env = make_env("dmc", domain="point_mass", task="easy", size=SIZE, camera="cam0", seed=0)
    assert isinstance(env, DMCEnv)
    assert env.reset()["pixels"].shape == (SIZE, SIZE, 3)
    with pytest.raises(ValueError, match="Unknown camera"):
        DMCEnv(size=SIZE, camera="nope")
