from __future__ import annotations

import os

# Tests never talk to a wandb server and never depend on the developer's own wandb settings.
os.environ["WANDB_MODE"] = "offline"
os.environ.setdefault("MUJOCO_GL", "egl")
