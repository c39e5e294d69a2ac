"""The package faces: every exported name resolves, and importing a face loads no simulator."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

FACES = ["reverie.transforms", "reverie.losses", "reverie.modules", "reverie.envs"]


@pytest.mark.parametrize("face", FACES)
def test_every_exported_name_is_its_submodule_object_with_a_docstring(face):
    package = importlib.import_module(face)
    assert package.__all__ and len(set(package.__all__)) == len(package.__all__)
    for name in package.__all__:
        value = getattr(package, name)
        if callable(value):
            assert value.__doc__, f"{face}.{name} has no docstring"
            home = importlib.import_module(value.__module__)
            assert getattr(home, name) is value
    assert set(package.__all__) <= set(dir(package))
    with pytest.raises(AttributeError, match="no attribute 'NoSuchThing'"):
        package.NoSuchThing  # noqa: B018


def test_importing_the_faces_loads_no_simulator():
    """The faces import nothing until a name is used. Using one loads torchrl.envs, which
    itself imports MuJoCo (torchrl 0.14's own MuJoCo envs), but no dm_control and no Crafter."""
    code = (
        "import sys\n"
        "sims = ('mujoco', 'dm_control', 'crafter')\n"
        "import reverie.transforms, reverie.losses, reverie.modules\n"
        "print([m for m in sims if m in sys.modules])\n"
        "from reverie.transforms import VAEEncode, GoalRelabel, LatentDistanceReward\n"
        "from reverie.transforms import DiscriminatorReward\n"
        "from reverie.losses import VAELoss, DiscriminatorLoss\n"
        "from reverie.modules import VAE, Discriminator\n"
        "print([m for m in sims[1:] if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-2:] == ["[]", "[]"]
