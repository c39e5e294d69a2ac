"""Where RIG's exploration goals come from when they are seen frames: draws from replay.

A goal pool is a callable ``draw(n)`` that returns ``n`` stored uint8 images (or ``None`` while
the buffer is empty); :meth:`~reverie.transforms.LatentGoalSampler.set_goal_pool` takes one.

- :func:`replay_goal_pool` draws stored frames uniformly: goals follow where exploration went.
- :class:`SkewedGoalPool` draws them with Skew-Fit's weights, the estimated density of each
  frame raised to a power ``alpha`` <= 0 (Pong et al., 2020), so that rarely visited states are
  drawn more often than their share and the goals spread towards uniform over what was seen.
  The density comes from each frame's latent: the distance to its k-th nearest neighbour among
  a uniform reference subsample, raised to the latent's intrinsic dimension
  (:func:`intrinsic_dimension`), not from the VAE's likelihood.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict.utils import NestedKey

from reverie._shim import storage_column

__all__ = [
    "replay_goal_pool",
    "SkewedGoalPool",
    "intrinsic_dimension",
    "knn_radius",
    "skew_weights",
]


def replay_goal_pool(rb, *, seed: int, key: NestedKey = "pixels") -> Callable[[int], Any]:
    """A :meth:`LatentGoalSampler.set_goal_pool` draw: ``n`` stored images, uniformly at random.

    It reads only the images' column; before the first transition is stored it returns ``None``
    (the sampler then draws from the prior).
    """
    gen = torch.Generator().manual_seed(seed)

    def draw(n: int) -> torch.Tensor | None:
        if not len(rb):
            return None
        return storage_column(rb, key)[torch.randint(len(rb), (n,), generator=gen)]

    return draw


def knn_radius(points: torch.Tensor, reference: torch.Tensor, k: int, chunk: int = 8192):
    """Distances from each of ``points`` to its 1st..k-th nearest ``reference`` points (N x k).

    A point that is itself in ``reference`` counts itself as its first neighbour, at distance 0.
    """
    k = min(k, len(reference))
    return torch.cat(
        [torch.cdist(c, reference).topk(k, largest=False).values for c in points.split(chunk)]
    )


def intrinsic_dimension(radii: torch.Tensor) -> float:
    """Levina and Bickel's maximum-likelihood estimate of the data's dimension from kNN radii.

    ``radii`` is N x k (sorted ascending, as :func:`knn_radius` gives); zero radii (a point and
    itself, or repeated frames) are left out of the logs. Points on a curve give about 1, on a
    surface about 2, whatever the space they sit in.
    """
    if radii.shape[1] < 2:
        raise ValueError(f"intrinsic_dimension needs at least 2 neighbours, got {radii.shape[1]}.")
    r = radii.clamp_min(torch.finfo(radii.dtype).tiny)
    logs = torch.log(r[:, -1:] / r[:, :-1])
    keep = (radii[:, :1] > 0).squeeze(1) & (logs.mean(1) > 0)
    if not keep.any():
        raise ValueError("intrinsic_dimension: every point has a zero-distance neighbour.")
    return float(1.0 / logs[keep].mean())


def skew_weights(
    radius: torch.Tensor, dimension: float, alpha: float, max_ratio: float = 10.0
) -> torch.Tensor:
    """Draw probabilities ``p ** alpha`` from kNN radii, with ``p ~ radius ** -dimension``.

    Normalised, then each capped at ``max_ratio`` times the mean and normalised again.
    """
    w = radius.clamp_min(torch.finfo(radius.dtype).tiny) ** (-alpha * dimension)
    w = w / w.sum()
    w = torch.minimum(w, torch.full_like(w, max_ratio / len(w)))
    return w / w.sum()


class SkewedGoalPool:
    """Draw stored images with weights ``p(z) ** alpha``: Skew-Fit's goal distribution.

    The density ``p`` of a stored frame is estimated from its latent ``z`` as ``r_k(z) ** -m``,
    where ``r_k`` is the distance to its ``neighbours``-th nearest latent in a uniform
    subsample of ``reference`` stored rows, and ``m`` the latents' intrinsic dimension
    (:func:`intrinsic_dimension`, measured on the same neighbours). A frame's weight is then
    ``r_k ** (-alpha * m)``, normalised and capped at ``max_ratio`` times the mean weight, as
    Skew-Fit caps its weights. ``alpha = 0`` draws uniformly (:func:`replay_goal_pool`);
    ``alpha = -1`` aims at uniform over the visited states.

    The weights are refitted, with a fresh reference subsample, whenever ``vae.version`` has
    changed (the latents moved); rows stored since are weighted against the same reference as
    they are first needed. Rows overwritten in a full ring buffer keep their old weight until
    the next refit. The latents are read from the buffer's cached column (``latent_key``), made
    fresh first by ``refresh`` (e.g. :meth:`GoalRelabel.refresh`) when given.

    Args:
        rb: the replay buffer (its storage holds ``key`` and ``latent_key``).
        vae: the live VAE (its ``version`` says when to refit).
        alpha: the skew exponent, at most 0.
        seed: seeds the reference subsample and the draws.
        neighbours: ``k`` of the kNN radius (at least 2).
        reference: rows in the reference subsample.
        max_ratio: cap on a weight, in means.
        key: the images' column.
        latent_key: the latents' column.
        refresh: called before each refit to bring the cached latents up to the VAE.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from reverie.modules import VAE
        >>> from reverie.transforms import LatentGoalSampler
        >>> vae = VAE(size=48, latent_dim=4)
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
        >>> pixels = torch.zeros(50, 48, 48, 3, dtype=torch.uint8)
        >>> _ = rb.extend(TensorDict({"pixels": pixels, "latent": torch.randn(50, 4)}, [50]))
        >>> pool = SkewedGoalPool(rb, vae, alpha=-1.0, seed=0)
        >>> pool(3).shape
        torch.Size([3, 48, 48, 3])
        >>> sampler = LatentGoalSampler(vae, mode="replay")
        >>> sampler.set_goal_pool(pool)  # each training episode's goal: a skewed stored frame
    """

    def __init__(
        self,
        rb,
        vae,
        *,
        alpha: float,
        seed: int,
        neighbours: int = 10,
        reference: int = 4096,
        max_ratio: float = 10.0,
        key: NestedKey = "pixels",
        latent_key: NestedKey = "latent",
        refresh: Callable[[], Any] | None = None,
    ):
        if not alpha <= 0:
            raise ValueError(f"SkewedGoalPool alpha must be <= 0 (0 draws uniformly), got {alpha}.")
        if neighbours < 2:
            raise ValueError(f"SkewedGoalPool neighbours must be >= 2, got {neighbours}.")
        if reference < neighbours or max_ratio < 1:
            raise ValueError(
                f"SkewedGoalPool needs reference >= neighbours and max_ratio >= 1, got "
                f"reference={reference}, max_ratio={max_ratio}."
            )
        self.rb, self.vae, self.alpha = rb, vae, float(alpha)
        self.neighbours, self.reference, self.max_ratio = neighbours, reference, max_ratio
        self.key, self.latent_key, self._refresh = key, latent_key, refresh
        self.generator = torch.Generator().manual_seed(seed)
        self.dimension: float | None = None
        self._version: int | None = None
        self._ref: torch.Tensor | None = None
        self._radius = torch.zeros(0)

    def _latents(self) -> torch.Tensor:
        return storage_column(self.rb, self.latent_key).reshape(len(self.rb), -1).float()

    def _fit(self) -> None:
        if self._refresh is not None:
            self._refresh()
        latents = self._latents()
        n = len(latents)
        pick = torch.randperm(n, generator=self.generator)[: min(self.reference, n)]
        self._ref = latents[pick]
        radii = knn_radius(latents, self._ref, self.neighbours + 1)
        # the dimension from the reference rows alone, whose nearest is themselves: for the
        # others the first column is a true neighbour, and dropping it biases the estimate up
        # (2.5 against 2.0 on a reacher run's 50 000 rows). The radius: the k-th neighbour
        # besides itself for a reference row; the (k+1)-th for the others is close enough at
        # a subsample of thousands
        own = radii[pick][:, 1:]
        self.dimension = intrinsic_dimension(own) if len(pick) > self.neighbours + 1 else 1.0
        self._radius = radii[:, -1]
        self._version = self.vae.version

    def weights(self) -> torch.Tensor:
        """The current draw probability of every stored row (refitting when the VAE changed)."""
        n = len(self.rb)
        if self._version != self.vae.version or self._ref is None or n < len(self._radius):
            self._fit()
        elif n > len(self._radius):
            new = self._latents()[len(self._radius) :]
            self._radius = torch.cat(
                [self._radius, knn_radius(new, self._ref, self.neighbours + 1)[:, -1]]
            )
        return skew_weights(self._radius, self.dimension, self.alpha, self.max_ratio)

    def __call__(self, n: int) -> torch.Tensor | None:
        """``n`` stored images drawn by :meth:`weights`, or ``None`` while the buffer is empty."""
        if not len(self.rb):
            return None
        rows = torch.multinomial(self.weights(), n, replacement=True, generator=self.generator)
        return storage_column(self.rb, self.key)[rows]
