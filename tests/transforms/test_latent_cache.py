"""The latent cache of GoalRelabel on real dm_control reacher frames (48 px)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from reverie.envs import make_env
from reverie.losses.vae import VAELoss
from reverie.modules.vae import VAE
from reverie.transforms.goals import GoalRelabel
from reverie.transforms.latent import LatentGoalSampler, VAEEncode

SIZE = 48
VERSION = "latent_version"


@pytest.fixture(scope="module")
def rollout():
    """40 real reacher transitions (two short episodes), pixels only."""
    env = make_env("dmc", domain="reacher", task="easy", size=SIZE, seed=0)
    torch.manual_seed(0)
    first = env.rollout(20, break_when_any_done=False)
    second = env.rollout(20, break_when_any_done=False)
    env.close()
    first["collector", "traj_ids"] = torch.zeros(20, dtype=torch.long)
    second["collector", "traj_ids"] = torch.ones(20, dtype=torch.long)
    return torch.cat([first, second])


def _encode_rows(vae: VAE, td: TensorDict) -> TensorDict:
    """What the env's VAEEncode(version_key=...) writes at collection, for stored rows."""
    td = td.clone()
    encode = VAEEncode(vae, in_keys=["pixels"], version_key=VERSION)
    encode(td)
    encode(td["next"])
    td["goal", "latent"] = vae.sample_prior(td.shape[0])
    td["next", "goal", "latent"] = td["goal", "latent"]
    return td


def _buffer(
    vae: VAE, rollout: TensorDict, *, cache: bool, seed: int = 0, reward="latent",
    fractions=(0.25, 0.25, 0.25, 0.25),
):  # fmt: skip
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=32)
    relabel = GoalRelabel(
        vae,
        fractions=fractions,
        reward=reward,
        cache=cache,
        version_key=VERSION,
        generator=torch.Generator().manual_seed(seed),
    )
    rb.append_transform(relabel)
    relabel.attach(rb)
    return rb, relabel


def _vae_step(vae: VAE, pixels: torch.Tensor) -> None:
    optim = vae.track(torch.optim.Adam(vae.parameters(), lr=1e-2))
    loss = VAELoss(vae, beta=1.0)(TensorDict(pixels=pixels, batch_size=[pixels.shape[0]]))
    optim.zero_grad()
    loss["loss_vae"].backward()
    optim.step()


def _fresh_goal_set(vae: VAE, rows: TensorDict) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([vae.encode(rows["pixels"])[0], vae.encode(rows["next", "pixels"])[0]])


def test_version_key_has_a_spec_and_counts_optimizer_steps(rollout):
    torch.manual_seed(0)
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    env = TransformedEnv(
        make_env("dmc", domain="reacher", task="easy", size=SIZE, seed=0),
        Compose(VAEEncode(vae, in_keys=["pixels"], version_key=VERSION), LatentGoalSampler(vae)),
    )
    check_env_specs(env, seed=0)
    assert int(env.reset()[VERSION]) == 0
    _vae_step(vae, rollout["pixels"][:4])
    assert vae.version == 1 and int(env.reset()[VERSION]) == 1
    env.close()


def test_cached_equals_fresh_when_the_vae_has_not_changed(rollout):
    torch.manual_seed(0)
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    rows = _encode_rows(vae, rollout)
    cached_rb, cached = _buffer(vae, rows, cache=True)
    fresh_rb, fresh = _buffer(vae, rows, cache=False)
    cached_rb.extend(rows)
    fresh_rb.extend(rows)
    for _ in range(3):
        torch.manual_seed(1)  # the same sampled indices in both buffers
        a = cached_rb.sample()
        torch.manual_seed(1)
        b = fresh_rb.sample()
        assert torch.equal(a["index"], b["index"])
        assert torch.equal(a["relabel_source"], b["relabel_source"])
        for key in ["latent", ("next", "latent"), ("goal", "latent"), ("next", "reward")]:
            torch.testing.assert_close(a[key], b[key], atol=1e-5, rtol=0)
    assert cached.encoded == 0 and fresh.encoded > 0


def test_no_stale_latent_reaches_the_loss_after_a_vae_update(rollout):
    torch.manual_seed(0)
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    rows = _encode_rows(vae, rollout)
    rb, relabel = _buffer(vae, rows, cache=True)
    rb.extend(rows)
    _vae_step(vae, rollout["pixels"][:8])
    batch = rb.sample()  # lazily: every sampled row is stale and re-encoded
    with torch.no_grad():
        z = vae.encode(batch["pixels"])[0]
        z_next = vae.encode(batch["next", "pixels"])[0]
    stale = rows["latent"][batch["index"]]
    assert not torch.allclose(stale, z, atol=1e-4)  # the update did change the latents
    torch.testing.assert_close(batch["latent"], z, atol=1e-5, rtol=0)
    torch.testing.assert_close(batch["next", "latent"], z_next, atol=1e-5, rtol=0)
    # a future or buffer goal is the fresh encoding of some stored image
    fresh_goals = _fresh_goal_set(vae, rows)
    stored = (batch["relabel_source"] == 1) | (batch["relabel_source"] == 3)
    assert stored.any()
    gap = torch.cdist(batch["goal", "latent"][stored], fresh_goals).min(-1).values
    stale_goals = torch.cat([rows["latent"], rows["next", "latent"]])
    stale_gap = torch.cdist(batch["goal", "latent"][stored], stale_goals).min(-1).values
    assert gap.max() < 1e-3 < stale_gap.min(), (gap.max(), stale_gap.min())
    torch.testing.assert_close(
        batch["next", "reward"], -(z_next - batch["goal", "latent"]).norm(dim=-1, keepdim=True)
    )
    # the re-encoded rows were written back with the new version
    versions = rb.storage[batch["index"]][VERSION]
    assert (versions == vae.version).all()


