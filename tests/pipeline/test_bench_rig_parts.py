"""benchmarks/rig_parts.py's paired timings, on real dm_control reacher frames."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf

from reverie.envs import make_env
from reverie.modules.vae import VAE
from reverie.transforms.latent import VAEEncode

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import rig_parts  # noqa: E402

ALGO = OmegaConf.create(
    {"beta": 0.05, "vae_isometry": 100.0, "vae_isometry_blur": 8.0, "vae_batch_size": 8,
     "vae_steps": 5, "vae_every": 100, "utd": 1.0, "goal_skew": -1.0,
     "goal_skew_neighbours": 5}
)  # fmt: skip


def _replay(vae: VAE):
    """Three 20-step reacher episodes stored as a RIG run stores them, one goal per episode."""
    env = make_env("dmc", domain="reacher", task="easy", size=48, seed=0)
    torch.manual_seed(0)
    parts = []
    for episode in range(3):
        ro = env.rollout(20, break_when_any_done=False)
        ro["collector", "traj_ids"] = torch.full((20,), episode)
        ro["goal", "latent"] = vae.sample_prior(1).expand(20, -1)
        ro["next", "goal", "latent"] = ro["goal", "latent"]
        parts.append(ro)
    env.close()
    replay = torch.cat(parts)
    encode = VAEEncode(vae, in_keys=["pixels"], version_key=rig_parts.LATENT_VERSION)
    encode(replay)
    encode(replay["next"])
    replay["index"] = torch.arange(len(replay))
    return replay


def test_the_memo_decodes_no_rollout_goal_once_filled_and_per_row_decodes_each():
    vae = VAE(size=48, latent_dim=4, depth=8)
    replay = _replay(vae)
    with torch.no_grad():
        out = rig_parts.pixel_mse_relabel(vae, replay, ALGO, rounds=1, batches=2)
    assert out["episode_goals"] == 3
    assert out["decodings_per_batch"]["memo"] == 0
    # half of each 128-row batch are rollout goals, each decoded in the old way
    assert 40 < out["decodings_per_batch"]["per_row"] < 90
    assert out["memo_amortised_ms"] >= out["memo_ms"] > 0


def test_the_vae_step_and_the_skew_refit_are_timed_on_the_stored_frames():
    vae = VAE(size=48, latent_dim=4, depth=8)
    replay = _replay(vae)
    step = rig_parts.vae_steps(vae, replay, ALGO, rounds=1, steps=2)
    assert step["isometry"] == 100.0 and step["plain_ms"] > 0 and step["isometry_ms"] > 0
    refit = rig_parts.skew_refit(vae, replay, ALGO, rounds=1, vae_step_ms=step["isometry_ms"])
    assert refit["rows"] == 60 and refit["refit_s"] > 0 and 0.5 < refit["dimension"] < 4
