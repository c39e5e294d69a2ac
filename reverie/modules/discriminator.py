"""The discriminator of adversarial imitation on latent model states (Dreamer + AIL)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn

__all__ = ["Discriminator", "make_discriminator"]


class Discriminator(nn.Module):
    """An MLP from the concatenated inputs (e.g. ``[h, z]``, optionally the action) to a logit.

    ``D = sigmoid(logit)`` is the probability that the input comes from the expert.

    Args:
        in_features: the summed size of the inputs.
        hidden: width of the hidden layers.
        depth: number of hidden layers.
        spectral_norm: wrap every linear layer in spectral normalisation (the regulariser
            Orsini et al. found best for adversarial imitation).

    Example:
        >>> d = Discriminator(in_features=10, hidden=32)
        >>> d(torch.zeros(4, 6), torch.zeros(4, 4)).shape
        torch.Size([4, 1])
    """

    def __init__(
        self, in_features: int, *, hidden: int = 256, depth: int = 2, spectral_norm: bool = False
    ):
        super().__init__()
        if in_features <= 0 or hidden <= 0 or depth < 1:
            raise ValueError(
                f"Discriminator needs positive sizes, got in_features={in_features}, "
                f"hidden={hidden}, depth={depth}."
            )
        sizes = [in_features] + [hidden] * depth + [1]
        layers = []
        for i in range(len(sizes) - 1):
            linear = nn.Linear(sizes[i], sizes[i + 1])
            layers.append(
                nn.utils.parametrizations.spectral_norm(linear) if spectral_norm else linear
            )
        self.layers = nn.ModuleList(layers)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The logit of ``D`` for the concatenation of ``inputs`` (floats)."""
        x = torch.cat([t.float() for t in inputs], -1)
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = nn.functional.elu(x)
        return x


def make_discriminator(
    in_keys: Sequence[NestedKey],
    in_features: int,
    *,
    hidden: int = 256,
    depth: int = 2,
    spectral_norm: bool = False,
    out_key: NestedKey = "discriminator_logit",
) -> TensorDictModule:
    """A :class:`Discriminator` as a TensorDictModule reading ``in_keys``, writing ``out_key``.

    Args:
        in_keys: the latent model state keys, e.g. ``["deter", "stoch"]``, plus ``"action"``
            when the discriminator also sees the action.
        in_features: their summed size.
        hidden: hidden width.
        depth: hidden layers.
        spectral_norm: spectral normalisation of every layer.
        out_key: where the logit goes.
    """
    net = Discriminator(in_features, hidden=hidden, depth=depth, spectral_norm=spectral_norm)
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=[out_key])
