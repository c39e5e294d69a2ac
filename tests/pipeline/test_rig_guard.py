"""The VAE posterior-collapse guard of RIG on real dm_control reacher frames (MUJOCO_GL=egl)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reverie.algos.rig import collapsed, fit_vae, latent_spread
from reverie.envs import make_env
from reverie.losses.vae import VAELoss
from reverie.modules.vae import VAE

# Visual Reacher as the rig_reacher recipe renders it (the lowered top camera, goal images on)
REACHER = dict(domain="reacher", task="easy", size=48, camera=0, frame_skip=2, time_limit=2.0)


@pytest.fixture(scope="module")
def frames() -> torch.Tensor:
    env = make_env("dmc", seed=0, goals=True, **REACHER)
    torch.manual_seed(0)
    pixels = env.rollout(400, break_when_any_done=False)["next", "pixels"]
    env.close()
    return pixels.reshape(-1, 48, 48, 3)


def _fit(frames: torch.Tensor, *, threshold: float, seed: int = 0, steps: int = 300, **kwargs):
    torch.manual_seed(seed)
    vae = VAE(size=48, latent_dim=4, depth=8)
    loss = VAELoss(vae, beta=2.5)
    optim = vae.track(torch.optim.Adam(vae.parameters(), lr=2e-3))

    def images(n: int) -> TensorDict:
        return TensorDict(pixels=frames[torch.randint(len(frames), (n,))], batch_size=[n])

    kwargs = {"beta": 2.5, "batch_size": 32, "threshold": threshold, **kwargs}
    return vae, fit_vae(loss, optim, images, steps, **kwargs)


def test_spread_is_per_dimension_and_zero_for_identical_images(frames):
    vae = VAE(size=48, latent_dim=4, depth=8)
    spread = latent_spread(vae, frames[:64])
    assert spread.shape == (4,) and (spread > 0).all()
    same = latent_spread(vae, frames[:1].expand(16, -1, -1, -1))
    assert same.abs().max() < 1e-6


@pytest.mark.slow
def test_beta_2_5_without_warmup_collapses_and_the_guard_acts(frames):
    # KL weight 2.5 without warm-up and without the guard: every image encodes alike
    bare_vae, bare = _fit(frames, threshold=0.0)
    assert bare["restarts"] == 0 and bare["spread"].max() < 0.05, bare["spread"]
    # the posterior is the prior: its KL is near 0 too, so it counts as collapsed
    assert bare["kl_per_dim"].max() < 0.1, bare["kl_per_dim"]
    assert collapsed(bare_vae, frames[:256], 0.05, 0.1)
    # the guard sees it, re-initialises the VAE and restarts the warm-up at beta x 0.1; at
    # this size and budget that is not always enough to recover (seed 0 here did not, seed 1
    # did: BENCHMARKS.md), so this asserts the detection and the action, not the recovery
    vae, guarded = _fit(frames, threshold=0.05, check_every=50, max_restarts=2)
    assert guarded["restarts"] >= 1
    assert guarded["beta"] == pytest.approx(2.5 * 0.1 ** guarded["restarts"])
    # a restart gives the round its 300 steps again (each step and re-init bumps the version)
    assert vae.version > 300 + guarded["restarts"]


def test_bad_collapse_action_is_rejected(frames):
    with pytest.raises(ValueError, match="collapse action"):
        _fit(frames[:8], threshold=0.05, steps=1, action="pray")


def test_a_narrow_posterior_that_spreads_little_is_not_collapsed(frames):
    # one frame only and no KL weight: every image encodes alike (spread 0), but the posterior
    # narrows away from the prior, as a fresh VAE on Jaco's frames does before it spreads
    one = frames[:1].expand(32, -1, -1, -1)
    torch.manual_seed(0)
    vae = VAE(size=48, latent_dim=4, depth=8)
    loss = VAELoss(vae, beta=0.0)
    optim = torch.optim.Adam(vae.parameters(), lr=2e-3)
    for _ in range(60):
        out = loss(TensorDict(pixels=one, batch_size=[32]))
        optim.zero_grad()
        out["loss_vae"].backward()
        optim.step()
    assert latent_spread(vae, one).max() < 1e-5
    assert collapsed(vae, one, 0.05, float("inf"))  # by the spread alone it would count
    assert not collapsed(vae, one, 0.05, 0.1)  # its KL says the posterior is not the prior


def test_a_config_saved_before_collapse_kl_gets_the_default(frames):
    from omegaconf import OmegaConf

    from reverie.algos.rig import fit_vae_with

    algo = OmegaConf.create(
        {
            "vae_batch_size": 8,
            "collapse_threshold": 0.05,
            "collapse_check_every": 1,
            "collapse_action": "reinit",
            "collapse_beta_decay": 0.1,
        }
    )
    vae = VAE(size=48, latent_dim=4, depth=8)
    loss = VAELoss(vae, beta=0.5)
    optim = torch.optim.Adam(vae.parameters(), lr=1e-3)

    def images(n: int) -> TensorDict:
        return TensorDict(pixels=frames[:n], batch_size=[n])

    # without the default this raises ConfigAttributeError (rig_goal_space on an older run)
    out = fit_vae_with(algo, loss, optim, images, 2, beta=0.5, warmup=False)
    assert out["beta"] == pytest.approx(0.5 * 0.1 ** out["restarts"])


def test_goal_images_are_half_of_every_vae_batch_and_need_an_env_with_goals(frames):
    from omegaconf import open_dict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from reverie.algos.rig import draw_goal_images, vae_images
    from reverie.pipeline.cli import compose_run_config

    cfg = compose_run_config(["recipe=rig_reacher", "env.size=48"])
    goals = draw_goal_images(cfg, 6, seed=0)
    assert goals.shape == (6, 48, 48, 3) and goals.dtype == torch.uint8
    assert len({bytes(g.numpy()) for g in goals}) == 6  # a fresh goal per reset
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=8)
    rb.extend(TensorDict(pixels=frames[:100], batch_size=[100]))
    batch = vae_images(rb, goals)(9)["pixels"]
    from_goals = [any(torch.equal(p, g) for g in goals) for p in batch]
    assert from_goals == [True] * 4 + [False] * 5
    assert not any(any(torch.equal(p, g) for g in goals) for p in vae_images(rb)(9)["pixels"])
    with open_dict(cfg.env):
        cfg.env.goals = False
    with pytest.raises(ValueError, match="vae_goal_images=6 needs goal images.*env.goals=true"):
        draw_goal_images(cfg, 6, seed=0)
