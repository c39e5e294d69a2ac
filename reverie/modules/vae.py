"""A convolutional beta-VAE for 48 or 64 px images, built from TensorDictModules.

The encoder maps uint8 ``pixels`` (..., H, W, 3) to the latent mean ``latent`` and variance
``latent_var``; the decoder maps a latent to ``reconstruction``, float (..., H, W, 3) in [0, 1].
With ``blur`` the VAE sees, and reconstructs, its images through a fixed Gaussian blur.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn

__all__ = ["ConvEncoder", "ConvDecoder", "GaussianBlur", "VAE", "as_float"]

_SIZES = (48, 64)


def _check_size(size: int) -> None:
    if size not in _SIZES:
        raise ValueError(f"VAE image size must be one of {_SIZES}, got {size}.")


class GaussianBlur(nn.Module):
    """A fixed, separable Gaussian blur of float images ``(N, C, H, W)``; edges are replicated.

    Thin objects (a reacher's links are about 2 px wide at 48 px) stop overlapping after a small
    move, and past that every squared pixel error is about the same: the error, and a VAE
    trained on it, then cannot tell a near miss from a far one. Blurred, the two images keep
    overlapping over a wider move, so the error keeps growing with it.

    Args:
        sigma: the kernel's standard deviation in pixels; 0 is the identity. The kernel reaches
            ``ceil(3 * sigma)`` pixels each way.

    Example:
        >>> import torch
        >>> blur = GaussianBlur(1.5)
        >>> x = torch.zeros(1, 3, 11, 11)
        >>> x[..., 5, 5] = 1.0  # one lit pixel, 5 px from every edge
        >>> y = blur(x)
        >>> round(float(y.sum() / 3), 4), bool(y[..., 5, 5].max() < 1)  # spread, none lost
        (1.0, True)
    """

    def __init__(self, sigma: float = 0.0):
        super().__init__()
        if not sigma >= 0:
            raise ValueError(f"blur sigma must be >= 0 pixels, got {sigma}.")
        self.sigma = float(sigma)
        self.radius = math.ceil(3 * self.sigma)
        taps = torch.arange(-self.radius, self.radius + 1, dtype=torch.float32)
        kernel = torch.exp(-(taps**2) / (2 * self.sigma**2)) if self.sigma else taps.eq(0).float()
        # not part of the state: it follows from sigma, so checkpoints stay as they were
        self.register_buffer("kernel", kernel / kernel.sum(), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Blur ``x`` ``(N, C, H, W)``; with ``sigma == 0`` return it as it is."""
        if not self.sigma:
            return x
        c, r = x.shape[1], self.radius
        k = self.kernel.to(x.dtype)
        x = nn.functional.pad(x, (r, r, 0, 0), mode="replicate")
        x = nn.functional.conv2d(x, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
        x = nn.functional.pad(x, (0, 0, r, r), mode="replicate")
        return nn.functional.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


def as_float(pixels: torch.Tensor) -> torch.Tensor:
    """uint8 ``(..., H, W, 3)`` as float ``(N, 3, H, W)`` in [0, 1], as the VAE reads images.

    Example:
        >>> as_float(torch.full((2, 5, 4, 4, 3), 255, dtype=torch.uint8)).shape
        torch.Size([10, 3, 4, 4])
    """
    return pixels.reshape(-1, *pixels.shape[-3:]).permute(0, 3, 1, 2).float().div(255.0)


class ConvEncoder(nn.Module):
    """Four stride-2 convs and a linear layer to the mean and log-variance of ``q(z | x)``.

    Args:
        size: image size, 48 or 64.
        latent_dim: size of ``z``.
        depth: channels of the first conv (doubled at each layer).
        blur: the standard deviation, in pixels, of a Gaussian blur applied to the input
            (0: none; see :class:`GaussianBlur`).
    """

    def __init__(self, *, size: int = 48, latent_dim: int = 4, depth: int = 16, blur: float = 0.0):
        super().__init__()
        _check_size(size)
        self.blur = GaussianBlur(blur)
        chans = [3, depth, depth * 2, depth * 4, depth * 8]
        self.convs = nn.ModuleList(
            nn.Conv2d(chans[i], chans[i + 1], 4, stride=2, padding=1) for i in range(4)
        )
        self.feat = chans[-1] * (size // 16) ** 2
        self.head = nn.Linear(self.feat, 2 * latent_dim)

    def forward(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(mean, variance)`` of the posterior for uint8 ``pixels``."""
        batch = pixels.shape[:-3]
        x = self.blur(as_float(pixels))
        for conv in self.convs:
            x = torch.relu(conv(x))
        mean, logvar = self.head(x.flatten(1)).chunk(2, -1)
        logvar = logvar.clamp(-10.0, 5.0)
        return mean.reshape(*batch, -1), logvar.exp().reshape(*batch, -1)


class ConvDecoder(nn.Module):
    """A linear layer and four stride-2 transposed convs back to an image in [0, 1].

    Args:
        size: image size, 48 or 64.
        latent_dim: size of ``z``.
        depth: channels of the last transposed conv input (mirrors the encoder).
    """

    def __init__(self, *, size: int = 48, latent_dim: int = 4, depth: int = 16):
        super().__init__()
        _check_size(size)
        self.base = size // 16
        chans = [depth * 8, depth * 4, depth * 2, depth, 3]
        self.fc = nn.Linear(latent_dim, chans[0] * self.base**2)
        self.deconvs = nn.ModuleList(
            nn.ConvTranspose2d(chans[i], chans[i + 1], 4, stride=2, padding=1) for i in range(4)
        )
        self.chans0 = chans[0]

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Decode ``z`` (..., latent_dim) to an image (..., H, W, 3) in [0, 1]."""
        batch = z.shape[:-1]
        x = self.fc(z.reshape(-1, z.shape[-1])).reshape(-1, self.chans0, self.base, self.base)
        for i, deconv in enumerate(self.deconvs):
            x = deconv(torch.relu(x) if i else x)
        x = torch.sigmoid(x).permute(0, 2, 3, 1)
        return x.reshape(*batch, *x.shape[1:])


class VAE(nn.Module):
    """A beta-VAE as two TensorDictModules, ``encoder`` and ``decoder``, with a N(0, I) prior.

    ``version`` counts the optimiser steps taken on the VAE (see :meth:`track`): latents cached
    with an older version are stale. It is a plain int, outside ``state_dict``, so checkpoints
    stay loadable; a resumed run restores it itself.

    Args:
        size: image size, 48 or 64.
        latent_dim: size of ``z`` (RIG uses 4 to 16).
        depth: conv width.
        blur: the standard deviation, in pixels, of a fixed Gaussian blur through which the
            encoder sees its images and against which the decoder is trained (:meth:`target`);
            0: none.
        pixels_key: where the encoder reads images.
        latent_keys: where the encoder writes the mean and the variance.
        sample_key: where a reparameterised sample of ``z`` is written for the decoder.
        reconstruction_key: where the decoder writes the image.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from reverie.modules import VAE
        >>> vae = VAE(size=48, latent_dim=4)
        >>> td = TensorDict(pixels=torch.zeros(2, 48, 48, 3, dtype=torch.uint8), batch_size=[2])
        >>> td = vae.encoder(td)
        >>> td["latent"].shape
        torch.Size([2, 4])
    """

    def __init__(
        self,
        *,
        size: int = 48,
        latent_dim: int = 4,
        depth: int = 16,
        blur: float = 0.0,
        pixels_key: NestedKey = "pixels",
        latent_keys: Sequence[NestedKey] = ("latent", "latent_var"),
        sample_key: NestedKey = "latent_sample",
        reconstruction_key: NestedKey = "reconstruction",
    ):
        super().__init__()
        self.size, self.latent_dim, self.blur = size, latent_dim, float(blur)
        self.version = 0
        self.encoder = TensorDictModule(
            ConvEncoder(size=size, latent_dim=latent_dim, depth=depth, blur=blur),
            in_keys=[pixels_key],
            out_keys=list(latent_keys),
        )
        self.decoder = TensorDictModule(
            ConvDecoder(size=size, latent_dim=latent_dim, depth=depth),
            in_keys=[sample_key],
            out_keys=[reconstruction_key],
        )

    def track(self, optimizer: torch.optim.Optimizer) -> torch.optim.Optimizer:
        """Bump :attr:`version` after every step of ``optimizer`` (which must train this VAE).

        Returns:
            The optimizer, for chaining.
        """
        optimizer.register_step_post_hook(lambda *_: self.bump())
        return optimizer

    def bump(self) -> int:
        """Mark the weights as changed: every latent made before is stale. Returns the version."""
        self.version += 1
        return self.version

    def encode(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The posterior mean and variance of uint8 ``pixels``."""
        return self.encoder.module(pixels)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """An image in [0, 1] for latent ``z``."""
        return self.decoder.module(z)

    def target(self, pixels: torch.Tensor) -> torch.Tensor:
        """What the decoder is trained to give back for uint8 ``pixels`` ``(..., H, W, 3)``.

        The image as float in [0, 1], of the same shape, through the encoder's blur.
        """
        x = self.encoder.module.blur(as_float(pixels)).permute(0, 2, 3, 1)
        return x.reshape(pixels.shape)

    def sample_prior(self, *shape: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Draw latents from the prior N(0, I)."""
        device = next(self.parameters()).device
        return torch.randn(*shape, self.latent_dim, generator=generator, device=device)
