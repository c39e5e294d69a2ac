from __future__ import annotations

import numpy as np
import pytest
import torch
from dm_control import manipulation
from dm_control.utils import rewards
from torchrl.envs.utils import check_env_specs, step_mdp

from reverie.envs import make_env
from reverie.envs.jaco import TASKS, JacoEnv
from tests.envs.helpers import random_actions as _actions
from tests.envs.helpers import rollout_frames as _frames

SIZE = 32


@pytest.fixture(scope="module")
def reach():
    return JacoEnv(size=SIZE, seed=0)


def test_check_env_specs(reach):
    check_env_specs(reach)
    assert reach.batch_size == torch.Size([])


def test_pixels_state_action(reach):
    td = reach.rollout(3)
    pixels = td["next", "pixels"]
    assert pixels.dtype == torch.uint8
    assert pixels.shape == (3, SIZE, SIZE, 3)
    assert pixels.float().std() > 0
    assert td["next", "state"].shape == (3, 24)
    assert td["next", "state"].dtype == torch.float32
    assert td["action"].shape == (3, 9)
    assert td["next", "reward"].shape == (3, 1)
    assert td["next", "reward"].dtype == torch.float32
    assert list(reach.state_slices) == ["joints_pos", "joints_vel", "tcp_pos", "target_pos"]


def test_state_holds_what_the_reward_uses(reach):
    td = reach.reset()
    for action in _actions(reach, 3):
        td["action"] = action
        nxt = reach.step(td)["next"]
        state = nxt["state"].double().numpy()
        distance = np.linalg.norm(
            state[reach.state_slices["tcp_pos"]] - state[reach.state_slices["target_pos"]]
        )
        # Reach's reward, computed from the state alone.
        expected = rewards.tolerance(distance, bounds=(0, 0.05), margin=0.05)
        assert nxt["reward"].item() == pytest.approx(expected, abs=1e-4)
        td = step_mdp(reach.step(td))


def test_seed_reproducible():
    a = JacoEnv(size=SIZE, seed=5)
    b = JacoEnv(size=SIZE, seed=6)
    actions = _actions(a, 49)
    frames = _frames(a, actions)
    assert frames.shape[0] == 50
    a.set_seed(5)
    assert torch.equal(frames, _frames(a, actions))
    other = _frames(b, actions)
    assert not torch.equal(frames[0], other[0])
    b.set_seed(5)
    assert torch.equal(frames, _frames(b, actions))


def test_time_limit_truncates():
    env = JacoEnv(size=SIZE, seed=0, time_limit=0.2)  # control step 0.04 s
    td = env.rollout(20, break_when_any_done=True)
    assert td.shape == (5,)
    assert td["next", "truncated"][-1].item()
    assert td["next", "done"][-1].item()
    assert not td["next", "terminated"].any()
    assert not td["next", "done"][:-1].any()


def test_lift_brick_builds_steps_and_resets_batched():
    env = JacoEnv(task="lift_brick_vision", size=SIZE, seed=0, num_envs=2, time_limit=0.12)
    check_env_specs(env)
    assert list(env.state_slices)[-2:] == ["target_pos", "target_quat"]
    td = env.rollout(4, break_when_any_done=False)
    assert td["next", "state"].shape == (2, 4, 28)
    assert td["next", "pixels"].shape == (2, 4, SIZE, SIZE, 3)
    assert td["next", "truncated"][:, 2].all()
    # Lift recompiles the model at each episode (the brick's studs are redrawn): a partial
    # reset must follow the new physics of one instance and leave the other as it was.
    last = step_mdp(td[:, -1])
    last["_reset"] = torch.tensor([[True], [False]])
    old_data = env._envs[0].physics.data.ptr
    out = env.reset(last)
    assert env._envs[0].physics.data.ptr is not old_data  # recompiled
    assert torch.equal(out["state"][1], last["state"][1])
    physics, hand = env._envs[0].physics, env._tasks[0].hand
    tcp = torch.as_tensor(physics.bind(hand.tool_center_point).xpos, dtype=torch.float32)
    assert torch.equal(out["state"][0, env.state_slices["tcp_pos"]], tcp)
    out["action"] = torch.zeros(2, 9)
    nxt = env.step(out)["next"]
    assert torch.isfinite(nxt["state"]).all()
    x, y, z = nxt["state"][0, env.state_slices["target_pos"]].tolist()
    # The new brick lies on the table, inside lift's spawn area.
    assert abs(x) <= 0.11 and abs(y) <= 0.11 and abs(z) < 0.01


