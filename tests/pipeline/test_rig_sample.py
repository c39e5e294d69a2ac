"""sample_columns: RIG's batches without their images equal rb.sample()'s (real reacher frames)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, RandomSampler, TensorDictReplayBuffer

from reverie.algos.rig import sample_columns
from reverie.envs import make_env
from reverie.losses.vae import VAELoss
from reverie.modules.vae import VAE
from reverie.transforms.goals import GoalRelabel
from reverie.transforms.latent import VAEEncode

SIZE = 48
VERSION = "latent_version"
# what LeanTD3Loss reads on RIG's keys
LOSS_KEYS = [
    "latent",
    ("goal", "latent"),
    "action",
    ("next", "latent"),
    ("next", "goal", "latent"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
]


@pytest.fixture(scope="module")
def rows():
    """30 real reacher transitions (two episodes) with cached latents and prior goals."""
    env = make_env("dmc", domain="reacher", task="easy", size=SIZE, seed=0)
    torch.manual_seed(0)
    parts = [env.rollout(15, break_when_any_done=False) for _ in range(2)]
    env.close()
    for traj, part in enumerate(parts):
        part["collector", "traj_ids"] = torch.full((15,), traj)
    td = torch.cat(parts)
    vae = VAE(size=SIZE, latent_dim=4, depth=8)
    encode = VAEEncode(vae, in_keys=["pixels"], version_key=VERSION)
    encode(td)
    encode(td["next"])
    td["goal", "latent"] = vae.sample_prior(30)
    td["next", "goal", "latent"] = td["goal", "latent"]
    return vae, td


def _buffer(vae, td, folder):
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(64, scratch_dir=folder), batch_size=16)
    relabel = GoalRelabel(vae, cache=True, version_key=VERSION)
    rb.append_transform(relabel)
    relabel.attach(rb)
    rb.extend(td)
    return rb, relabel


def _same(lean, full, keys):
    for key in keys:
        torch.testing.assert_close(lean[key], full[key], msg=lambda m, k=key: f"{k}: {m}")


def test_batch_without_images_equals_rb_sample(rows, tmp_path):
    vae, td = rows
    rb, relabel = _buffer(vae, td, tmp_path / "a")
    keys = list(dict.fromkeys([*LOSS_KEYS, *relabel.batch_keys]))
    assert "pixels" not in keys and ("next", "pixels") not in keys
    out = ["index", "relabel_source", *keys]
    for step in range(3):
        if step == 2:  # a VAE step makes every row stale: their images come from storage
            optim = vae.track(torch.optim.Adam(vae.parameters(), lr=1e-2))
            loss = VAELoss(vae, beta=1.0)(TensorDict(pixels=td["pixels"][:8], batch_size=[8]))
            optim.zero_grad()
            loss["loss_vae"].backward()
            optim.step()
        # the buffer written to by the lean path: reset what it wrote back after each draw
        rb_full, _ = _buffer(vae, td, tmp_path / f"full{step}")
        torch.manual_seed(step)
        full = rb_full.sample()
        torch.manual_seed(step)
        encoded = relabel.encoded
        lean = sample_columns(rb, keys)
        assert "pixels" not in lean.keys() and "pixels" not in lean["next"].keys()
        _same(lean, full, out)
        if step == 2:
            assert relabel.encoded > encoded  # the stale rows were re-encoded
            with torch.no_grad():
                fresh = vae.encode(td["pixels"][lean["index"]])[0]
            torch.testing.assert_close(lean["latent"], fresh, atol=1e-5, rtol=0)
            assert (rb.storage[lean["index"]][VERSION] == vae.version).all()


class _WeightedSampler(RandomSampler):
    """A sampler that also returns importance weights, as prioritized samplers do."""

    def sample(self, storage, batch_size):
        index, _ = super().sample(storage, batch_size)
        return index, {"priority_weight": torch.ones(batch_size)}


def test_sample_columns_refuses_samplers_with_info(rows, tmp_path):
    vae, td = rows
    rb = TensorDictReplayBuffer(
        storage=LazyMemmapStorage(64, scratch_dir=tmp_path),
        sampler=_WeightedSampler(),
        batch_size=8,
    )
    rb.extend(td)
    with pytest.raises(ValueError, match="plain sampler"):
        sample_columns(rb, ["latent"])
