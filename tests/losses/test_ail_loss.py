from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from reverie.losses.ail import DiscriminatorLoss
from reverie.modules.discriminator import make_discriminator


def _data(n=64, shift=2.0):
    torch.manual_seed(0)
    return TensorDict(
        expert={"deter": torch.randn(n, 3) + shift, "stoch": torch.randn(n, 2)},
        policy={"deter": torch.randn(n, 3) - shift, "stoch": torch.randn(n, 2)},
        batch_size=[],
    )


def test_gradient_penalty_of_a_linear_discriminator_is_exact():
    linear = nn.Linear(5, 1)
    with torch.no_grad():
        linear.weight.copy_(torch.tensor([[3.0, 0.0, 4.0, 0.0, 0.0]]))  # ||w|| = 5
    disc = TensorDictModule(
        lambda d, s: linear(torch.cat([d, s], -1)),
        in_keys=["deter", "stoch"],
        out_keys=["discriminator_logit"],
    )
    out = DiscriminatorLoss(disc, gradient_penalty=1.0)(_data())
    assert out["loss_gradient_penalty"].item() == pytest.approx((5.0 - 1.0) ** 2, rel=1e-5)
    none = DiscriminatorLoss(disc, gradient_penalty=0.0)(_data())
    assert none["loss_gradient_penalty"].item() == 0.0


def test_discriminator_learns_to_separate_and_gradients_flow():
    disc = make_discriminator(["deter", "stoch"], 5, hidden=16)
    loss = DiscriminatorLoss(disc, gradient_penalty=1.0)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    data = _data()
    first = loss(data)
    first["loss_discriminator"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in disc.parameters())
    for _ in range(150):
        out = loss(data)
        opt.zero_grad()
        out["loss_discriminator"].backward()
        opt.step()
    assert out["loss_discriminator"] < first["loss_discriminator"]
    assert out["expert_probability"] > 0.9 and out["policy_probability"] < 0.1


def test_spectral_norm_and_set_keys():
    disc = make_discriminator(["deter", "stoch"], 5, hidden=16, spectral_norm=True)
    loss = DiscriminatorLoss(disc, gradient_penalty=10.0)
    loss.set_keys(expert="demo", policy="imagined")
    data = _data()
    renamed = TensorDict(demo=data["expert"], imagined=data["policy"], batch_size=[])
    out = loss(renamed)
    assert torch.isfinite(out["loss_discriminator"])
    # spectral norm keeps each layer's largest singular value at about 1
    for _ in range(3):
        loss(renamed)
    weight = disc.module.layers[0].weight
    assert torch.linalg.matrix_norm(weight.detach(), ord=2).item() == pytest.approx(1.0, rel=0.2)
    with pytest.raises(ValueError, match="gradient_penalty"):
        DiscriminatorLoss(disc, gradient_penalty=-1)


def test_one_pass_equals_the_loss_written_out_with_unequal_counts():
    torch.manual_seed(1)
    disc = make_discriminator(["deter", "stoch"], 5, hidden=16)
    data = _data(n=12)
    policy = data.get("policy")
    data.set("policy", policy.apply(lambda x: x[:7], batch_size=[]))  # the penalty pairs 7
    torch.manual_seed(3)
    out = DiscriminatorLoss(disc, gradient_penalty=10.0)(data)

    def logit(td):
        return disc(td.clone()).get("discriminator_logit")

    torch.manual_seed(3)
    alpha = torch.rand(7, 1)
    keys = ("deter", "stoch")
    mixed = [
        (alpha * data["expert", k][:7] + (1 - alpha) * data["policy", k]).requires_grad_()
        for k in keys
    ]
    grads = torch.autograd.grad(logit(TensorDict(dict(zip(keys, mixed)), [7])).sum(), mixed)
    penalty = (torch.cat(grads, -1).norm(dim=-1) - 1).pow(2).mean()
    bce = nn.functional.softplus(-logit(data["expert"])).mean()
    bce = bce + nn.functional.softplus(logit(data["policy"])).mean()
    assert out["loss_gradient_penalty"].item() == pytest.approx(10 * penalty.item(), rel=1e-5)
    assert out["loss_discriminator"].item() == pytest.approx((bce + 10 * penalty).item(), rel=1e-5)
    assert out["policy_probability"].item() == pytest.approx(
        logit(data["policy"]).sigmoid().mean().item(), rel=1e-5
    )


def _actions(idx, n=4):
    return nn.functional.one_hot(idx, n).float()