def test_refresh_reencodes_every_stale_row_once(rollout):
    torch.manual_seed(0)
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    rows = _encode_rows(vae, rollout)
    rb, relabel = _buffer(vae, rows, cache=True)
    rb.extend(rows)
    assert relabel.refresh() == 0
    _vae_step(vae, rollout["pixels"][:8])
    relabel.encoded = 0
    assert relabel.refresh() == 2 * len(rows)  # observation and next observation of each row
    assert relabel.encoded == len(rows) + 2  # next latents copied but at the 2 episode ends
    stored = rb.storage[torch.arange(len(rows))]
    with torch.no_grad():
        torch.testing.assert_close(stored["latent"], vae.encode(rows["pixels"])[0])
        fresh_next = vae.encode(rows["next", "pixels"])[0]
    torch.testing.assert_close(stored["next", "latent"], fresh_next, atol=1e-4, rtol=0)
    assert (stored[VERSION] == vae.version).all()
    assert (stored["next", VERSION] == vae.version).all()
    relabel.encoded = 0
    rb.sample()
    assert relabel.encoded == 0  # after the bulk refresh, relabeling needs no encoder pass


def test_cache_needs_the_index_and_a_variance_key_for_mahalanobis(rollout):
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    with pytest.raises(ValueError, match="var_key"):
        GoalRelabel(vae, cache=True, metric="mahalanobis")
    relabel = GoalRelabel(vae, cache=True, fractions=[1.0, 0.0, 0.0, 0.0])
    rows = _encode_rows(vae, rollout[:4])
    with pytest.raises(KeyError, match="index"):
        relabel(rows)


def test_pixel_mse_decodes_only_goals_without_an_image(rollout):
    torch.manual_seed(0)
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    rows = _encode_rows(vae, rollout)
    rb, relabel = _buffer(vae, rows, cache=True, reward="pixel_mse")
    rb.extend(rows)
    batch = rb.sample()
    source = batch["relabel_source"]
    own = (source == 0) | (source == 2)  # rollout and prior goals have no image of their own
    assert own.any() and (~own).any()
    # a rollout goal is decoded once: the episode's rows share it
    rollout_goals = torch.unique(batch["goal", "latent"][source == 0], dim=0)
    assert relabel.decoded == int((source == 2).sum()) + len(rollout_goals)
    with torch.no_grad():
        x_next = vae.target(batch["next", "pixels"]).flatten(1)
        decoded = vae.decode(batch["goal", "latent"][own]).flatten(1)
    mse = -(x_next[own] - decoded).pow(2).mean(-1, keepdim=True)
    torch.testing.assert_close(batch["next", "reward"][own], mse, atol=1e-6, rtol=0)
    # a future or buffer goal's image is a stored image as seen, not a decoding
    seen = vae.target(torch.cat([rows["pixels"], rows["next", "pixels"]])).flatten(1)
    stored_mse = -torch.cdist(x_next[~own], seen).pow(2) / seen.shape[1]
    gap = (stored_mse - batch["next", "reward"][~own]).abs().min(-1).values
    assert gap.max() < 1e-5, gap.max()


def test_pixel_mse_decodes_a_rollout_goal_once_per_vae_version(rollout):
    torch.manual_seed(0)
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    rows = _encode_rows(vae, rollout)
    episode = rows["collector", "traj_ids"]
    rows["goal", "latent"] = vae.sample_prior(2)[episode]  # a goal per episode, as collected
    rb, relabel = _buffer(vae, rows, cache=True, reward="pixel_mse", fractions=[1, 0, 0, 0])
    rb.extend(rows)

    def check(batch) -> None:
        with torch.no_grad():
            image = vae.decode(batch["goal", "latent"])
        x_next = vae.target(batch["next", "pixels"])
        mse = -(x_next - image).pow(2).flatten(1).mean(-1, keepdim=True)
        torch.testing.assert_close(batch["next", "reward"], mse, atol=1e-5, rtol=0)

    check(rb.sample())
    assert relabel.decoded == 2  # 32 rows of two episodes: two decodings
    check(rb.sample())
    assert relabel.decoded == 2  # remembered
    with torch.no_grad():  # the VAE changes: the remembered decoding is stale
        for p in vae.decoder.parameters():
            p.mul_(0.5)
    vae.bump()
    check(rb.sample())
    assert relabel.decoded == 4
