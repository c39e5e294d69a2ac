"""What a run writes besides checkpoints: metrics.csv, a logger, a progress bar, videos, a plot."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

__all__ = ["EpisodeStats", "MetricsCSV", "RunRecorder", "write_video", "plot_report"]


class EpisodeStats:
    """Returns and lengths of the episodes that end inside collected batches.

    Batches have time as their last dimension (``(T,)`` or ``(envs, T)``); partial episodes carry
    over from one batch to the next.
    """

    def __init__(self):
        self._ret: np.ndarray | None = None
        self._len: np.ndarray | None = None
        self.returns: list[float] = []
        self.lengths: list[int] = []

    def update(self, batch: TensorDictBase) -> None:
        """Accumulate the rewards of ``batch`` and record the episodes that end in it."""
        reward = batch["next", "reward"].reshape(*batch.shape, -1).sum(-1)
        done = batch["next", "done"].reshape(*batch.shape, -1).any(-1)
        reward = reward.reshape(-1, batch.shape[-1]).double().numpy()
        done = done.reshape(-1, batch.shape[-1]).numpy()
        if self._ret is None or self._ret.shape[0] != reward.shape[0]:
            self._ret = np.zeros(reward.shape[0])
            self._len = np.zeros(reward.shape[0], dtype=np.int64)
        for t in range(reward.shape[1]):
            self._ret += reward[:, t]
            self._len += 1
            for i in np.flatnonzero(done[:, t]):
                self.returns.append(float(self._ret[i]))
                self.lengths.append(int(self._len[i]))
                self._ret[i] = 0.0
                self._len[i] = 0

    def pop(self) -> dict[str, float]:
        """The mean return and length of the episodes finished since the last call."""
        out = {}
        if self.returns:
            out["train/episode_return"] = float(np.mean(self.returns))
            out["train/episode_length"] = float(np.mean(self.lengths))
            out["train/episodes"] = float(len(self.returns))
        self.returns, self.lengths = [], []
        return out


class MetricsCSV:
    """A wide ``metrics.csv``: one row per log call, one column per key, ``frames`` first.

    A key seen for the first time extends the header (the file is rewritten once then).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] = ["frames"]
        if self.path.exists():
            with self.path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.columns = list(reader.fieldnames or ["frames"])
                self.rows = [dict(r) for r in reader]

    def truncate(self, frames: int) -> None:
        """Drop rows logged after ``frames`` (used on resume, so no row is written twice)."""
        self.rows = [r for r in self.rows if float(r["frames"]) <= frames]
        self._rewrite()

    def write(self, frames: int, values: Mapping[str, float]) -> None:
        """Append a row."""
        row = {"frames": frames, **values}
        new = [k for k in row if k not in self.columns]
        self.rows.append(row)
        if new:
            self.columns += new
            self._rewrite()
            return
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.columns).writerow(row)

    def _rewrite(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, self.path)


def write_video(frames: torch.Tensor | np.ndarray, path: str | os.PathLike, fps: int = 15) -> Path:
    """Write uint8 frames ``(T, H, W, 3)`` to an mp4 file with imageio-ffmpeg."""
    import imageio.v2 as imageio

    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"Video frames must be (T, H, W, 3) uint8, got shape {frames.shape}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # macro_block_size=1 keeps small frames (64x64) at their size instead of padding them.
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1) as writer:
        for frame in frames:
            writer.append_data(frame)
    return path


def plot_report(metrics: str | os.PathLike, out: str | os.PathLike, title: str = "") -> Path | None:
    """Plot every ``train/`` and ``eval/`` curve of ``metrics.csv`` against frames to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = MetricsCSV(metrics)
    keys = [k for k in table.columns if k.startswith(("train/episode_return", "eval/"))]
    if not table.rows or not keys:
        return None
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2), squeeze=False)
    for ax, key in zip(axes[0], keys):
        pts = [
            (float(r["frames"]), float(r[key]))
            for r in table.rows
            if r.get(key) not in (None, "") and not math.isnan(float(r[key]))
        ]
        if pts:
            x, y = zip(*pts)
            ax.plot(x, y, marker="o" if len(pts) < 30 else None)
        ax.set_title(key)
        ax.set_xlabel("frames")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)


class RunRecorder:
    """Sends a run's numbers to metrics.csv, the torchrl logger and a tqdm bar.

    Args:
        run_dir: the run folder.
        logger: a torchrl logger, or None for metrics.csv alone.
        total_frames: the run's frame budget (for the bar).
        start_frames: frames already done (on resume).
        progress: show the bar.
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        logger=None,
        *,
        total_frames: int,
        start_frames: int = 0,
        progress: bool = True,
    ):
        from tqdm.auto import tqdm

        self.run_dir = Path(run_dir)
        self.metrics = MetricsCSV(self.run_dir / "metrics.csv")
        self.metrics.truncate(start_frames)
        self.logger = logger
        self.bar = tqdm(
            total=total_frames, initial=start_frames, unit="frame", disable=not progress
        )
        self.last_return: float | None = None
        self.last_fps: float | None = None

    def advance(self, frames: int) -> None:
        """Move the bar on by ``frames``."""
        self.bar.update(frames)

    def log(self, frames: int, values: Mapping[str, float]) -> None:
        """Log ``values`` at ``frames`` everywhere."""
        values = {k: float(v) for k, v in values.items()}
        self.metrics.write(frames, values)
        if self.logger is not None:
            for key, value in values.items():
                self.logger.log_scalar(key, value, step=frames)
        ret = values.get("train/episode_return", values.get("eval/return"))
        if ret is not None:
            self.last_return = ret
        self.last_fps = values.get("perf/fps", self.last_fps)
        postfix = {}
        if self.last_fps is not None:
            postfix["fps"] = f"{self.last_fps:.0f}"
        if self.last_return is not None:
            postfix["return"] = f"{self.last_return:.2f}"
        self.bar.set_postfix(postfix, refresh=False)

    def video(self, name: str, frames: torch.Tensor, step: int, fps: int = 15) -> Path:
        """Write an mp4 into ``videos/`` and send it to the logger when it takes videos."""
        stem = name.replace("/", "_")
        path = write_video(frames, self.run_dir / "videos" / f"{stem}_{step:09d}.mp4", fps=fps)
        backend = type(self.logger).__name__ if self.logger is not None else ""
        if backend == "WandbLogger":
            # wandb wants (T, C, H, W)
            video = torch.as_tensor(np.asarray(frames)).permute(0, 3, 1, 2).unsqueeze(0)
            self.logger.log_video(name, video, step=step, fps=fps, format="mp4")
        return path

    def close(self, title: str = "") -> Path | None:
        """Close the bar, draw ``report.png`` and close the logger's files."""
        self.bar.close()
        plot = plot_report(self.run_dir / "metrics.csv", self.run_dir / "report.png", title)
        if type(self.logger).__name__ == "WandbLogger":
            self.logger.experiment.finish()
        return plot

    def summary(self) -> Sequence[str]:
        """Where the run's files are."""
        return [str(self.run_dir / n) for n in ("metrics.csv", "report.png", "videos")]
