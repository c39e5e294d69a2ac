"""The beta-VAE loss: reconstruction plus beta times the KL to the N(0, I) prior.

It also reports what a posterior-collapse guard watches: the KL of each latent dimension and the
spread (standard deviation over the batch) of each dimension's posterior mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from reverie.modules.vae import VAE

__all__ = ["VAELoss", "kl_per_dim"]


def kl_per_dim(mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """Each latent dimension's KL (nats) of a diagonal Gaussian posterior from N(0, 1).

    Averaged over every leading dimension of ``mean`` and ``var`` (the images).

    Example:
        >>> kl_per_dim(torch.zeros(3, 2), torch.ones(3, 2)).tolist()
        [0.0, 0.0]
    """
    return (0.5 * (var + mean.pow(2) - 1.0 - var.log())).flatten(0, -2).mean(0)


class VAELoss(LossModule):
    """Reconstruction (summed squared error per image) + ``beta`` x KL(q(z|x) || N(0, I)).

    With ``free_bits`` > 0 each latent dimension's batch-mean KL is floored at that many nats in
    the loss (Kingma et al. 2016): below the floor the KL term has no gradient, so it cannot
    pull a dimension onto the prior, which is how the posterior collapses on small objects.
    The reported ``kl`` is always the true KL.

    Args:
        vae: the :class:`~reverie.modules.vae.VAE` to train.
        beta: weight of the KL term (RIG uses small values, 1 to 5).
        free_bits: KL floor per latent dimension, in nats (0: off).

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
    out_keys = ["loss_vae", "loss_reconstruction", "loss_kl", "kl", "kl_per_dim", "latent_spread"]

    def __init__(self, vae: VAE, *, beta: float = 2.5, free_bits: float = 0.0):
        super().__init__()
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}.")
        if free_bits < 0:
            raise ValueError(f"free_bits must be >= 0, got {free_bits}.")
        self.vae = vae
        self.register_buffer("beta", torch.tensor(float(beta)))
        self.register_buffer("free_bits", torch.tensor(float(free_bits)))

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
        target = self.vae.target(pixels)  # the image, through the VAE's blur if it has one
        rec = (recon - target).pow(2).flatten(-3).sum(-1).mean()
        kl_dim = kl_per_dim(mean, var)
        kl_floored = torch.maximum(kl_dim, self.free_bits).sum()
        flat = mean.detach().flatten(0, -2)
        spread = flat.std(0) if flat.shape[0] > 1 else torch.zeros_like(flat[0])
        return TensorDict(
            {
                "loss_vae": rec + self.beta * kl_floored,
                "loss_reconstruction": rec.detach(),
                "loss_kl": (self.beta * kl_floored).detach(),
                "kl": kl_dim.sum().detach(),
                "kl_per_dim": kl_dim.detach(),
                "latent_spread": spread,
            },
            batch_size=[],
        )
