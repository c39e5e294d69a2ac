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


def test_without_blur_the_target_is_the_image_itself():
    vae = VAE(size=48, latent_dim=4, depth=4)
    pixels = torch.randint(0, 256, (2, 5, 48, 48, 3), dtype=torch.uint8)
    assert torch.equal(vae.target(pixels), pixels.float() / 255.0)


def test_the_blur_is_what_the_encoder_sees_and_the_decoder_is_trained_against():
    from reverie.losses.vae import VAELoss
    from reverie.modules.vae import GaussianBlur

    torch.manual_seed(0)
    blurred = VAE(size=48, latent_dim=4, depth=4, blur=2.0)
    plain = VAE(size=48, latent_dim=4, depth=4)
    plain.load_state_dict(blurred.state_dict())  # the blur adds no weights
    pixels = torch.randint(0, 256, (3, 48, 48, 3), dtype=torch.uint8)
    soft = GaussianBlur(2.0)(pixels.permute(0, 3, 1, 2).float() / 255.0)
    assert torch.allclose(blurred.target(pixels), soft.permute(0, 2, 3, 1))
    # the encoder's convolutions read the blurred image
    conv = blurred.encoder.module.convs[0]
    assert torch.allclose(
        torch.relu(conv(soft)), torch.relu(plain.encoder.module.convs[0](soft)), atol=1e-6
    )
    assert not torch.allclose(blurred.encode(pixels)[0], plain.encode(pixels)[0])
    # the loss reconstructs the blurred image: a decoder that gives it back exactly costs no
    # reconstruction error
    loss = VAELoss(blurred, beta=0.0)
    blurred.decode = lambda z: blurred.target(pixels)
    out = loss(TensorDict(pixels=pixels, batch_size=[3]))
    assert float(out["loss_reconstruction"]) < 1e-10


def test_a_negative_blur_is_refused():
    import pytest

    with pytest.raises(ValueError, match=r"blur sigma must be >= 0 pixels, got -1"):
        VAE(size=48, latent_dim=4, blur=-1)


def test_blurred_reacher_frames_keep_telling_a_far_wrist_from_a_near_one():
    """Real frames: the raw error saturates once the thin links stop overlapping; blurred not."""
    import math

    from torchrl.envs.utils import RandomPolicy

    from reverie.envs import make_env

    env = make_env("dmc", domain="reacher", task="easy", size=48, seed=0)
    data = env.rollout(600, RandomPolicy(env.action_spec), break_when_any_done=False)
    env.close()
    q = data["state"][:, :2]
    delta = torch.remainder(q[:, None] - q[None] + math.pi, 2 * math.pi) - math.pi
    same_shoulder = delta[..., 0].abs() < 0.1
    wrist = delta[..., 1].abs()
    near, far = same_shoulder & (wrist > 0.3) & (wrist < 0.6), same_shoulder & (wrist > 1.5)
    assert near.sum() > 50 and far.sum() > 50

    def ratio(blur):
        x = VAE(size=48, latent_dim=4, depth=4, blur=blur).target(data["pixels"]).flatten(1)
        error = torch.cdist(x, x)
        return float(error[far].median() / error[near].median())

    assert ratio(0.0) < 1.15  # a 1.5 rad miss looks about as wrong as a 0.3 rad one
    assert ratio(3.0) > 1.4
