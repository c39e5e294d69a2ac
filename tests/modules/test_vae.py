from __future__ import annotations

import torch
from tensordict import TensorDict

from reverie.modules.vae import VAE


def test_shapes_for_48_and_64():
    for size in (48, 64):
        vae = VAE(size=size, latent_dim=6, depth=4)
        td = TensorDict(pixels=torch.zeros(3, size, size, 3, dtype=torch.uint8), batch_size=[3])
        td = vae.encoder(td)
        assert td["latent"].shape == (3, 6) and (td["latent_var"] > 0).all()
        assert vae.decode(td["latent"]).shape == (3, size, size, 3)
        assert vae.sample_prior(5).shape == (5, 6)


def test_prior_sampling_is_seeded():
    vae = VAE(size=48, latent_dim=4, depth=4)
    a = vae.sample_prior(4, generator=torch.Generator().manual_seed(0))
    b = vae.sample_prior(4, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)