def test_pixels_match_dm_control_alongside_its_own_rendering():
    # manipulation.load renders front_close with dm_control's own GL context; its reset
    # recompiles the model and frees that context. Neither may disturb JacoEnv's renderer.
    raw = manipulation.load("reach_site_vision", seed=3)
    quality = raw.task.root_entity.mjcf_model.visual.quality
    quality.shadowsize, quality.offsamples = 0, 0
    env = JacoEnv(size=84, seed=3)  # 84: the native size of front_close
    ts, td = raw.reset(), env.reset()
    assert np.array_equal(ts.observation["front_close"][0], td["pixels"].numpy())
    for action in _actions(env, 4):
        ts = raw.step(action.numpy())
        td["action"] = action
        td = env.step(td)["next"]
        assert np.array_equal(ts.observation["front_close"][0], td["pixels"].numpy())
        assert td["reward"].item() == pytest.approx(ts.reward, abs=1e-6)
    # A second episode: dm_control frees its context again, this time after JacoEnv rendered.
    ts, td = raw.reset(), env.reset()
    td["action"] = torch.zeros(9)
    ts, td = raw.step(np.zeros(9)), env.step(td)["next"]
    assert np.array_equal(ts.observation["front_close"][0], td["pixels"].numpy())
    raw.close()


def test_unknown_task():
    with pytest.raises(ValueError, match="Allowed tasks: reach_site_vision"):
        JacoEnv(task="nope")
    assert "lift_brick_vision" in TASKS


def test_make_env():
    env = make_env("jaco", task="reach_site_vision", size=SIZE, seed=0)
    assert isinstance(env, JacoEnv)
    assert env.reset()["pixels"].shape == (SIZE, SIZE, 3)


def test_time_limit_from_the_config_and_a_bad_one():
    # env.time_limit reaches the env through the pipeline's builder: 0.2 s is 5 steps
    from omegaconf import OmegaConf

    from reverie.pipeline import builders

    cfg = OmegaConf.create({"name": "jaco", "task": "reach_site_vision", "size": SIZE,
                            "time_limit": 0.2, "goals": False})  # fmt: skip
    env = builders.make_env(cfg, seed=0)
    td = env.rollout(20, break_when_any_done=True)
    env.close()
    assert td.shape == (5,) and bool(td["next", "truncated"][-1])
    with pytest.raises(ValueError, match="time_limit must be > 0 seconds, got 0"):
        JacoEnv(size=SIZE, time_limit=0)


def test_an_added_camera_renders_from_its_pose_and_a_bad_one_is_named():
    # env.camera reaches the env through the builder; the added camera sits where CAMERAS says
    from omegaconf import OmegaConf

    from reverie.envs.jaco import CAMERAS
    from reverie.pipeline import builders

    cfg = OmegaConf.create({"name": "jaco", "task": "reach_site_vision", "size": SIZE,
                            "time_limit": 0.2, "goals": False, "camera": "steep"})  # fmt: skip
    steep = builders.make_env(cfg, seed=0)
    front = JacoEnv(size=SIZE, seed=0)
    a, b = steep.reset(), front.reset()
    assert torch.equal(a["state"], b["state"])  # the same arm, seen from elsewhere
    assert not torch.equal(a["pixels"], b["pixels"]) and a["pixels"].float().std() > 0
    model, data = steep._physics_instance(0)
    assert np.allclose(data.cam_xpos[model.camera("steep").id], CAMERAS["steep"]["pos"])
    assert np.isclose(model.cam_fovy[model.camera("steep").id], CAMERAS["steep"]["fovy"])
    steep.close(), front.close()
    with pytest.raises(ValueError, match="Unknown camera 'nope'.*front_close.*steep"):
        JacoEnv(size=SIZE, camera="nope")
    with pytest.raises(ValueError, match="Camera index 99 is out of range"):
        JacoEnv(size=SIZE, camera=99, num_envs=2)
