"""The beta-VAE loss: reconstruction plus beta times the KL to the N(0, I) prior."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from reverie.modules.vae import VAE

__all__ = ["VAELoss"]


class VAELoss(LossModule):
    """Reconstruction (summed squared error per image) + ``beta`` x KL(q(z|x) || N(0, I)).

    Args:
        vae: the :class:`~reverie.modules.vae.VAE` to train.
        beta: weight of the KL term (RIG uses small values, 1 to 5).

    Example:
        >>> vae = VAE(size=48, latent_dim=4)
        >>> loss = VAELoss(vae, beta=2.0)
        >>> td = TensorDict(pixels=torch.zeros(8, 48, 48, 3, dtype=torch.uint8), batch_size=[8])
        >>> out = loss(td)
        >>> out["loss_vae"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads and writes.

        Attributes:
            pixels: the uint8 images to reconstruct.
        """

        pixels: NestedKey = "pixels"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_vae", "loss_reconstruction", "loss_kl", "kl"]

    def __init__(self, vae: VAE, *, beta: float = 2.5):
        super().__init__()
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}.")
        self.vae = vae
        self.register_buffer("beta", torch.tensor(float(beta)))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _set_in_keys(self) -> None:
        self._in_keys = [self.tensor_keys.pixels]

    @property
    def in_keys(self):
        """The keys read from the input."""
        return [self.tensor_keys.pixels]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Compute the loss on the images of ``tensordict``."""
        keys = self.tensor_keys
        pixels = tensordict.get(keys.pixels)
        mean, var = self.vae.encode(pixels)
        z = mean + var.sqrt() * torch.randn_like(mean)
        recon = self.vae.decode(z)
        target = pixels.float().div(255.0)
        rec = (recon - target).pow(2).flatten(-3).sum(-1).mean()
        kl = 0.5 * (var + mean.pow(2) - 1.0 - var.log()).sum(-1).mean()
        return TensorDict(
            {
                "loss_vae": rec + self.beta * kl,
                "loss_reconstruction": rec.detach(),
                "loss_kl": (self.beta * kl).detach(),
                "kl": kl.detach(),
            },
            batch_size=[],
        )
