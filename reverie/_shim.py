"""The one place that touches private TorchRL attributes, so a TorchRL upgrade breaks here only.

Pinned to torchrl 0.14.1.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey
from torchrl.data import ReplayBuffer

__all__ = [
    "buffer_state",
    "reopen_buffer",
    "storage_column",
    "complete_done",
    "zero_unfilled",
]


def buffer_state(rb: ReplayBuffer) -> dict[str, int]:
    """The small state that, with the memmap files on disk, restores ``rb``."""
    writer = rb._writer.state_dict()
    return {
        "len": len(rb),
        "cursor": int(writer["_cursor"]),
        "write_count": int(writer.get("_write_count", len(rb))),
    }


def reopen_buffer(rb: ReplayBuffer, folder: str | os.PathLike, state: dict[str, int]) -> None:
    """Point ``rb`` back at its memmap files in ``folder`` and restore its cursor and length.

    Transitions written after the checkpoint sit past the restored cursor; they are overwritten
    in place as collection resumes, so the buffer matches an uninterrupted run's layout.
    """
    if state["len"] == 0:
        return
    if not (Path(folder) / "meta.json").exists():
        raise FileNotFoundError(f"No replay buffer to resume in {folder}.")
    storage = rb._storage
    storage._storage = TensorDict.load_memmap(folder)
    storage.initialized = True
    storage._len = int(state["len"])
    rb._writer.load_state_dict({"_cursor": state["cursor"], "_write_count": state["write_count"]})


def zero_unfilled(rb: ReplayBuffer) -> None:
    """Zero the rows of ``rb``'s in-memory storage past its length.

    A lazy storage allocates all its rows with ``torch.empty`` at the first write, so until
    they are written they hold whatever the memory held, NaN included. A state dict of the
    buffer saves them too, and the checkpoint's non-finite guard would refuse it.
    """
    storage = rb.storage
    if not getattr(storage, "initialized", False):
        return
    n = len(storage)
    if n < storage.max_size:
        storage._storage[n:].zero_()


def storage_column(rb: ReplayBuffer, key: NestedKey) -> torch.Tensor:
    """One stored entry of every filled slot, without gathering the other entries (pixels)."""
    storage = rb.storage
    return storage._storage.get(key)[: len(storage)]


def complete_done(env, done_spec, next_tensordict: TensorDict) -> TensorDict:
    """Fill in the done keys an env's step left out, as ``TransformedEnv._step`` does."""
    return env._complete_done(done_spec, next_tensordict)
