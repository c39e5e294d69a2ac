"""Goal-conditioned actor and critic networks for TD3 on latents (RIG) or true states (oracle)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, TanhModule, ValueOperator

__all__ = ["ConcatMLP", "make_goal_actor", "make_goal_critic"]


class ConcatMLP(nn.Module):
    """An MLP over the concatenation of its inputs (state, goal and, for a critic, action).

    Args:
        in_features: the summed size of the inputs.
        out_features: the output size.
        hidden: width of the hidden layers.
        depth: number of hidden layers.
    """

    def __init__(self, in_features: int, out_features: int, *, hidden: int = 256, depth: int = 2):
        super().__init__()
        self.mlp = MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=[hidden] * depth,
            activation_class=nn.ReLU,
        )

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """Concatenate ``inputs`` on the last dimension and apply the MLP."""
        return self.mlp(torch.cat(inputs, -1))


def make_goal_actor(
    action_spec: Bounded,
    in_keys: Sequence[NestedKey],
    in_features: int,
    *,
    hidden: int = 256,
    depth: int = 2,
) -> nn.Module:
    """A deterministic actor ``a = bounds(tanh(MLP([s, g])))`` as a TensorDictSequential.

    Args:
        action_spec: the bounded action spec (the tanh output is rescaled to it).
        in_keys: the state and goal keys, e.g. ``["latent", ("goal", "latent")]``.
        in_features: their summed size.
        hidden: hidden width.
        depth: hidden layers.
    """
    from tensordict.nn import TensorDictSequential

    net = TensorDictModule(
        ConcatMLP(in_features, action_spec.shape[-1], hidden=hidden, depth=depth),
        in_keys=list(in_keys),
        out_keys=["action_preactivation"],
    )
    squash = TanhModule(
        in_keys=["action_preactivation"],
        out_keys=["action"],
        spec=action_spec,
    )
    return TensorDictSequential(net, squash)


def make_goal_critic(
    in_keys: Sequence[NestedKey], in_features: int, *, hidden: int = 256, depth: int = 2
) -> ValueOperator:
    """A Q-network ``Q(s, g, a)`` over ``in_keys`` (state, goal, action) as a ValueOperator."""
    return ValueOperator(
        ConcatMLP(in_features, 1, hidden=hidden, depth=depth), in_keys=list(in_keys)
    )
