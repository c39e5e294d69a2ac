from __future__ import annotations

import subprocess
import sys

import pytest
from hydra import compose, initialize_config_module
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from reverie.pipeline.cli import _register, list_recipes, validate


def _compose(*overrides: str):
    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        return compose("config", overrides=list(overrides))


def test_recipe_overrides_groups_and_keys():
    cfg = _compose("recipe=dqn_crafter_cpu")
    assert cfg.env.name == "crafter"
    assert cfg.env.length == 1000
    assert cfg.total_frames == 100000
    validate(cfg)


def test_command_line_beats_recipe():
    cfg = _compose("recipe=dqn_crafter_cpu", "total_frames=500", "env.size=32")
    assert cfg.total_frames == 500 and cfg.env.size == 32


@pytest.mark.parametrize(
    "override, key",
    [
        ("env.sise=3", "env.sise"),
        ("env.size=big", "env.size"),
        ("totl_frames=3", "totl_frames"),
        ("algo.gamma=high", "algo.gamma"),
        ("logger.backend=mlflow", "logger.backend"),
        ("collector.workers=1.5", "collector.workers"),
    ],
)
def test_bad_key_or_type_names_the_key(override, key):
    with pytest.raises(ConfigCompositionException) as err:
        _compose("recipe=dqn_crafter_cpu", override)
    text = str(err.value) + str(err.value.__cause__)
    assert key in text


def test_unknown_recipe_fails():
    with pytest.raises(Exception) as err:
        _compose("recipe=not_a_recipe")
    assert "not_a_recipe" in str(err.value)


@pytest.mark.parametrize(
    "override, key",
    [
        ("total_frames=0", "total_frames"),
        ("collector.frames_per_batch=-1", "collector.frames_per_batch"),
        ("eval_every=-5", "eval_every"),
        ("resume=/nonexistent/run", "resume"),
        ("env.reward=wood", "env.reward='wood'.*collect_wood"),
    ],
)
def test_validate_names_the_key(override, key):
    cfg = _compose("recipe=dqn_crafter_cpu", override)
    with pytest.raises(ValueError, match=key):
        validate(cfg)


def test_every_recipe_composes_and_validates():
    recipes = list_recipes()
    assert "dqn_crafter" in recipes and "dqn_crafter_cpu" in recipes
    for name, text in recipes.items():
        assert text, f"recipe {name} has no description line"
        cfg = _compose(f"recipe={name}")
        validate(cfg)
        OmegaConf.to_container(cfg, resolve=True)


def test_cli_rejects_bad_key_before_work(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "reverie.pipeline.cli",
            "train",
            "recipe=dqn_crafter_cpu",
            "env.size=huge",
            f"run_dir={tmp_path / 'run'}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode != 0
    assert "env.size" in out.stderr + out.stdout
    assert not (tmp_path / "run" / "buffer").exists()


def test_cli_lists_recipes_and_user_config_dir(tmp_path):
    (tmp_path / "recipe").mkdir()
    (tmp_path / "recipe" / "my_recipe.yaml").write_text(
        "# @package _global_\n# my own recipe\ntotal_frames: 200\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "reverie.pipeline.cli", "recipes", "--config-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0
    assert "dqn_crafter_cpu" in out.stdout
    assert "my_recipe" in out.stdout and "my own recipe" in out.stdout
