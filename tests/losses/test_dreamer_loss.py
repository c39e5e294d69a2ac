"""DreamerBehaviourLoss and lambda returns on tiny model states."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import OneHot

from reverie.losses import dreamer as dreamer_loss
from reverie.losses.dreamer import DreamerBehaviourLoss, WorldModelReward, lambda_returns
from reverie.modules.world_model import WorldModel, make_dreamer_actor, make_dreamer_critic


def test_lambda_returns_at_the_two_ends():
    reward = torch.tensor([[[1.0], [2.0], [3.0]]])
    value = torch.tensor([[[0.0], [10.0], [20.0], [30.0]]])
    discount = torch.full((1, 3, 1), 0.5)
    # lambda = 0: one-step targets r_{t+1} + d v_{t+1}
    one_step = lambda_returns(reward, value, discount, 0.0)
    assert torch.allclose(one_step.flatten(), torch.tensor([1 + 5.0, 2 + 10.0, 3 + 15.0]))
    # lambda = 1: discounted rewards bootstrapped from the last value
    mc = lambda_returns(reward, value, discount, 1.0)
    expected = torch.tensor([1 + 0.5 * (2 + 0.5 * (3 + 0.5 * 30)), 2 + 0.5 * (3 + 15), 3 + 15.0])
    assert torch.allclose(mc.flatten(), expected)


def _parts(seed=0):
    torch.manual_seed(seed)
    wm = WorldModel(num_actions=5, size="tiny", image_size=32)
    spec = OneHot(5, dtype=torch.bool)
    actor = make_dreamer_actor(spec, wm.size)
    critic = make_dreamer_critic(wm.size)
    loss = DreamerBehaviourLoss(wm, actor, critic, horizon=4)
    start = TensorDict(
        deter=torch.randn(6, 64).tanh(),
        stoch=torch.nn.functional.one_hot(torch.randint(8, (6, 8)), 8).float().reshape(6, 64),
        batch_size=[6],
    )
    return wm, actor, critic, loss, start


def test_imagine_rolls_the_actor_out_in_the_model():
    wm, _, _, loss, start = _parts()
    imagined = loss.imagine(start)
    assert imagined.shape == (6, 5)
    assert torch.equal(imagined["deter"][:, 0], start["deter"])
    assert torch.all(imagined["continue"][:, 0] == 1)
    assert torch.all(imagined["action"].sum(-1) == 1)
    assert not imagined["deter"].requires_grad  # REINFORCE: no gradient through the model


def test_imagination_samples_the_actor_directly_as_its_tensordict_call_does(monkeypatch):
    _, actor, _, loss, start = _parts()
    with torch.no_grad():  # a policy far from uniform, so that a wrong distribution shows
        for p in actor.parameters():
            p.add_(torch.randn_like(p))
    assert dreamer_loss._direct_sampler(actor, "deter", "stoch", "action") is not None
    torch.manual_seed(1)
    direct = loss.imagine(start)
    monkeypatch.setattr(dreamer_loss, "_direct_sampler", lambda *args: None)
    torch.manual_seed(1)
    through_tensordicts = loss.imagine(start)
    assert torch.equal(direct["action"], through_tensordicts["action"])
    assert torch.equal(direct["stoch"], through_tensordicts["stoch"])
    assert direct["action"].argmax(-1).unique().numel() > 1


def test_an_actor_of_another_shape_is_called_on_tensordicts():
    _, actor, _, _, _ = _parts()
    assert dreamer_loss._direct_sampler(actor, "h", "stoch", "action") is None
    assert dreamer_loss._direct_sampler(actor, "deter", "stoch", "act") is None
    assert dreamer_loss._direct_sampler(actor.module[0], "deter", "stoch", "action") is None


def test_losses_train_actor_and_critic_only_and_leave_the_slow_critic():
    wm, actor, critic, loss, start = _parts()
    imagined = WorldModelReward(wm)(loss.imagine(start))
    imagined["reward"] = torch.randn(6, 5, 1)  # a reward with spread, so advantages are not 0
    slow = [p.clone() for p in loss.slow_critic.parameters()]
    out = loss(imagined)
    assert set(loss.out_keys) <= set(out.keys())
    (out["loss_actor"] + out["loss_value"]).backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in critic.parameters())
    assert all(p.grad is None for p in wm.parameters())
    torch.optim.SGD(list(actor.parameters()) + list(critic.parameters()), lr=0.1).step()
    assert all(torch.equal(a, b) for a, b in zip(slow, loss.slow_critic.parameters()))
    loss.update_slow_critic()
    assert not all(torch.equal(a, b) for a, b in zip(slow, loss.slow_critic.parameters()))


def test_set_keys_reads_the_renamed_reward():
    wm, _, _, loss, start = _parts()
    imagined = loss.imagine(start)
    imagined["imitation_reward"] = torch.ones(6, 5, 1)
    loss.set_keys(reward="imitation_reward")
    out = loss(imagined)
    assert out["imagined_reward"].item() == pytest.approx(1.0)
    with pytest.raises(KeyError):
        loss.set_keys(reward="reward")
        loss(imagined)


def test_return_scale_follows_the_percentile_spread():
    wm, _, _, loss, start = _parts()
    imagined = loss.imagine(start)
    imagined["reward"] = torch.zeros(6, 5, 1)
    assert loss(imagined)["return_scale"].item() == 1.0  # spreads below 1 are not divided
    imagined["reward"] = torch.linspace(0, 100, 30).reshape(6, 5, 1)
    loss2 = DreamerBehaviourLoss(wm, loss.actor, loss.critic, horizon=4)
    assert loss2(imagined)["return_scale"].item() > 10.0


def test_bad_settings_are_refused():
    wm, actor, critic, _, _ = _parts()
    with pytest.raises(ValueError, match="horizon"):
        DreamerBehaviourLoss(wm, actor, critic, horizon=0)
    with pytest.raises(ValueError, match="gamma"):
        DreamerBehaviourLoss(wm, actor, critic, gamma=1.5)


def test_the_slow_critic_reads_its_inputs_as_the_critic_does():
    # the slow critic runs without gradients, so its input standardisation never learns by
    # itself; it must follow the live critic's, or its targets are the weights on raw inputs
    wm, actor, critic, loss, start = _parts()
    imagined = WorldModelReward(wm)(loss.imagine(start))
    imagined["deter"] = imagined["deter"] * 5 + 3  # inputs far from zero mean, unit variance
    loss(imagined)["loss_value"].backward()
    live = dict(critic.named_buffers())
    slow = dict(loss.slow_critic.named_buffers())
    assert any(not torch.equal(live[k], slow[k]) for k in live)
    loss.update_slow_critic()
    assert all(torch.equal(live[k], slow[k]) for k in live)
