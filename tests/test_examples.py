"""The examples run, at their smallest, and import only from the package faces."""

from __future__ import annotations

import ast
import importlib.util
import math
from pathlib import Path

import pytest
import torch

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
FACES = {"reverie.envs", "reverie.transforms", "reverie.modules", "reverie.losses"}
# the examples of issue 16's item 5, one per family; others may be added beside them
FAMILY_EXAMPLES = ["ail_reward", "visual_qlearning"]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def keep_threads():
    """The examples set torch's threads; give the suite its own back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def _reverie_modules(path: Path) -> list[str]:
    """The reverie modules a file imports from; ``from reverie import envs`` is reverie.envs."""
    modules = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            modules += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            if node.module == "reverie":
                modules += [f"reverie.{alias.name}" for alias in node.names]
            else:
                modules.append(node.module)
    return [m for m in modules if m == "reverie" or m.startswith("reverie.")]


@pytest.mark.parametrize("name", sorted(p.stem for p in EXAMPLES.glob("*.py")))
def test_examples_import_only_the_package_faces(name):
    modules = _reverie_modules(EXAMPLES / f"{name}.py")
    assert modules, f"{name} imports nothing from reverie"
    assert set(modules) <= FACES, f"{name} imports {sorted(set(modules) - FACES)}"


def test_the_face_check_catches_deeper_imports(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text(
        "import torch\n"
        "from reverie import envs\n"
        "from reverie.algos.dreamer import build_dreamer\n"
        "import reverie.envs.crafter\n"
        "def f():\n"
        "    from reverie.modules.world_model import RSSM\n"
    )
    modules = _reverie_modules(bad)
    assert modules == [
        "reverie.envs",
        "reverie.algos.dreamer",
        "reverie.envs.crafter",
        "reverie.modules.world_model",
    ]
    assert set(modules) - FACES == set(modules[1:])


def test_every_family_example_exists():
    for name in FAMILY_EXAMPLES:
        assert (EXAMPLES / f"{name}.py").is_file(), name
        assert callable(_load(name).main)


def test_ail_reward_example_moves_the_reward_apart(keep_threads):
    steps, horizon = 30, 3
    out = _load("ail_reward").main(steps=steps, disc_steps=12, horizon=horizon)
    numbers = [v for v in out.values() if isinstance(v, float)]
    assert numbers and all(math.isfinite(v) for v in numbers)
    # the trained discriminator pays the expert's states more, the random policy's less
    assert out["expert_probability"] > 0.5 > out["policy_probability"]
    assert out["expert_reward_after"] > out["expert_reward_before"]
    assert out["random_reward_after"] < out["random_reward_before"]
    assert out["expert_reward_after"] > out["random_reward_after"]
    # imagination from every posterior state of the (2, steps) batch
    assert out["imagined_shape"] == (2 * steps, horizon + 1)
    assert out["imagined_reward_after"] != out["imagined_reward_before"]
    assert out["expert_posterior_reward"] > out["imagined_reward_after"]
    assert out["loss_value"] > 0


def test_visual_qlearning_example_learns_from_goals(keep_threads):
    out = _load("visual_qlearning").main(episodes=6, block=3, time_limit=100)
    assert len(out["success"]) == len(out["missions"]) == 2
    assert all(0.0 <= rate <= 1.0 for rate in out["success"])
    assert out["missions"] == sorted(out["missions"])  # missions only get harder
    # rewards come only from goals: a goal was scored, and its value spread into the table
    q = out["q_table"]
    assert sum(out["success"]) > 0 and q.max() > 0 and torch.isfinite(q).all()
    assert q.shape[-1] == 9 and (q > 0).sum() > 1
    assert out["primitives"] >= out["actions"] > 0 and out["states_visited"] > 1


def test_rig_transforms_example_takes_its_steps(capsys, keep_threads):
    torch.set_num_threads(1)  # the example leaves torch's threads as they are
    _load("rig_transforms").main(frames=100)  # one collector batch, one VAE and TD3 step
    lines = [line.split() for line in capsys.readouterr().out.splitlines()]
    rows = [line for line in lines if line[:1] == ["frames"]]
    assert len(rows) == 1 and rows[0][1] == "100"
    figures = {rows[0][i]: float(rows[0][i + 1]) for i in (2, 4, 6)}  # vae, q, reward
    assert set(figures) == {"vae", "q", "reward"}
    assert all(math.isfinite(v) for v in figures.values()) and figures["reward"] <= 0
