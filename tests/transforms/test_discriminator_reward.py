from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Composite, LazyTensorStorage, ReplayBuffer, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from reverie.envs import make_env
from reverie.modules.discriminator import make_discriminator
from reverie.transforms.rewards import DiscriminatorReward, discriminator_reward


def test_the_three_formulas():
    logit = torch.tensor([-2.0, 0.0, 3.0])
    d = torch.sigmoid(logit)
    assert torch.allclose(discriminator_reward(logit, "airl"), d.log() - (1 - d).log(), atol=1e-5)
    assert torch.allclose(discriminator_reward(logit, "gail"), -(1 - d).log(), atol=1e-5)
    assert torch.allclose(discriminator_reward(logit, "logd"), d.log(), atol=1e-5)
    # stable far in the tails, where ln(1 - D) would underflow
    assert torch.isfinite(discriminator_reward(torch.tensor([80.0]), "gail")).all()
    assert discriminator_reward(torch.tensor([-80.0]), "logd").item() == pytest.approx(-80.0)
    with pytest.raises(ValueError, match="formula"):
        discriminator_reward(logit, "wgan")


def _constant_disc(value: float) -> TensorDictModule:
    return TensorDictModule(
        lambda s: torch.full((*s.shape[:-1], 1), value),
        in_keys=["state"],
        out_keys=["discriminator_logit"],
    )


@pytest.mark.parametrize("formula", ["airl", "gail", "logd"])
def test_replaces_the_env_reward_in_crafter(formula):
    env = TransformedEnv(
        make_env("crafter", size=32, length=50, seed=0),
        DiscriminatorReward(_constant_disc(0.5), formula=formula),
    )
    check_env_specs(env, seed=0)
    td = env.rollout(20)
    expected = {"airl": 0.5, "gail": math.log1p(math.exp(0.5)), "logd": -math.log1p(math.exp(-0.5))}
    assert torch.allclose(
        td["next", "reward"], torch.full_like(td["next", "reward"], expected[formula])
    )


def test_live_discriminator_in_a_replay_buffer():
    disc = make_discriminator(["state"], 22, hidden=8)
    data = make_env("crafter", size=32, length=50, seed=0).rollout(10)
    rb = ReplayBuffer(storage=LazyTensorStorage(20), batch_size=10)
    rb.append_transform(DiscriminatorReward(disc))
    rb.extend(data)
    first = rb.sample()["next", "reward"]
    with torch.no_grad():
        for p in disc.parameters():
            p.add_(0.5)
    second = rb.sample()["next", "reward"]
    assert not torch.allclose(first.sort(0).values, second.sort(0).values)
    td = DiscriminatorReward(disc)(TensorDict(state=torch.zeros(4, 22), batch_size=[4]))
    assert td["reward"].shape == (4, 1)


@pytest.mark.parametrize("which", ["discriminator", "latent_distance"])
def test_reward_transforms_keep_the_reward_spec_of_torchrl_dmcontrol_wrapper(which):
    """TorchRL's own DMControlWrapper declares float64 rewards: the reward written keeps it."""
    from dm_control import suite
    from torchrl.envs import DMControlWrapper

    from reverie.transforms import LatentDistanceReward

    if which == "discriminator":
        transform = DiscriminatorReward(make_discriminator(["position"], 2, hidden=8))
    else:  # any two float64 vectors of the obs stand in for a latent and its goal
        transform = LatentDistanceReward(latent_key="position", goal_key="to_target")
    base = DMControlWrapper(suite.load("reacher", "easy", task_kwargs={"random": 0}))
    assert base.full_reward_spec["reward"].dtype == torch.float64
    env = TransformedEnv(base, transform)
    check_env_specs(env)
    fresh = TransformedEnv(
        DMControlWrapper(suite.load("reacher", "easy", task_kwargs={"random": 1})),
        DiscriminatorReward(make_discriminator(["position"], 2, hidden=8))
        if which == "discriminator"
        else LatentDistanceReward(latent_key="position", goal_key="to_target"),
    )
    reward = fresh.rollout(4)["next", "reward"]  # no spec asked for first
    assert reward.dtype == torch.float64 and reward.shape == (4, 1)


class _Drift(EnvBase):
    """A torchrl env written from scratch: a 3-vector drifts by the action; reward +1, float16.

    It declares its own specs, with a reward of shape ``(1,)`` and dtype float16 (neither
    ours nor DMControlWrapper's), so the reward transforms must keep what the env declares.
    """

    def __init__(self, seed: int = 0):
        super().__init__(batch_size=())
        self.observation_spec = Composite(
            position=Unbounded(shape=(3,), dtype=torch.float32),
            target=Unbounded(shape=(3,), dtype=torch.float32),
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(3,))
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float16)
        self._generator = torch.Generator().manual_seed(seed)

    def _reset(self, tensordict=None):
        return TensorDict(
            position=torch.zeros(3),
            target=torch.rand(3, generator=self._generator),
            done=torch.zeros(1, dtype=torch.bool),
            terminated=torch.zeros(1, dtype=torch.bool),
        )

    def _step(self, tensordict):
        position = tensordict["position"] + 0.1 * tensordict["action"]
        target = tensordict["target"]
        return TensorDict(
            position=position,
            target=target,
            reward=torch.ones(1, dtype=torch.float16),  # the env's own: +1 every step
            done=torch.zeros(1, dtype=torch.bool),
            terminated=torch.zeros(1, dtype=torch.bool),
        )

    def _set_seed(self, seed):
        self._generator.manual_seed(int(seed or 0))


@pytest.mark.parametrize("which", ["discriminator", "latent_distance"])
def test_reward_transforms_keep_the_reward_spec_of_a_torchrl_env_made_from_scratch(which):
    from reverie.transforms import LatentDistanceReward

    if which == "discriminator":
        transform = DiscriminatorReward(make_discriminator(["position"], 3, hidden=8))
    else:
        transform = LatentDistanceReward(latent_key="position", goal_key="target")
    env = TransformedEnv(_Drift(), transform)
    check_env_specs(env)
    assert env.full_reward_spec["reward"].dtype == torch.float16
    reward = env.rollout(5)["next", "reward"]
    assert reward.dtype == torch.float16 and reward.shape == (5, 1)
    if which == "latent_distance":  # the transform's reward, not the env's own
        td = env.rollout(3, break_when_any_done=False)
        expected = -(td["next", "position"] - td["next", "target"]).norm(dim=-1, keepdim=True)
        assert torch.allclose(td["next", "reward"].float(), expected, atol=1e-2)
