"""The discriminator of adversarial imitation on latent model states (Dreamer + AIL)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn

__all__ = ["Discriminator", "make_discriminator"]

_VAR_FLOOR = 1e-4  # added to a standardised feature's variance: a std floor of 0.01
_CLIP = 10.0  # standardised inputs are clipped to +-10 stds (as observation normalisers clip)


class Discriminator(nn.Module):
    """An MLP from the concatenated inputs (e.g. ``[h, z]``, optionally the action) to a logit.

    ``D = sigmoid(logit)`` is the probability that the input comes from the expert.

    With ``actions > 0`` the last input is the action (one-hot, size ``actions``) and the MLP
    reads only the state: it outputs one logit per action, and the action picks its logit
    (``logit = sum_a out_a * action_a``), as a Q-network scores discrete actions. A state-action
    interaction is then one layer away, where an MLP on ``[s, a]`` must build it from hidden
    units; on a Circle run's expert states a freshly trained concat MLP ranked the expert's move
    first among the four at chance, and this head learned it (see ``BENCHMARKS.md``).

    With ``normalize`` the state inputs are standardised per feature by running statistics
    that :meth:`observe` updates (call it on each training batch of expert and policy rows),
    and clipped to 10 standard deviations.
    Model states differ from each other in small steps, and a gradient penalty measured in raw
    units then keeps ``D`` from telling them apart; :meth:`penalty_norm` measures the gradient
    in the standardised units the MLP sees.

    Args:
        in_features: the summed size of the inputs; with ``actions > 0``, of the state inputs
            only (the action is not counted).
        hidden: width of the hidden layers.
        depth: number of hidden layers.
        spectral_norm: wrap every linear layer in spectral normalisation (the regulariser
            Orsini et al. found best for adversarial imitation).
        actions: the size of a one-hot action given as the last input, scored by a head per
            action; 0: every input is concatenated into the MLP.
        normalize: standardise the state inputs by running statistics.
        momentum: weight of each :meth:`observe` batch in the running statistics.

    Example:
        >>> d = Discriminator(in_features=10, hidden=32)
        >>> d(torch.zeros(4, 6), torch.zeros(4, 4)).shape
        torch.Size([4, 1])
        >>> d = Discriminator(in_features=6, hidden=32, actions=4, normalize=True)
        >>> d.observe(torch.randn(16, 6), torch.eye(4)[torch.randint(4, (16,))])
        >>> d(torch.zeros(4, 6), torch.eye(4)).shape
        torch.Size([4, 1])
    """

    def __init__(
        self,
        in_features: int,
        *,
        hidden: int = 256,
        depth: int = 2,
        spectral_norm: bool = False,
        actions: int = 0,
        normalize: bool = False,
        momentum: float = 0.01,
    ):
        super().__init__()
        if in_features <= 0 or hidden <= 0 or depth < 1 or actions < 0:
            raise ValueError(
                f"Discriminator needs positive sizes, got in_features={in_features}, "
                f"hidden={hidden}, depth={depth}, actions={actions} (>= 0)."
            )
        if not 0 < momentum <= 1:
            raise ValueError(f"momentum must be in (0, 1], got {momentum}.")
        self.actions, self.normalize, self.momentum = actions, normalize, momentum
        sizes = [in_features] + [hidden] * depth + [actions or 1]
        layers = []
        for i in range(len(sizes) - 1):
            linear = nn.Linear(sizes[i], sizes[i + 1])
            layers.append(
                nn.utils.parametrizations.spectral_norm(linear) if spectral_norm else linear
            )
        self.layers = nn.ModuleList(layers)
        if normalize:
            self.register_buffer("input_mean", torch.zeros(in_features))
            self.register_buffer("input_var", torch.ones(in_features))
            self.register_buffer("observed", torch.zeros((), dtype=torch.long))

    def _split(self, inputs) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.actions:
            if len(inputs) < 2 or inputs[-1].shape[-1] != self.actions:
                raise ValueError(
                    f"A per-action discriminator takes the state inputs, then an action of size "
                    f"{self.actions}; got shapes {[tuple(t.shape) for t in inputs]}."
                )
            return torch.cat([t.float() for t in inputs[:-1]], -1), inputs[-1].float()
        return torch.cat([t.float() for t in inputs], -1), None

    def _std(self) -> torch.Tensor:
        # a floor of 0.01: a feature the data never varies is not blown up into noise
        return (self.input_var + _VAR_FLOOR).sqrt()

    @torch.no_grad()
    def observe(self, *inputs: torch.Tensor) -> None:
        """Update the running mean and variance of the state inputs (with ``normalize``)."""
        if not self.normalize:
            return
        x = self._split(inputs)[0].reshape(-1, self.input_mean.shape[0])
        mean, var = x.mean(0), x.var(0, unbiased=False)
        w = 1.0 if int(self.observed) == 0 else self.momentum
        self.input_mean.lerp_(mean, w)
        self.input_var.lerp_(var, w)
        self.observed += 1

    def penalty_norm(self, grads: Sequence[torch.Tensor]) -> torch.Tensor:
        """The norm of ``grads`` (one per input, rows first) in the units the MLP sees.

        With a per-action head the action's gradient is left out: it holds the heads' logits,
        not a slope. With ``normalize`` the state gradients are scaled by the features' spread,
        which makes them gradients with respect to the standardised inputs.
        """
        n = grads[0].shape[0]
        state = torch.cat([g.reshape(n, -1) for g in grads[: len(grads) - bool(self.actions)]], -1)
        if self.normalize:
            state = state * self._std()
        return state.norm(dim=-1)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The logit of ``D`` for ``inputs`` (floats; with ``actions``, the action last)."""
        x, action = self._split(inputs)
        if self.normalize:
            # a rarely varied feature set in an imagined state must not dominate the logit
            x = ((x - self.input_mean) / self._std()).clamp(-_CLIP, _CLIP)
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = nn.functional.elu(x)
        if action is not None:
            return (x * action).sum(-1, keepdim=True)
        return x


def make_discriminator(
    in_keys: Sequence[NestedKey],
    in_features: int,
    *,
    hidden: int = 256,
    depth: int = 2,
    spectral_norm: bool = False,
    actions: int = 0,
    normalize: bool = False,
    out_key: NestedKey = "discriminator_logit",
) -> TensorDictModule:
    """A :class:`Discriminator` as a TensorDictModule reading ``in_keys``, writing ``out_key``.

    Args:
        in_keys: the latent model state keys, e.g. ``["deter", "stoch"]``, plus ``"action"``
            when the discriminator also sees the action.
        in_features: their summed size (with ``actions``, without the action's).
        hidden: hidden width.
        depth: hidden layers.
        spectral_norm: spectral normalisation of every layer.
        actions: score a one-hot action (the last in-key) by a head per action; 0: concatenate.
        normalize: standardise the state inputs by running statistics.
        out_key: where the logit goes.
    """
    net = Discriminator(
        in_features,
        hidden=hidden,
        depth=depth,
        spectral_norm=spectral_norm,
        actions=actions,
        normalize=normalize,
    )
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=[out_key])
