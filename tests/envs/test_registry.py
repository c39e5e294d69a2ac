from __future__ import annotations

import os
import subprocess
import sys

import pytest

from reverie.envs import ENVS, env_kwargs, make_env


def test_unknown_env_lists_allowed():
    with pytest.raises(ValueError) as err:
        make_env("atari")
    msg = str(err.value)
    assert "'atari'" in msg
    for name in ENVS:
        assert name in msg


def test_unknown_keyword_lists_allowed():
    with pytest.raises(TypeError) as err:
        make_env("crafter", sise=64)
    msg = str(err.value)
    assert "'sise'" in msg
    assert "size" in msg and "length" in msg


def test_every_env_accepts_seed_and_size():
    for name in ENVS:
        kwargs = env_kwargs(name)
        assert "seed" in kwargs, name
        assert "size" in kwargs, name


def test_import_sets_mujoco_gl_only_when_unset():
    code = "import os, reverie; print(os.environ['MUJOCO_GL'])"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "egl"
    env["MUJOCO_GL"] = "osmesa"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "osmesa"
