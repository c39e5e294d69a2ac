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


#: group YAMLs that are their schema's one home: their values must be the schema's defaults.
#: (Other env and logger YAMLs are variants of a shared schema, such as soccer_shoot_wide of
#: soccer_schema, and differ from it on purpose.)
SCHEMA_HOMES = [
    "algo/bc",
    "algo/dqn",
    "algo/dreamer",
    "algo/qlearn",
    "algo/rig",
    "buffer/default",
    "collector/default",
    "env/crafter",
    "logger/csv",
]


@pytest.mark.parametrize("home", SCHEMA_HOMES)
def test_a_schema_and_its_yaml_give_the_same_defaults(home):
    from importlib import resources

    from reverie.pipeline.config import register_schemas

    group, name = home.split("/")
    path = resources.files("reverie.recipes") / group / f"{name}.yaml"
    yaml = OmegaConf.load(str(path))
    schema = next(d for d in yaml.defaults if isinstance(d, str) and d.endswith("_schema"))
    node = register_schemas().load(f"{group}/{schema}.yaml").node
    defaults = OmegaConf.to_container(node, enum_to_str=True)
    values = {k: v for k, v in OmegaConf.to_container(yaml).items() if k != "defaults"}
    differ = {k: (defaults.get(k, "<not in the schema>"), v) for k, v in values.items()}
    differ = {k: pair for k, pair in differ.items() if pair[0] != pair[1]}
    assert not differ, f"{home}: schema default vs YAML value: {differ}"
    # and the YAML sets every key the schema has: one place to read the defaults
    assert set(defaults) <= set(values) | {"name"}, sorted(set(defaults) - set(values))


@pytest.mark.parametrize(
    "schema, values, key",
    [
        ("RIGConfig", {"vae_blur": -1.0}, "vae_blur"),
        ("RIGConfig", {"utd": 0.0}, "utd"),
        ("DreamerConfig", {"disc_head": "per_action"}, "disc_head"),
        ("DreamerConfig", {"expert_share": 1.0}, "expert_share"),
        ("QLearnConfig", {"lem_start": 0.5, "lem_end": 0.2}, "lem_start"),
        ("QLearnConfig", {"n_steps": 0}, "n_steps"),
        (
            "QLearnConfig",
            {"coordination": "sum", "state_transforms": [{"_target_": "x.T"}]},
            "grid",
        ),
        ("DQNConfig", {"tau": 0.0}, "tau"),
        ("DQNConfig", {"eps_end": 1.5}, "eps_end"),
        ("BCConfig", {"optim": {"lr": 0.0}}, "optim.lr"),
        ("DreamerConfig", {"head_lr": 0.0}, "head_lr"),
        ("BCConfig", {"demo_length": 0}, "demo_length"),
    ],
)
def test_a_schema_built_in_python_checks_itself(schema, values, key):
    from reverie.pipeline import config

    cls = getattr(config, schema)
    cls()  # the defaults pass
    with pytest.raises(ValueError, match=key):
        # a node's values as its own dataclass, as Python code would pass them (its own check)
        cls(**{k: config.OptimConfig(**v) if k == "optim" else v for k, v in values.items()})


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        (["recipe=dqn_crafter_cpu", "algo.tau=2.0"], "algo.tau must be in (0, 1], got 2.0"),
        (["recipe=bc_wood", "algo.optim.lr=-1.0"], "algo.optim.lr must be > 0, got -1.0"),
    ],
)
def test_dqn_and_bc_schema_checks_also_guard_the_cli(overrides, says):
    from reverie.pipeline.cli import compose_run_config, validate

    with pytest.raises(ValueError) as err:
        validate(compose_run_config(overrides))
    assert says in str(err.value)
