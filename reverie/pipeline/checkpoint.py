"""Atomic checkpoints: written to a temporary file, flushed, then renamed over the last one."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["save_checkpoint", "load_checkpoint", "CHECKPOINT_NAME"]

CHECKPOINT_NAME = "last.pt"


def save_checkpoint(state: dict[str, Any], run_dir: str | os.PathLike) -> Path:
    """Write ``state`` to ``run_dir/checkpoints/last.pt`` atomically.

    A crash at any moment leaves either the previous checkpoint or the new one, never a torn file.
    """
    folder = Path(run_dir) / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / CHECKPOINT_NAME
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".last-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return target


def load_checkpoint(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Load the last checkpoint of ``run_dir``; a clear error when there is none."""
    path = Path(run_dir) / "checkpoints" / CHECKPOINT_NAME
    if not path.exists():
        raise FileNotFoundError(f"No checkpoint to resume from: {path} does not exist.")
    return torch.load(path, map_location="cpu", weights_only=False)
