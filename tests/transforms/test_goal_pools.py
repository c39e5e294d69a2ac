"""RIG's pools of seen frames as goals: the uniform draw and Skew-Fit's skewed one."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from reverie.data.goal_pools import SkewedGoalPool, intrinsic_dimension, knn_radius
from reverie.modules import VAE


def _embed(points: torch.Tensor, dim: int = 8, seed: int = 0) -> torch.Tensor:
    """``points`` (N x d) placed in ``dim`` dimensions by a random rotation."""
    gen = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(dim, dim, generator=gen))
    return points @ q[: points.shape[1]]


def _buffer(latents: torch.Tensor) -> TensorDictReplayBuffer:
    """A buffer whose row i holds ``latents[i]`` and a 4 x 4 image whose first byte is i % 256."""
    n = len(latents)
    pixels = torch.zeros(n, 4, 4, 3, dtype=torch.uint8)
    pixels[:, 0, 0, 0] = (torch.arange(n) % 256).to(torch.uint8)
    pixels[:, 0, 0, 1] = (torch.arange(n) // 256).to(torch.uint8)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(2 * n))
    rb.extend(TensorDict({"pixels": pixels, "latent": latents}, batch_size=[n]))
    return rb


def _rows(images: torch.Tensor) -> torch.Tensor:
    return images[:, 0, 0, 0].long() + 256 * images[:, 0, 0, 1].long()


def _skewed_square(n: int, seed: int = 0) -> torch.Tensor:
    """Points in the unit square whose density along x is 1 / (2 sqrt(x)), embedded in 8-D."""
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 2, generator=gen)
    return _embed(torch.stack([u[:, 0] ** 2, u[:, 1]], 1))


def test_intrinsic_dimension_reads_a_surface_and_a_curve_in_eight_dimensions():
    gen = torch.Generator().manual_seed(1)
    plane = _embed(torch.rand(3000, 2, generator=gen) * 4)
    angle = torch.rand(3000, generator=gen) * 6.28
    circle = _embed(torch.stack([angle.cos(), angle.sin()], 1))
    for points, truth in ((plane, 2.0), (circle, 1.0)):
        radii = knn_radius(points, points, 11)[:, 1:]  # drop each point itself
        assert abs(intrinsic_dimension(radii) - truth) < 0.25 * truth


def test_the_pool_reads_the_dimension_of_a_surface_past_its_reference_subsample():
    # 20 000 rows against a 1000-row reference: most rows are not in it
    latents = _embed(torch.rand(20000, 2, generator=torch.Generator().manual_seed(3)))
    pool = SkewedGoalPool(_buffer(latents), VAE(size=48, latent_dim=8), alpha=-1.0, seed=0,
                          reference=1000)  # fmt: skip
    pool.weights()
    assert abs(pool.dimension - 2.0) < 0.25, pool.dimension


def test_skewed_draws_spread_towards_uniform_over_the_visited_states():
    latents = _skewed_square(6000)
    rb = _buffer(latents)
    vae = VAE(size=48, latent_dim=8)
    x = (latents @ _embed(torch.eye(2)).T)[:, 0]  # back to the square's x

    def spread(pool) -> float:
        drawn = x[_rows(pool(20000))]
        share = torch.histc(drawn, bins=5, min=0, max=1) / len(drawn)
        return float((share - 0.2).abs().sum() / 2)  # total variation to uniform in x

    uniform = spread(SkewedGoalPool(rb, vae, alpha=0.0, seed=0))
    skewed = spread(SkewedGoalPool(rb, vae, alpha=-1.0, seed=0))
    assert uniform > 0.2, uniform  # half the frames lie in x < 0.25
    assert skewed < 0.4 * uniform, (skewed, uniform)


def test_weights_follow_new_rows_and_are_refitted_when_the_vae_changes():
    latents = _skewed_square(2000)
    rb = _buffer(latents[:1500])
    vae = VAE(size=48, latent_dim=8)
    refreshed = []
    pool = SkewedGoalPool(rb, vae, alpha=-1.0, seed=0, refresh=lambda: refreshed.append(1))
    first = pool.weights()
    assert len(first) == 1500 and refreshed == [1]
    assert torch.equal(pool.weights(), first)  # nothing changed: no refit
    rb.extend(TensorDict({"pixels": torch.zeros(500, 4, 4, 3, dtype=torch.uint8),
                          "latent": latents[1500:]}, batch_size=[500]))  # fmt: skip
    grown = pool.weights()
    assert len(grown) == 2000 and refreshed == [1]  # new rows weighted against the reference
    # the latents move (a VAE round re-encoded them): the weights follow after the version bump
    storage = rb.storage._storage
    storage["latent"][:1000] = storage["latent"][:1000] * 0.01
    assert torch.equal(pool.weights(), grown)
    vae.bump()
    moved = pool.weights()
    assert refreshed == [1, 1]
    assert moved[:1000].sum() < 0.5 * grown[:1000].sum()  # crowded rows now weigh less


def test_an_empty_buffer_gives_no_goal_and_bad_settings_name_themselves():
    vae = VAE(size=48, latent_dim=8)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
    assert SkewedGoalPool(rb, vae, alpha=-1.0, seed=0)(3) is None
    with pytest.raises(ValueError, match="alpha must be <= 0"):
        SkewedGoalPool(rb, vae, alpha=0.5, seed=0)
    with pytest.raises(ValueError, match="neighbours must be >= 2"):
        SkewedGoalPool(rb, vae, alpha=-1.0, seed=0, neighbours=1)
