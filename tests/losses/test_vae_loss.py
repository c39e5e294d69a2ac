from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reverie.envs import make_env
from reverie.losses.vae import VAELoss, pairwise_stress
from reverie.modules.vae import VAE, GaussianBlur, as_float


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


def _stress_after(frames, isometry: float, steps: int = 100) -> float:
    torch.manual_seed(0)
    vae = VAE(size=48, latent_dim=4, depth=8)
    loss = VAELoss(vae, beta=0.5, isometry=isometry, isometry_blur=8.0)
    opt = torch.optim.Adam(vae.parameters(), lr=2e-3)
    for _ in range(steps):
        out = loss(frames)
        opt.zero_grad()
        out["loss_vae"].backward()
        opt.step()
    with torch.no_grad():
        z = vae.encode(frames["pixels"])[0]
        return float(pairwise_stress(z, GaussianBlur(8.0)(as_float(frames["pixels"]))))


def test_isometry_term_holds_latent_distances_to_blurred_image_distances(frames):
    # a plain VAE's latent distances on real reacher frames stray from the blurred images'
    plain, held = _stress_after(frames, 0.0), _stress_after(frames, 100.0)
    assert held < 0.5 * plain, (plain, held)


def test_isometry_off_costs_nothing_and_bad_weight_is_refused(frames):
    vae = VAE(size=48, latent_dim=4, depth=8)
    assert VAELoss(vae, beta=1.0)(frames[:8])["loss_isometry"] == 0
    assert VAELoss(vae, beta=1.0, isometry=1.0)(frames[:8])["loss_isometry"] > 0
    with pytest.raises(ValueError, match="isometry must be >= 0"):
        VAELoss(vae, isometry=-1.0)


def test_pairwise_stress_ignores_scale_and_sees_distortion():
    torch.manual_seed(0)
    z = torch.randn(16, 3)
    images = torch.cat([z, torch.zeros(16, 5)], 1)  # the same distances, more dimensions
    assert pairwise_stress(z, 3.0 * images) < 1e-6
    assert pairwise_stress(z, images.pow(3)) > 1e-2
