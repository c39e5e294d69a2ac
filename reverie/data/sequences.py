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

    With ``marked_share > 0``, that share of each batch's chunks is drawn around rows marked
    with :meth:`mark` (e.g. the rare rows that pay a reward), at a random place in the chunk;
    the rest stay uniform. Until a row is marked, every chunk is uniform. A marked row that the
    writer overwrites is forgotten.

    Args:
        length: rows per chunk.
        streams: envs whose steps are interleaved in the storage; the storage's capacity and
            every write must be multiples of it.
        marked_share: share of the chunks that hold a marked row, in ``[0, 1)``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from reverie.data.sequences import SequenceSampler
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(1000), sampler=SequenceSampler(16),
        ...                   batch_size=4 * 16)
        >>> _ = rb.extend(TensorDict(step=torch.arange(1000), batch_size=[1000]))
        >>> chunks = rb.sample().reshape(4, 16)
        >>> bool((chunks["step"].diff(dim=1) == 1).all())  # each chunk is consecutive rows
        True
    """

    def __init__(self, length: int, *, streams: int = 1, marked_share: float = 0.0):
        super().__init__()
        if length < 1 or streams < 1:
            raise ValueError(f"length and streams must be >= 1, got {length} and {streams}.")
        if not 0 <= marked_share < 1:
            raise ValueError(f"marked_share must be in [0, 1), got {marked_share}.")
        self.length, self.streams = int(length), int(streams)
        self.marked_share = float(marked_share)
        self._cursor = 0
        self._marked = torch.zeros(0, dtype=torch.long)

    def extend(self, index: torch.Tensor) -> None:
        """Follow the writer: the row after the last one written is the oldest."""
        index = torch.as_tensor(index).reshape(-1)
        if index.numel():
            self._cursor = int(index[-1]) + 1
            if self._marked.numel():  # an overwritten row is no longer the one marked
                self._marked = self._marked[~torch.isin(self._marked, index)]

    def add(self, index: int) -> None:
        """Follow the writer for a single row."""
        self.extend(torch.tensor([int(index)]))

    def mark(self, index: torch.Tensor) -> None:
        """Mark rows already written, for the ``marked_share`` of chunks to hold."""
        index = torch.as_tensor(index, dtype=torch.long).reshape(-1)
        self._marked = torch.unique(torch.cat([self._marked, index]))

    @property
    def marked(self) -> torch.Tensor:
        """The marked rows' indices, sorted."""
        return self._marked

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
        # positions count from the oldest row, which the write cursor points at once full
        oldest = 0 if size < capacity else self._cursor % capacity
        around = round(self.marked_share * chunks) if self._marked.numel() else 0
        offset = torch.randint(size - self.span + 1, (chunks - around,), generator=gen)
        if around:
            offset = torch.cat([offset, self._around_marked(around, size, oldest, capacity)])
        steps = torch.arange(self.length) * self.streams
        index = (oldest + offset.unsqueeze(-1) + steps) % capacity
        return index.reshape(-1), {}

    def _around_marked(self, count: int, size: int, oldest: int, capacity: int) -> torch.Tensor:
        """Start positions of ``count`` chunks, each holding a marked row at a random place."""
        gen, s = self._rng, self.streams
        pick = self._marked[torch.randint(self._marked.numel(), (count,), generator=gen)]
        pos = (pick - oldest) % capacity  # the marked row's place in time order
        step, rows = pos // s, size // s  # its step in its env's stream, the stream's length
        # the marked row is step k of the chunk, k chosen so that the chunk fits in the stream
        low = (step + self.length - rows).clamp(min=0)
        high = step.clamp(max=self.length - 1)
        k = low + (torch.rand(count, generator=gen) * (high - low + 1)).long()
        return pos - k * s

    def state_dict(self) -> dict[str, Any]:
        """The write cursor, the marked rows and the stream count, for checkpoints."""
        return {"cursor": self._cursor, "marked": self._marked.tolist(), "streams": self.streams}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the write cursor and the marked rows (none in states saved before marks).

        Raises:
            ValueError: the state was saved with another number of streams, so the stored
                rows are interleaved otherwise than this sampler would read them.
        """
        saved = state_dict.get("streams")  # states saved before the count was kept: as now
        if saved is not None and int(saved) != self.streams:
            raise ValueError(
                f"The replay was stored as {saved} interleaved streams and this sampler reads "
                f"{self.streams}: resume with the same collector.workers and env.num_envs "
                f"(their product is the stream count)."
            )
        self._cursor = int(state_dict["cursor"])
        self._marked = torch.tensor(state_dict.get("marked", []), dtype=torch.long)

    def _empty(self) -> None:
        self._cursor = 0
        self._marked = torch.zeros(0, dtype=torch.long)

    def dumps(self, path: str | os.PathLike) -> None:
        """Write the sampler state into folder ``path``."""
        Path(path).mkdir(parents=True, exist_ok=True)
        (Path(path) / "sampler_metadata.json").write_text(json.dumps(self.state_dict()))

    def loads(self, path: str | os.PathLike) -> None:
        """Read the state :meth:`dumps` wrote."""
        self.load_state_dict(json.loads((Path(path) / "sampler_metadata.json").read_text()))
