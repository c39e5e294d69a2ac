"""Atomic checkpoints: written to a temporary file, flushed, then renamed over the last one.

Checkpoints hold tensors, numbers, strings and plain containers only, and they load with
``torch.load(weights_only=True)``: a run folder someone sent cannot run code on ``resume=`` or
in an evaluation, whatever its ``last.pt`` holds.
"""

from __future__ import annotations

import os
import pickle
import re
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "save_checkpoint",
    "load_checkpoint",
    "has_checkpoint",
    "CHECKPOINT_NAME",
    "PREVIOUS_NAME",
    "UnsafeCheckpointError",
    "NonFiniteLossError",
]

CHECKPOINT_NAME = "last.pt"
PREVIOUS_NAME = "previous.pt"  # the checkpoint before last.pt, kept to fall back on


class NonFiniteLossError(FloatingPointError):
    """A loss or a weight became NaN or infinite: the run stops, and no checkpoint takes it."""


_PLAIN = (torch.Tensor, int, float, str, bytes, bool, type(None), torch.dtype, torch.device)


def _check_plain(value: Any, path: str) -> None:
    """Raise TypeError naming the first entry that a weights-only load would refuse."""
    if isinstance(value, dict):
        for key, item in value.items():
            _check_plain(item, f"{path}/{key}")
    elif isinstance(value, (list, tuple)):  # torch.Size is a tuple
        for i, item in enumerate(value):
            _check_plain(item, f"{path}/{i}")
    elif isinstance(value, torch.Tensor):
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise NonFiniteLossError(
                f"Checkpoint entry {path} holds NaN or inf: it is not written, and the previous "
                "checkpoint is kept as it was."
            )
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
    The one it replaces is kept as ``previous.pt``, for :func:`load_checkpoint` to fall back on
    when ``last.pt`` is damaged later (a disk fault, a broken copy).
    ``state`` must hold only what a weights-only load accepts (tensors, numbers, strings and
    plain containers), and finite floating-point tensors; anything else is refused
    (``TypeError``, :class:`NonFiniteLossError`) before a file is touched.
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
        if target.exists():  # a crash between the two renames leaves previous.pt to load
            os.replace(target, folder / PREVIOUS_NAME)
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


def has_checkpoint(run_dir: str | os.PathLike) -> bool:
    """Whether ``run_dir`` holds a checkpoint to resume from (``last.pt`` or ``previous.pt``)."""
    folder = Path(run_dir) / "checkpoints"
    return (folder / CHECKPOINT_NAME).exists() or (folder / PREVIOUS_NAME).exists()


def _load(path: Path) -> dict[str, Any]:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # torch's safe unpickler refuses any global it does not allow before calling it; other
        # refusals (an unknown opcode) mean bytes that are no checkpoint: damage, not a payload
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(err))
        if found is None:
            raise
        raise UnsafeCheckpointError(
            f"Refusing to load {path}: it holds {found.group(1)}, not only tensors and plain "
            "data, and loading it could run code. Checkpoints written by reverie never do."
        ) from None


def _why(err: Exception) -> str:
    """One line on why a checkpoint file could not be read."""
    if isinstance(err, pickle.UnpicklingError):
        return "its bytes are not a checkpoint"
    if isinstance(err, EOFError):
        return "it is empty or cut short"
    lines = str(err).strip().splitlines()
    return f"{type(err).__name__}: {lines[0][:160]}" if lines else type(err).__name__


def load_checkpoint(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Load the last checkpoint of ``run_dir`` without running any code it carries.

    A ``last.pt`` that is missing or cannot be read (truncated, corrupt) falls back to
    ``previous.pt``, with a warning that names the frames it holds: what came after them is lost.
    A checkpoint that carries code is refused outright, never passed over.

    Raises:
        FileNotFoundError: there is no checkpoint.
        UnsafeCheckpointError: the file holds objects other than tensors and plain data (a
            pickled payload, say); nothing in it was run.
        ValueError: both checkpoints are damaged.
    """
    folder = Path(run_dir) / "checkpoints"
    path, previous = folder / CHECKPOINT_NAME, folder / PREVIOUS_NAME
    if not path.exists() and not previous.exists():
        raise FileNotFoundError(f"No checkpoint to resume from: {path} does not exist.")
    problem = f"{path} is missing"
    if path.exists():
        try:
            return _load(path)
        except UnsafeCheckpointError:
            raise
        except (RuntimeError, EOFError, OSError, pickle.PickleError) as err:
            problem = f"{path} cannot be read ({_why(err)})"
            if not previous.exists():
                raise ValueError(
                    f"{problem}, and there is no {PREVIOUS_NAME} to fall back on."
                ) from None
    try:
        state = _load(previous)
    except UnsafeCheckpointError:
        raise
    except (RuntimeError, EOFError, OSError, pickle.PickleError) as err:
        raise ValueError(
            f"{problem}, and {previous} cannot be read either ({_why(err)})."
        ) from None
    warnings.warn(
        f"{problem}; loaded {previous} instead, at {state.get('frames', '?')} frames: "
        "the frames after it are lost and will be collected again.",
        stacklevel=2,
    )
    return state