def test_per_action_head_scores_the_action_it_is_given():
    torch.manual_seed(0)
    disc = make_discriminator(["deter", "stoch", "action"], 5, hidden=16, actions=4)
    net = disc.module
    state = TensorDict(deter=torch.randn(6, 3), stoch=torch.randn(6, 2), batch_size=[6])
    heads = torch.stack(
        [
            disc(state.clone().set("action", _actions(torch.full((6,), a))))["discriminator_logit"]
            for a in range(4)
        ],
        -1,
    ).squeeze(1)
    assert heads.std(-1).min() > 0  # every state scores its four actions apart
    soft = torch.tensor([0.5, 0.0, 0.25, 0.25]).expand(6, 4)
    logit = net(state["deter"], state["stoch"], soft)
    assert torch.allclose(logit.squeeze(-1), (heads * soft).sum(-1), atol=1e-6)
    with pytest.raises(ValueError, match="an action of size 4"):
        net(state["deter"], state["stoch"], torch.zeros(6, 3))


def test_observe_keeps_running_statistics_and_the_penalty_uses_their_units():
    torch.manual_seed(0)
    disc = make_discriminator(["deter", "stoch", "action"], 5, hidden=16, actions=4, normalize=True)
    net = disc.module
    x = torch.randn(64, 5) * torch.tensor([0.01, 1.0, 3.0, 0.2, 5.0]) + 2.0
    a = _actions(torch.randint(4, (64,)))
    net.observe(x[:, :3], x[:, 3:], a)  # the first batch sets the statistics
    assert torch.allclose(net.input_mean, x.mean(0), atol=1e-6)
    assert torch.allclose(net.input_var, x.var(0, unbiased=False), atol=1e-5)
    y = torch.randn(64, 5)
    net.observe(y[:, :3], y[:, 3:], a)  # later ones move them by the momentum (0.01)
    assert torch.allclose(net.input_mean, 0.99 * x.mean(0) + 0.01 * y.mean(0), atol=1e-5)
    assert int(net.observed) == 2  # saved with the checkpoint: its buffers are state
    assert {"input_mean", "input_var", "observed"} <= set(net.state_dict())
    # the penalty's norm: state gradients in standardised units, the action's left out
    grads = [torch.ones(7, 3), torch.ones(7, 2), torch.full((7, 4), 100.0)]
    std = (net.input_var + 1e-4).sqrt()
    assert torch.allclose(net.penalty_norm(grads), std.norm().expand(7), rtol=1e-5)
    plain = make_discriminator(["deter", "stoch"], 5, hidden=16).module
    assert torch.allclose(plain.penalty_norm(grads[:2]), torch.full((7,), 5**0.5))


@pytest.mark.parametrize("normalize", [True, False])
def test_a_per_action_discriminator_judges_the_move_from_a_small_state_difference(normalize):
    """One feature, at a spread of 0.02, decides the expert's action among 4 (as a model state
    carries the last move): the penalised D learns it only in standardised units."""
    torch.manual_seed(0)
    n = 256
    cue = torch.randint(4, (n,))
    deter = torch.randn(n, 6) * 0.02 + 0.5
    deter[:, 0] = 0.02 * cue.float()  # the only trace of which move fits
    stoch = nn.functional.one_hot(torch.randint(8, (n,)), 8).float()
    disc = make_discriminator(
        ["deter", "stoch", "action"], 14, hidden=32, actions=4, normalize=normalize
    )
    loss = DiscriminatorLoss(disc, gradient_penalty=10.0)
    opt = torch.optim.Adam(disc.parameters(), lr=3e-3)
    other = (cue + torch.randint(1, 4, (n,))) % 4
    expert = TensorDict(deter=deter, stoch=stoch, action=_actions(cue), batch_size=[n])
    policy = TensorDict(deter=deter, stoch=stoch, action=_actions(other), batch_size=[n])
    for _ in range(200):
        out = loss(TensorDict(expert=expert, policy=policy, batch_size=[]))
        opt.zero_grad()
        out["loss_discriminator"].backward()
        opt.step()
    with torch.no_grad():
        scores = torch.stack(
            [
                disc(expert.clone().set("action", _actions(torch.full((n,), a))))[
                    "discriminator_logit"
                ].squeeze(-1)
                for a in range(4)
            ],
            -1,
        )
    ranked_first = (scores.argmax(-1) == cue).float().mean().item()
    # chance is 0.25; seeds 0-2 gave 0.61-0.66 standardised and 0.25-0.31 raw
    if normalize:
        assert ranked_first > 0.5
    else:  # raw units: the penalty keeps the 0.02 steps from mattering
        assert ranked_first < 0.4
