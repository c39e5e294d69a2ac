from __future__ import annotations

import os

# Tests never talk to a wandb server and never depend on the developer's own wandb settings.
os.environ["WANDB_MODE"] = "offline"
os.environ.setdefault("MUJOCO_GL", "egl")

import sys  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _absl_writes_to_the_real_stderr():
    """Point absl's log handler (dm_control brings it) at the process's own stderr.

    It keeps the ``sys.stderr`` of the moment it was made: under pytest, a capture stream. When
    an in-process ``reverie train`` lets Hydra set logging up, every old handler is shut down,
    and absl's closes its stream unless it is the current ``sys.stderr``: with ``capsys``
    active that is pytest's own capture file, and pytest then fails on it.
    """
    yield
    absl = sys.modules.get("absl.logging")
    if absl is not None:
        absl.get_absl_handler().python_handler.stream = sys.__stderr__
