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

from reverie.modules.vae import VAE, GaussianBlur, as_float

__all__ = ["VAELoss", "kl_per_dim", "pairwise_stress"]


def kl_per_dim(mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """Each latent dimension's KL (nats) of a diagonal Gaussian posterior from N(0, 1).

    Averaged over every leading dimension of ``mean`` and ``var`` (the images).

    Example:
        >>> kl_per_dim(torch.zeros(3, 2), torch.ones(3, 2)).tolist()
        [0.0, 0.0]
    """
    return (0.5 * (var + mean.pow(2) - 1.0 - var.log())).flatten(0, -2).mean(0)


def pairwise_stress(z: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """How far the pairwise distances of codes ``z`` (N, D) are from those of images ``x`` (N, ...).

    Each set of distances is divided by its own mean over the pairs, so the figure ignores
    scale: it is the mean squared difference of the two normalised distances over every pair,
    0 when the codes' distances are the images' up to a factor.

    Example:
        >>> z = torch.tensor([[0.0], [1.0], [3.0]])
        >>> round(float(pairwise_stress(z, 2 * z)), 6), bool(pairwise_stress(z, z**2) > 0)
        (0.0, True)
    """
    n = z.shape[0]
    i, j = torch.triu_indices(n, n, 1, device=z.device).unbind()
    dz = (z[i] - z[j]).pow(2).sum(-1).add(1e-12).sqrt()  # cdist's gradient is NaN at 0
    dx = torch.cdist(x.flatten(1), x.flatten(1))[i, j]
    return (dz / dz.mean() - dx / dx.mean().clamp_min(1e-12)).pow(2).mean()


class VAELoss(LossModule):
    """Reconstruction (summed squared error per image) + ``beta`` x KL(q(z|x) || N(0, I)).

    With ``free_bits`` > 0 each latent dimension's batch-mean KL is floored at that many nats in
    the loss (Kingma et al. 2016): below the floor the KL term has no gradient, so it cannot
    pull a dimension onto the prior, which is how the posterior collapses on small objects.
    The reported ``kl`` is always the true KL.

    With ``isometry`` > 0 a third term asks the latent distance to follow the image distance:
    ``isometry`` x :func:`pairwise_stress` between the posterior means of the batch's images
    and those images seen through a Gaussian blur of ``isometry_blur`` pixels. A plain VAE's
    latent distance need not order frames as their content does (on reacher, a far miss of the
    wrist can sit as near as a close one); a heavily blurred image distance keeps growing with
    the miss, so a latent held to it gives RIG a reward that does too.

    Args:
        vae: the :class:`~reverie.modules.vae.VAE` to train.
        beta: weight of the KL term (RIG uses small values, 1 to 5).
        free_bits: KL floor per latent dimension, in nats (0: off).
        isometry: weight of the distance term (0: off).
        isometry_blur: the blur's standard deviation in pixels for that term (0: raw images).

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
    out_keys = [
        "loss_vae", "loss_reconstruction", "loss_kl", "loss_isometry",
        "kl", "kl_per_dim", "latent_spread",
    ]  # fmt: skip

    def __init__(
        self,
        vae: VAE,
        *,
        beta: float = 2.5,
        free_bits: float = 0.0,
        isometry: float = 0.0,
        isometry_blur: float = 0.0,
    ):
        super().__init__()
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}.")
        if free_bits < 0:
            raise ValueError(f"free_bits must be >= 0, got {free_bits}.")
        if not isometry >= 0:
            raise ValueError(f"isometry must be >= 0 (0: off), got {isometry}.")
        self.vae = vae
        self.register_buffer("beta", torch.tensor(float(beta)))
        self.register_buffer("free_bits", torch.tensor(float(free_bits)))
        self.isometry = float(isometry)
        self.isometry_blur = GaussianBlur(isometry_blur)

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
        iso = torch.zeros((), device=rec.device)
        if self.isometry and flat.shape[0] > 1:
            with torch.no_grad():
                seen = self.isometry_blur(as_float(pixels))
            iso = self.isometry * pairwise_stress(mean.flatten(0, -2), seen)
        return TensorDict(
            {
                "loss_vae": rec + self.beta * kl_floored + iso,
                "loss_reconstruction": rec.detach(),
                "loss_kl": (self.beta * kl_floored).detach(),
                "loss_isometry": iso.detach(),
                "kl": kl_dim.sum().detach(),
                "kl_per_dim": kl_dim.detach(),
                "latent_spread": spread,
            },
            batch_size=[],
        )
