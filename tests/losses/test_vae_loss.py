from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reverie.envs import make_env
from reverie.losses.vae import VAELoss
from reverie.modules.vae import VAE


@pytest.fixture(scope="module")
def frames():
    env = make_env("dmc", domain="reacher", task="easy", size=48, seed=0)
    torch.manual_seed(0)
    ro = env.rollout(64, break_when_any_done=False)
    env.close()
    return TensorDict(pixels=ro["next", "pixels"], batch_size=[64])


def test_default_keys_and_set_keys(frames):
    vae = VAE(size=48, latent_dim=4, depth=8)
    loss = VAELoss(vae, beta=1.0)
    assert loss.tensor_keys.pixels == "pixels"
    out = loss(frames[:4])
    assert set(loss.out_keys) <= set(out.keys())
    loss.set_keys(pixels=("next", "pixels"))
    out2 = loss(TensorDict({"next": {"pixels": frames["pixels"][:4]}}, batch_size=[4]))
    assert torch.isfinite(out2["loss_vae"])


def test_gradients_reach_encoder_and_decoder(frames):
    vae = VAE(size=48, latent_dim=4, depth=8)
    VAELoss(vae)(frames[:8])["loss_vae"].backward()
    for name, module in (("encoder", vae.encoder), ("decoder", vae.decoder)):
        grads = [p.grad.abs().sum() for p in module.parameters() if p.grad is not None]
        assert grads and sum(grads) > 0, name


def test_kl_weight_and_bad_beta(frames):
    vae = VAE(size=48, latent_dim=4, depth=8)
    torch.manual_seed(1)
    a = VAELoss(vae, beta=0.0)(frames[:8])
    assert a["loss_kl"] == 0
    with pytest.raises(ValueError, match="beta"):
        VAELoss(vae, beta=-1.0)
    with pytest.raises(ValueError, match="48, 64"):
        VAE(size=40)


def test_loss_decreases_on_real_rendered_frames(frames):
    torch.manual_seed(0)
    vae = VAE(size=48, latent_dim=4, depth=8)
    loss = VAELoss(vae, beta=1.0)
    opt = torch.optim.Adam(vae.parameters(), lr=2e-3)

    def measure():
        torch.manual_seed(123)  # the same reparameterisation noise each time
        with torch.no_grad():
            return loss(frames)["loss_reconstruction"].item()

    before = measure()
    for _ in range(80):
        out = loss(frames)
        opt.zero_grad()
        out["loss_vae"].backward()
        opt.step()
    after = measure()
    assert after < 0.7 * before, (before, after)
