"""Replay memory: RAM of a buffer of 1M Crafter frames (64x64x3 uint8), as reverie stores them.

The buffer is the one ``reverie.pipeline.builders.make_replay_buffer`` builds: torchrl's
``LazyMemmapStorage`` in ``<run_dir>/buffer``. Dreamer samples sequences from it with
``reverie.data.sequences.SequenceSampler`` (torchrl's ``SliceSampler`` works too: it is
pure Python, unlike the prioritized samplers that need torchrl's C++ extension). The run fills
the buffer with synthetic transitions in chunks, as a collector would, then samples 16x64
sequence batches, while a thread reads ``/proc/self/status`` to track:

- ``RssAnon``: private memory (Python, torch, the batches). RAM the process really needs.
- ``RssFile``: pages of the memmap files mapped into the process. They are page cache: clean ones
  are dropped by the kernel under memory pressure, dirty ones after writeback. They count in
  ``ru_maxrss`` and in the RSS ``top`` shows, so a naive reading says the buffer "uses" its size.

With ``--release N`` the fill writes back and drops the written pages every N frames
(``fdatasync`` + ``madvise(MADV_DONTNEED)`` on the mapping + ``posix_fadvise(DONTNEED)`` on the
file), which bounds ``RssFile`` and the page cache the run leaves behind.

    python benchmarks/replay_memory.py                         # 1M frames, ~12 GB in /tmp
    python benchmarks/replay_memory.py --frames 20000          # quick check
    python benchmarks/replay_memory.py --release 50000         # with the fix
"""

from __future__ import annotations

import argparse
import ctypes
import json
import mmap
import os
import platform
import resource
import shutil
import statistics
import tempfile
import threading
import time
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import ReplayBuffer

from reverie._shim import storage_column
from reverie.data.sequences import SequenceSampler
from reverie.pipeline.builders import make_replay_buffer

SIZE = 64
ACTIONS = 17
EPISODE = 500  # frames per synthetic episode
GB = 1024**3
MB = 1024**2
RESULTS = Path(__file__).parent / "results" / "replay_memory.json"
_MADV_DONTNEED = 4


class MemoryWatch(threading.Thread):
    """Peak of each ``/proc/self/status`` memory field, sampled every ``period`` seconds."""

    FIELDS = ("VmRSS", "RssAnon", "RssFile", "RssShmem")

    def __init__(self, period: float = 0.05):
        super().__init__(daemon=True)
        self.period = period
        self.peak = dict.fromkeys(self.FIELDS, 0)
        self._halt = threading.Event()

    @classmethod
    def read(cls) -> dict[str, int]:
        """The fields now, in bytes."""
        out = {}
        with open("/proc/self/status") as f:
            for line in f:
                name, _, value = line.partition(":")
                if name in cls.FIELDS:
                    out[name] = int(value.split()[0]) * 1024
        return out

    def poll(self) -> None:
        """Fold the current reading into the peaks."""
        for name, value in self.read().items():
            self.peak[name] = max(self.peak[name], value)

    def run(self) -> None:
        """Poll until stopped."""
        while not self._halt.is_set():
            self.poll()
            time.sleep(self.period)

    def stop(self) -> dict[str, int]:
        """Stop polling and return the peaks, in bytes."""
        self._halt.set()
        self.join()
        self.poll()
        return self.peak


def page_cache() -> dict[str, int]:
    """System-wide page cache and dirty pages, from ``/proc/meminfo``, in bytes."""
    out = {}
    with open("/proc/meminfo") as f:
        for line in f:
            name, _, value = line.partition(":")
            if name in ("Cached", "Dirty", "Writeback", "MemAvailable"):
                out[name] = int(value.split()[0]) * 1024
    return out


def chunk(start: int, n: int, pixels: torch.Tensor, both_frames: bool) -> TensorDict:
    """``n`` transitions from global step ``start``; episodes of ``EPISODE`` steps."""
    step = torch.arange(start, start + n)
    first = step % EPISODE == 0
    last = step % EPISODE == EPISODE - 1
    action = torch.zeros(n, ACTIONS, dtype=torch.bool)
    action[torch.arange(n), step % ACTIONS] = True
    nxt = {
        "reward": (step % 97 == 0).float().unsqueeze(-1),
        "done": last.unsqueeze(-1),
        "terminated": last.unsqueeze(-1),
        "truncated": torch.zeros(n, 1, dtype=torch.bool),
    }
    if both_frames:  # reverie's off-policy loop extends the collector's data as is
        nxt["pixels"] = pixels.roll(1, 0)
    return TensorDict(
        {
            "pixels": pixels,
            "action": action,
            "is_init": first.unsqueeze(-1),
            ("collector", "traj_ids"): step // EPISODE,
            "next": nxt,
        },
        batch_size=[n],
    )


class PageRelease:
    """Write back and drop the memmap pages written so far: the fix for a growing RssFile."""

    def __init__(self, rb: ReplayBuffer, folder: Path, keys: list[tuple[str, ...]]):
        self.libc = ctypes.CDLL(None, use_errno=True)
        self.libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        self.rb, self.keys = rb, keys
        self.files = [folder / Path(*key).with_suffix(".memmap") for key in keys]
        self.seconds = 0.0

    def __call__(self) -> None:
        """Drop the pages of every filled slot from the mapping and the page cache."""
        t = time.perf_counter()
        for key, path in zip(self.keys, self.files):
            column = storage_column(self.rb, key)
            length = column.numel() * column.element_size()
            length -= length % mmap.PAGESIZE
            # drop the pages from this process's mapping (they stay in the page cache) ...
            if self.libc.madvise(column.data_ptr(), length, _MADV_DONTNEED) != 0:
                raise OSError(ctypes.get_errno(), "madvise failed")
            # ... then write them back and drop them from the page cache too
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fdatasync(fd)
                os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            finally:
                os.close(fd)
        self.seconds += time.perf_counter() - t


