"""Atomic checkpoints: written to a temporary file, flushed, then renamed over the last one.

Checkpoints hold tensors, numbers, strings and plain containers only, and they load with
``torch.load(weights_only=True)``: a run folder someone sent cannot run code on ``resume=`` or
in an evaluation, whatever its ``last.pt`` holds.
"""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["save_checkpoint", "load_checkpoint", "CHECKPOINT_NAME", "UnsafeCheckpointError"]

CHECKPOINT_NAME = "last.pt"


_PLAIN = (torch.Tensor, int, float, str, bytes, bool, type(None), torch.dtype, torch.device)


def _check_plain(value: Any, path: str) -> None:
    """Raise TypeError naming the first entry that a weights-only load would refuse."""
    if isinstance(value, dict):
        for key, item in value.items():
            _check_plain(item, f"{path}/{key}")
    elif isinstance(value, (list, tuple)):  # torch.Size is a tuple
        for i, item in enumerate(value):
            _check_plain(item, f"{path}/{i}")
    elif not isinstance(value, _PLAIN):
        raise TypeError(
            f"Checkpoint entry {path or '/'} is a {type(value).__module__}."
            f"{type(value).__qualname__}; checkpoints hold only tensors, numbers, strings, "
            "None and lists, tuples or dicts of them (convert it, e.g. a TensorDict with "
            "to_dict())."
        )


def save_checkpoint(state: dict[str, Any], run_dir: str | os.PathLike) -> Path:
    """Write ``state`` to ``run_dir/checkpoints/last.pt`` atomically.

    A crash at any moment leaves either the previous checkpoint or the new one, never a torn file.
    ``state`` must hold only what a weights-only load accepts (tensors, numbers, strings and
    plain containers); anything else is refused before the file is touched.
    """
    _check_plain(state, "")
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


class UnsafeCheckpointError(ValueError):
    """A checkpoint holds something other than tensors and plain data, so it is not loaded."""


def load_checkpoint(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Load the last checkpoint of ``run_dir`` without running any code it carries.

    Raises:
        FileNotFoundError: there is no checkpoint.
        UnsafeCheckpointError: the file holds objects other than tensors and plain data (a
            pickled payload, say); nothing in it was run.
    """
    path = Path(run_dir) / "checkpoints" / CHECKPOINT_NAME
    if not path.exists():
        raise FileNotFoundError(f"No checkpoint to resume from: {path} does not exist.")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # torch's safe unpickler refuses any global it does not allow, before calling it
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UnsafeCheckpointError(
            f"Refusing to load {path}: it holds objects other than tensors and plain data, "
            f"which could run code ({first}). Checkpoints written by reverie never do."
        ) from None
