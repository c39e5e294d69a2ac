"""The discriminator loss of adversarial imitation, with a gradient penalty (V-MAIL, eq. 4.3)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch.nn import functional as F
from torchrl.objectives import LossModule

__all__ = ["DiscriminatorLoss"]


class DiscriminatorLoss(LossModule):
    """``E_pi[-ln(1 - D)] + E_expert[-ln D] + lambda E_xhat[(||grad D(xhat)|| - 1)^2]``.

    ``xhat`` is drawn uniformly on the segments between paired expert and policy samples, as in
    WGAN-GP. The input holds two sub-tensordicts, expert and policy samples, each with the
    discriminator's input keys.

    Args:
        discriminator: a TensorDictModule writing the logit of D (see
            :func:`reverie.modules.discriminator.make_discriminator`).
        gradient_penalty: lambda; 0 turns the penalty off.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from reverie.losses import DiscriminatorLoss
        >>> from reverie.modules import make_discriminator
        >>> disc = make_discriminator(["latent"], 4, hidden=16)
        >>> loss = DiscriminatorLoss(disc, gradient_penalty=10.0)
        >>> td = TensorDict(expert={"latent": torch.randn(8, 4)},
        ...                 policy={"latent": torch.randn(8, 4)}, batch_size=[])
        >>> loss(td)["loss_discriminator"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads and writes.

        Attributes:
            expert: the sub-tensordict of expert samples.
            policy: the sub-tensordict of policy (imagined) samples.
            logit: where the discriminator writes its logit.
        """

        expert: NestedKey = "expert"
        policy: NestedKey = "policy"
        logit: NestedKey = "discriminator_logit"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = [
        "loss_discriminator",
        "loss_gradient_penalty",
        "expert_probability",
        "policy_probability",
    ]

    def __init__(self, discriminator: TensorDictModule, *, gradient_penalty: float = 10.0):
        super().__init__()
        if gradient_penalty < 0:
            raise ValueError(f"gradient_penalty must be >= 0, got {gradient_penalty}.")
        self.discriminator = discriminator
        self.register_buffer("gradient_penalty", torch.tensor(float(gradient_penalty)))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list:
        """The expert and policy sub-tensordicts."""
        return [self.tensor_keys.expert, self.tensor_keys.policy]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Compute the loss from the expert and policy samples of ``tensordict``.

        Expert rows, policy rows and the penalty's mixed rows go through the discriminator as
        one batch: its layers treat rows alone, so one pass gives each part's logits, and a
        small network's cost is mostly per call, not per row.

        A :class:`~reverie.modules.discriminator.Discriminator` first gets the expert and
        policy rows in its ``observe`` (its running input statistics, when it standardises), and
        measures the penalty's gradient norm by its own ``penalty_norm``.
        """
        keys = self.discriminator.in_keys
        expert = [tensordict.get(self.tensor_keys.expert).get(k).float() for k in keys]
        policy = [tensordict.get(self.tensor_keys.policy).get(k).float() for k in keys]
        n_e, n_p = expert[0].shape[0], policy[0].shape[0]
        rows = [torch.cat(pair) for pair in zip(expert, policy)]
        net = getattr(self.discriminator, "module", self.discriminator)
        if hasattr(net, "observe"):  # running input statistics, from expert and policy rows
            net.observe(*rows)
        penalise = bool(self.gradient_penalty > 0)
        if penalise:
            # xhat uniformly on the segments between paired expert and policy samples
            n = min(n_e, n_p)
            alpha = torch.rand(n, device=rows[0].device)
            mixed = []
            for e, p in zip(expert, policy):
                a = alpha.reshape(n, *([1] * (e.dim() - 1)))
                mixed.append((a * e[:n] + (1 - a) * p[:n]).detach().requires_grad_(True))
            rows = [torch.cat([r, m]) for r, m in zip(rows, mixed)]
        batch = TensorDict(dict(zip(keys, rows)), batch_size=[rows[0].shape[0]])
        logit = self.discriminator(batch).get(self.tensor_keys.logit)
        expert_logit, policy_logit = logit[:n_e], logit[n_e : n_e + n_p]
        bce = F.binary_cross_entropy_with_logits(
            expert_logit, torch.ones_like(expert_logit)
        ) + F.binary_cross_entropy_with_logits(policy_logit, torch.zeros_like(policy_logit))
        if penalise:
            grads = torch.autograd.grad(logit[n_e + n_p :].sum(), mixed, create_graph=True)
            if hasattr(net, "penalty_norm"):  # in the units the network sees
                norm = net.penalty_norm(grads)
            else:
                norm = torch.cat([g.reshape(n, -1) for g in grads], -1).norm(dim=-1)
            penalty = (norm - 1.0).pow(2).mean()
        else:
            penalty = torch.zeros((), device=bce.device)
        return TensorDict(
            {
                "loss_discriminator": bce + self.gradient_penalty * penalty,
                "loss_gradient_penalty": (self.gradient_penalty * penalty).detach(),
                "expert_probability": expert_logit.detach().sigmoid().mean(),
                "policy_probability": policy_logit.detach().sigmoid().mean(),
            },
            batch_size=[],
        )
