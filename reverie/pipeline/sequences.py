"""Sampling contiguous sequences from a replay buffer, as world models train on them."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

__all__ = ["SequenceSampler"]


class SequenceSampler(Sampler):
    """Draw chunks of ``length`` consecutive rows, uniformly over the stored data.

    As in DreamerV3's replay, a chunk may run across an episode boundary: the ``is_init`` flag
    of the new episode's first row tells the model to restart there. A chunk never runs
    across the write cursor, where the newest row meets the oldest once the buffer is full.
    The batch size must be a multiple of ``length``; reshape the flat sample to
    ``(batch_size // length, length)``.

    A batch of ``streams`` envs is stored time-major (step ``t`` of every env, then step
    ``t + 1``): a chunk then takes every ``streams``-th row, so it follows one env.

    Args:
        length: rows per chunk.
        streams: envs whose steps are interleaved in the storage; the storage's capacity and
            every write must be multiples of it.

    Example:
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(1000), sampler=SequenceSampler(64),
        ...                   batch_size=16 * 64)
        >>> rb.extend(data)
        >>> chunks = rb.sample().reshape(16, 64)
    """

    def __init__(self, length: int, *, streams: int = 1):
        super().__init__()
        if length < 1 or streams < 1:
            raise ValueError(f"length and streams must be >= 1, got {length} and {streams}.")
        self.length, self.streams = int(length), int(streams)
        self._cursor = 0

    def extend(self, index: torch.Tensor) -> None:
        """Follow the writer: the row after the last one written is the oldest."""
        index = torch.as_tensor(index).reshape(-1)
        if index.numel():
            self._cursor = int(index[-1]) + 1

    def add(self, index: int) -> None:
        """Follow the writer for a single row."""
        self._cursor = int(index) + 1

    @property
    def span(self) -> int:
        """Rows from a chunk's first to its last, both included."""
        return self.streams * (self.length - 1) + 1

    def _sampleable_count(self, storage: Storage, batch_size: int) -> int:
        return max(len(storage) - self.span + 1, 0)

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Flat indices of ``batch_size // length`` chunks, chunk after chunk."""
        if batch_size % self.length:
            raise ValueError(
                f"batch_size ({batch_size}) must be a multiple of the sequence length "
                f"({self.length})."
            )
        size, capacity = len(storage), storage.max_size
        if capacity % self.streams:
            raise ValueError(
                f"The storage capacity ({capacity}) must be a multiple of streams ({self.streams})."
            )
        if size < self.span:
            raise RuntimeError(
                f"The buffer holds {size} rows, fewer than one sequence of {self.length} "
                f"over {self.streams} stream(s)."
            )
        chunks = batch_size // self.length
        gen = self._rng
        if size < capacity:
            starts = torch.randint(size - self.span + 1, (chunks,), generator=gen)
        else:
            offset = torch.randint(capacity - self.span + 1, (chunks,), generator=gen)
            starts = (self._cursor % capacity) + offset
        steps = torch.arange(self.length) * self.streams
        index = (starts.unsqueeze(-1) + steps) % capacity
        return index.reshape(-1), {}

    def state_dict(self) -> dict[str, Any]:
        """The write cursor, for checkpoints."""
        return {"cursor": self._cursor}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the write cursor."""
        self._cursor = int(state_dict["cursor"])

    def _empty(self) -> None:
        self._cursor = 0

    def dumps(self, path: str | os.PathLike) -> None:
        """Write the sampler state into folder ``path``."""
        Path(path).mkdir(parents=True, exist_ok=True)
        (Path(path) / "sampler_metadata.json").write_text(json.dumps(self.state_dict()))

    def loads(self, path: str | os.PathLike) -> None:
        """Read the state :meth:`dumps` wrote."""
        self.load_state_dict(json.loads((Path(path) / "sampler_metadata.json").read_text()))
