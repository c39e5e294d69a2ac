"""The RIG family's config keys: updates per env step and the VAE collapse guard."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_module
from hydra.errors import ConfigCompositionException

from reverie.algos.rig import build_vae, build_vae_loss
from reverie.pipeline.cli import _register, validate

RIG_FAMILY = [
    "rig_reacher", "her_reacher", "rig_pixel_mse", "oracle_reacher", "rig_pusher",
    "rig_reacher_skew",
]  # fmt: skip


def _compose(*overrides: str):
    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize("recipe", RIG_FAMILY)
def test_the_rig_family_trains_at_least_one_update_per_env_step(recipe):
    cfg = _compose(f"recipe={recipe}")
    assert cfg.algo.utd >= 1
    validate(cfg)


def test_the_skew_recipe_is_the_setting_measured_in_benchmarks():
    # rig_reacher_isometry.json's rig_isometry_8d_skew_goals
    algo = _compose("recipe=rig_reacher_skew").algo
    assert (algo.latent_dim, algo.beta, algo.vae_isometry, algo.vae_isometry_blur) == (
        8, 0.05, 100.0, 8.0
    )  # fmt: skip
    assert algo.train_goals == "skew" and algo.goal_skew == -1.0
    assert list(algo.relabel) == [0.5, 0.5, 0.0, 0.0] and algo.latent_cache != "off"


def test_utd_takes_fractions_and_rlkit_s_four():
    assert _compose("recipe=rig_reacher", "algo.utd=0.2").algo.utd == 0.2
    validate(_compose("recipe=rig_reacher", "algo.utd=4"))


@pytest.mark.parametrize("value", ["0", "-1", "0.0"])
def test_a_non_positive_utd_is_rejected_naming_the_value(value):
    cfg = _compose("recipe=rig_reacher", f"algo.utd={value}")
    with pytest.raises(ValueError, match=rf"algo\.utd .* got {float(value):g}"):
        validate(cfg)


def test_a_non_numeric_utd_fails_at_composition():
    with pytest.raises(ConfigCompositionException) as err:
        _compose("recipe=rig_reacher", "algo.utd=many")
    assert "utd" in str(err.value) + str(err.value.__cause__)


@pytest.mark.parametrize(
    "override, key",
    [
        ("algo.collapse_beta_decay=0", "collapse_beta_decay"),
        ("algo.collapse_beta_decay=1.5", "collapse_beta_decay"),
        ("algo.collapse_check_every=0", "collapse_check_every"),
        ("algo.collapse_threshold=-0.1", "collapse_threshold"),
        ("algo.collapse_kl=-0.1", "collapse_kl"),
        ("algo.free_bits=-1", "free_bits"),
        ("algo.vae_blur=-0.5", "vae_blur"),
        ("algo.vae_goal_images=-1", "vae_goal_images"),
        ("algo.vae_isometry=-1", "vae_isometry"),
        ("algo.vae_isometry_blur=-2", "vae_isometry_blur"),
        ("algo.goal_skew=0.5", "goal_skew"),
        ("algo.goal_skew_neighbours=1", "goal_skew_neighbours"),
    ],
)
def test_bad_guard_settings_name_the_key(override, key):
    with pytest.raises(ValueError, match=key):
        validate(_compose("recipe=rig_reacher", override))


def test_unknown_cache_mode_fails_at_composition():
    with pytest.raises(ConfigCompositionException):
        _compose("recipe=rig_reacher", "algo.latent_cache=sometimes")


def test_the_isometry_keys_reach_the_vae_loss():
    cfg = _compose("recipe=rig_reacher", "algo.vae_isometry=100", "algo.vae_isometry_blur=5")
    validate(cfg)
    loss = build_vae_loss(cfg.algo, build_vae(cfg))
    assert (loss.isometry, loss.isometry_blur.sigma) == (100.0, 5.0)
    assert build_vae_loss(_compose("recipe=rig_reacher").algo, build_vae(cfg)).isometry == 0.0


def test_a_run_saved_before_the_isometry_keys_takes_the_schema_blur():
    from omegaconf import OmegaConf

    cfg = _compose("recipe=rig_reacher")
    old = OmegaConf.to_container(cfg, resolve=True)
    del old["algo"]["vae_isometry"], old["algo"]["vae_isometry_blur"]
    old = OmegaConf.create(old)
    assert build_vae_loss(old.algo, build_vae(cfg)).isometry == 0.0
    old.algo.vae_isometry = 10.0  # as rig_goal_space.py's settings add it
    assert build_vae_loss(old.algo, build_vae(cfg)).isometry_blur.sigma == 8.0


def test_train_goals_takes_prior_replay_or_skew_only():
    assert _compose("recipe=rig_reacher").algo.train_goals == "prior"
    validate(_compose("recipe=rig_reacher", "algo.train_goals=replay"))
    validate(_compose("recipe=rig_reacher", "algo.train_goals=skew", "algo.goal_skew=-0.5"))
    with pytest.raises(ConfigCompositionException):
        _compose("recipe=rig_reacher", "algo.train_goals=somewhere")


def test_skewed_goals_without_the_latent_cache_say_what_they_need():
    cfg = _compose("recipe=rig_reacher", "algo.train_goals=skew", "algo.latent_cache=off")
    with pytest.raises(ValueError, match="latent_cache bulk or lazy"):
        validate(cfg)
