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
