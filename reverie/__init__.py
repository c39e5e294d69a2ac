"""Reverie: reinforcement learning from pixels on TorchRL.

Importing reverie sets ``MUJOCO_GL=egl`` when the variable is unset, because MuJoCo's default
(GLFW) needs a display and headless machines have none. Set ``MUJOCO_GL`` yourself before the
import (for example to ``osmesa`` or ``glfw``) to choose another backend.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
