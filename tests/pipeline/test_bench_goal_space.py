"""The goal-space probe of benchmarks/rig_diagnose.py and rig_goal_space.py's settings."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import rig_diagnose  # noqa: E402
import rig_goal_space  # noqa: E402


def test_a_code_that_is_the_goal_orders_frames_perfectly_and_noise_does_not():
    g = torch.rand(600, 2, generator=torch.Generator().manual_seed(0))
    exact = rig_diagnose.probe_codes(2 * g, g, threshold=0.05, goals=50)
    assert exact["rank_correlation_median"] == pytest.approx(1.0)
    assert exact["close_preferred_median"] == pytest.approx(1.0)
    assert min(exact["knn_r2"]) > 0.95 and exact["nearest_latent_goal_error_m"] < 0.05
    noise = torch.rand(600, 2, generator=torch.Generator().manual_seed(1))
    blind = rig_diagnose.probe_codes(noise, g, threshold=0.05, goals=50)
    assert abs(blind["rank_correlation_median"]) < 0.2
    assert 0.3 < blind["close_preferred_median"] < 0.7
    assert max(blind["knn_r2"]) < 0.2 and blind["nearest_latent_goal_error_m"] > 0.2


def test_jitter_near_the_goal_keeps_the_global_order_and_loses_the_local_one():
    g = torch.rand(1500, 2, generator=torch.Generator().manual_seed(0))
    exact = rig_diagnose.probe_codes(2 * g, g, threshold=0.05, goals=100)
    assert exact["local_rank_correlation_median"] == pytest.approx(1.0)
    assert exact["near_preferred_median"] == pytest.approx(1.0)
    jitter = 0.05 * torch.randn(1500, 2, generator=torch.Generator().manual_seed(2))
    blurred = rig_diagnose.probe_codes(2 * g + jitter, g, threshold=0.05, goals=100)
    assert blurred["rank_correlation_median"] > 0.95  # far apart, still in order
    assert blurred["local_rank_correlation_median"] < 0.7
    assert blurred["near_preferred_median"] < 0.95
    assert blurred["near_preferred_goals"] > 50


def test_settings_parse_to_numbers_and_bad_items_name_themselves():
    setting = rig_goal_space.parse_setting("latent_dim=8 beta=0.05 collapse_action=warmup")
    assert setting == {"latent_dim": 8, "beta": 0.05, "collapse_action": "warmup"}
    with pytest.raises(ValueError, match="'beta'"):
        rig_goal_space.parse_setting("latent_dim=8 beta")


def test_a_fresh_vae_takes_keys_an_older_run_lacks_but_not_unknown_ones():
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from reverie.pipeline.cli import _register

    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        cfg = compose("config", overrides=["recipe=rig_reacher", "algo.vae_depth=8"])
    old = OmegaConf.to_container(cfg, resolve=True)
    del old["algo"]["collapse_kl"]  # as a run saved before the key existed
    old = OmegaConf.create(old)
    size = cfg.env.size
    replay = TensorDict(
        pixels=torch.randint(0, 255, (16, size, size, 3), dtype=torch.uint8), batch_size=[16]
    )
    _, info = rig_goal_space.train_setting(old, replay, {"collapse_kl": 0.1}, 2, 0)
    assert info["restarts"] == 0 and info["beta_end"] == old.algo.beta
    with pytest.raises(KeyError, match="unknown algo key 'nonsense'"):
        rig_goal_space.train_setting(old, replay, {"nonsense": 1}, 2, 0)


def test_blurred_pixels_probe_reads_the_stored_frames():
    from reverie.envs import make_env

    env = make_env("dmc", domain="reacher", task="easy", size=48, seed=0, goals=True)
    torch.manual_seed(0)
    ro = env.rollout(300, break_when_any_done=False)
    env.close()
    replay = ro["next"].select("pixels", "achieved_goal")
    sharp = rig_goal_space.blurred_pixels_probe(replay, 0.0, 0, 0.05)
    raw = rig_diagnose.goal_space_probe(None, replay, 0, 0.05)  # the same rows, unblurred
    assert sharp["rank_correlation_median"] == pytest.approx(raw["rank_correlation_median"])
    assert sharp["knn_r2"] == pytest.approx(raw["knn_r2"])
    # blurred, the distance keeps growing with the arm's move: it orders the frames better
    blurred = rig_goal_space.blurred_pixels_probe(replay, 8.0, 0, 0.05)
    assert blurred["rank_correlation_median"] > sharp["rank_correlation_median"]


def test_pose_local_order_tells_a_pose_code_from_a_fingertip_code():
    # a 2-link arm: the pose code orders nearby poses; the fingertip alone cannot tell the two
    # elbow branches apart, so near a goal it mixes poses
    q = (torch.rand(1500, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1) * 3.0
    pose = torch.cat([q.cos(), q.sin()], -1)
    tip = torch.stack(
        [q[:, 0].cos() + q.sum(-1).cos(), q[:, 0].sin() + q.sum(-1).sin()], -1
    )  # fmt: skip
    by_pose = rig_diagnose.pose_local_order(pose, q, goals=100)
    by_tip = rig_diagnose.pose_local_order(tip, q, goals=100)
    assert by_pose["goals"] > 50 and by_pose["near_preferred_median"] == pytest.approx(1.0)
    assert by_pose["rank_correlation_median"] > 0.9
    profile = list(by_pose["distance_by_pose_error_over_far"].values())
    assert profile == sorted(profile) and profile[0] < 0.1 and profile[-1] == 1.0
    assert by_tip["rank_correlation_median"] < by_pose["rank_correlation_median"]
    noise = torch.randn(1500, 4, generator=torch.Generator().manual_seed(1))
    blind = rig_diagnose.pose_local_order(noise, q, goals=100)
    assert abs(blind["rank_correlation_median"]) < 0.2


def test_prior_goals_nearest_finds_the_frames_the_prior_lands_on():
    gen = torch.Generator().manual_seed(0)
    near_origin = 0.1 * torch.randn(300, 8, generator=gen)
    far = 6.0 + torch.randn(300, 8, generator=gen)
    z = torch.cat([near_origin, far])
    folded_near = torch.cat([torch.full((300,), 3.0), torch.full((300,), 1.0)])
    out = rig_diagnose.prior_goals_nearest(z, folded_near, seed=0)
    assert out["stored_frames_folded_share"] == 0.5
    assert out["nearest_frames_folded_share"] > 0.95
    assert out["prior_to_nearest_frame_median"] > out["frame_to_nearest_frame_median"]
    flipped = rig_diagnose.prior_goals_nearest(z, folded_near.flip(0), seed=0)
    assert flipped["nearest_frames_folded_share"] < 0.05


def test_skewed_replay_goals_cover_the_poses_more_evenly_than_the_frames_do():
    gen = torch.Generator().manual_seed(0)
    n = 3000
    shoulder = torch.rand(n, generator=gen) * 6.28 - 3.14
    # two thirds of the frames fold the wrist near its limit, as a stuck explorer's would
    folded = torch.rand(n, generator=gen) < 2 / 3
    wrist = torch.where(folded, 2.65 + 0.1 * torch.rand(n, generator=gen),
                        torch.rand(n, generator=gen) * 5.2 - 2.6)  # fmt: skip
    q = torch.stack([shoulder, wrist], -1)
    z = torch.stack([shoulder.cos(), shoulder.sin(), wrist / 2], -1)  # a code that shows both
    out = rig_diagnose.replay_goal_coverage(z, q, alpha=-1.0)
    assert 1.5 < out["latent_intrinsic_dimension"] < 2.6
    assert out["uniform"]["folded_share"] == pytest.approx(float(folded.float().mean()), abs=0.02)
    assert out["skewed"]["folded_share"] < 0.5 * out["uniform"]["folded_share"]
    assert out["skewed"]["tv_to_uniform_poses"] < 0.6 * out["uniform"]["tv_to_uniform_poses"]