def measure(
    frames: int, chunk_size: int, samples: int, release: int, both_frames: bool, root: Path
) -> dict:
    run_dir = Path(tempfile.mkdtemp(prefix="reverie_replay_", dir=root))
    try:
        return _measure(frames, chunk_size, samples, release, both_frames, run_dir)
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


def _measure(frames, chunk_size, samples, release, both_frames, run_dir: Path) -> dict:
    batch, seq = 16, 64
    cfg = OmegaConf.create({"size": frames, "prefetch": 0})
    rb = make_replay_buffer(cfg, run_dir, batch_size=batch * seq)
    folder = run_dir / "buffer"
    templates = [
        torch.randint(0, 256, (chunk_size, SIZE, SIZE, 3), dtype=torch.uint8) for _ in range(4)
    ]
    base = MemoryWatch.read()
    cache0 = page_cache()

    watch = MemoryWatch()
    watch.start()
    pixel_keys = [("pixels",)] + ([("next", "pixels")] if both_frames else [])
    releaser = None
    extend_s = 0.0
    t_fill = time.perf_counter()
    for i, start in enumerate(range(0, frames, chunk_size)):
        data = chunk(start, min(chunk_size, frames - start), templates[i % 4], both_frames)
        t = time.perf_counter()
        rb.extend(data)
        extend_s += time.perf_counter() - t
        if release and (start + chunk_size) % release < chunk_size:
            releaser = releaser or PageRelease(rb, folder, pixel_keys)
            releaser()
    fill_s = time.perf_counter() - t_fill
    fill_peak = watch.stop()
    after_fill = MemoryWatch.read()
    cache_fill = page_cache()

    # Dreamer's sampler, over the very storage the builder made
    seq_rb = ReplayBuffer(storage=rb.storage, sampler=SequenceSampler(seq), batch_size=batch * seq)
    watch = MemoryWatch()
    watch.start()
    times = []
    for _ in range(samples):
        t = time.perf_counter()
        sample = seq_rb.sample().reshape(batch, seq)
        times.append(time.perf_counter() - t)
    sample_peak = watch.stop()
    # chunks are consecutive steps (they may run on into the next episode, flagged is_init)
    traj = sample["collector", "traj_ids"]
    assert sample.batch_size == (batch, seq) and bool((traj.diff(dim=1) >= 0).all()), traj
    disk = sum(p.stat().st_blocks * 512 for p in folder.rglob("*") if p.is_file())

    frame_bytes = SIZE * SIZE * 3 * len(pixel_keys)
    return {
        "frames": frames,
        "layout": "pixels and next pixels" if both_frames else "pixels only",
        "bytes_per_frame_pixels": frame_bytes,
        "disk_gb": round(disk / GB, 2),
        "chunk": chunk_size,
        "release_every": release or None,
        "release_s": round(releaser.seconds, 2) if releaser else 0.0,
        "fill_s": round(fill_s, 1),
        "fill_frames_per_s": round(frames / fill_s),
        "extend_frames_per_s": round(frames / extend_s),
        "sample_batch": [batch, seq],
        "sample_ms_median": round(1000 * statistics.median(times), 1),
        "sample_ms_first": round(1000 * times[0], 1),
        "baseline_mb": {k: round(v / MB) for k, v in base.items()},
        "fill_peak_mb": {k: round(v / MB) for k, v in fill_peak.items()},
        "after_fill_mb": {k: round(v / MB) for k, v in after_fill.items()},
        "sample_peak_mb": {k: round(v / MB) for k, v in sample_peak.items()},
        "page_cache_growth_mb": round((cache_fill["Cached"] - cache0["Cached"]) / MB),
        "dirty_after_fill_mb": round(cache_fill["Dirty"] / MB),
        "ru_maxrss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--chunk", type=int, default=1000, help="frames per extend")
    parser.add_argument("--samples", type=int, default=50, help="16x64 batches to time")
    parser.add_argument("--release", type=int, default=0, help="drop written pages every N")
    parser.add_argument(
        "--both-frames",
        action="store_true",
        help="also store next pixels, as reverie's off-policy loop does today",
    )
    parser.add_argument("--root", default=tempfile.gettempdir(), help="where the buffer goes")
    parser.add_argument("--out", default=str(RESULTS), help="JSON file, one entry per setting")
    args = parser.parse_args()

    result = measure(
        args.frames, args.chunk, args.samples, args.release, args.both_frames, Path(args.root)
    )
    result.update(
        date=str(date.today()),
        machine=f"{os.cpu_count()}-core {platform.machine()}",
        torch=torch.__version__,
    )
    print(json.dumps(result, indent=1))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    runs = json.loads(out.read_text()) if out.exists() else {}
    label = f"{args.frames} frames, {result['layout']}, release every {args.release or 'never'}"
    runs[label] = result
    out.write_text(json.dumps(runs, indent=1) + "\n")


if __name__ == "__main__":
    main()
