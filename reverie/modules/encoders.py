"""Convolutional encoders and Q-networks for uint8 pixels."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PixelEncoder", "PixelQNetwork", "make_pixel_policy", "one_hot_actor"]


class PixelEncoder(nn.Module):
    """A strided conv stack that maps uint8 ``(..., H, W, 3)`` pixels to a flat embedding.

    The conversion to float CHW in [-0.5, 0.5] happens here, so replay buffers keep uint8.

    Args:
        size: image side, or ``(height, width)`` for a non-square image.
        depth: channels of the first layer; each later layer doubles them.
        layers: number of stride-2 conv layers.

    Example:
        >>> enc = PixelEncoder(size=64, depth=16)
        >>> enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 2048])
    """

    def __init__(self, *, size: int | tuple[int, int] = 64, depth: int = 32, layers: int = 4):
        super().__init__()
        height, width = (size, size) if isinstance(size, int) else tuple(size)
        if min(height, width) < 2**layers:
            raise ValueError(f"Image size {size} is too small for {layers} stride-2 layers.")
        convs: list[nn.Module] = []
        channels = 3
        for i in range(layers):
            convs += [nn.Conv2d(channels, depth * 2**i, 4, stride=2, padding=1), nn.ELU()]
            channels = depth * 2**i
        self.convs = nn.ModuleList(convs)
        self.out_features = channels * (height // 2**layers) * (width // 2**layers)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Embed ``pixels`` of shape (..., H, W, 3)."""
        batch = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:]).permute(0, 3, 1, 2)
        x = x.float().div(255.0).sub(0.5)
        for layer in self.convs:
            x = layer(x)
        return x.flatten(1).reshape(*batch, -1)


class PixelQNetwork(nn.Module):
    """Action values from pixels: :class:`PixelEncoder` then a two-layer head.

    Args:
        num_actions: size of the discrete action space.
        size: image side, or ``(height, width)``.
        depth: encoder channels of the first layer.
        hidden: width of the head.

    Example:
        >>> q = PixelQNetwork(num_actions=17, size=64, depth=16, hidden=64)
        >>> q(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 17])
    """

    def __init__(
        self,
        *,
        num_actions: int,
        size: int | tuple[int, int] = 64,
        depth: int = 32,
        hidden: int = 256,
    ):
        super().__init__()
        self.encoder = PixelEncoder(size=size, depth=depth)
        self.head = nn.ModuleList(
            [nn.Linear(self.encoder.out_features, hidden), nn.ELU(), nn.Linear(hidden, num_actions)]
        )

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Return one value per action for ``pixels``."""
        x = self.encoder(pixels)
        for layer in self.head:
            x = layer(x)
        return x


def make_pixel_policy(action_spec, *, size: int = 64, depth: int = 32, hidden: int = 256):
    """A conv policy over one-hot actions: logits from pixels, a ``OneHotCategorical`` head.

    It is a torchrl ``ProbabilisticActor``, so torchrl's ``BCLoss`` trains it on
    demonstrations (the BC baseline) and ``ExplorationType.DETERMINISTIC`` takes the argmax.

    Args:
        action_spec: the env's one-hot action spec.
        size: image size.
        depth: encoder width.
        hidden: head width.
    """
    from tensordict.nn import TensorDictModule

    net = PixelQNetwork(num_actions=action_spec.shape[-1], size=size, depth=depth, hidden=hidden)
    return one_hot_actor(
        TensorDictModule(net, in_keys=["pixels"], out_keys=["logits"]), action_spec
    )


def one_hot_actor(logits, action_spec):
    """A torchrl ``ProbabilisticActor`` sampling one-hot ``action`` from ``logits``' output.

    Args:
        logits: a TensorDictModule writing ``"logits"``.
        action_spec: the env's one-hot action spec.
    """
    from torchrl.modules import OneHotCategorical, ProbabilisticActor

    return ProbabilisticActor(
        logits,
        in_keys=["logits"],
        out_keys=["action"],
        spec=action_spec,
        distribution_class=OneHotCategorical,
        return_log_prob=False,
    )
