"""What every training loop does around its own updates: open a run's logging, sum it up."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from reverie.pipeline import builders
from reverie.pipeline.recorder import RunRecorder

__all__ = ["open_run", "run_summary"]


def open_run(
    cfg: DictConfig, run_dir: Path, ckpt: dict | None, frames: int
) -> tuple[dict[str, Any], Any, RunRecorder]:
    """The resolved config, the torchrl logger and the recorder of a (possibly resumed) run."""
    config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    logger = builders.make_logger(
        cfg.logger,
        run_dir,
        exp_name=run_dir.name,
        config=config,
        wandb_id=ckpt.get("wandb_id") if ckpt else None,
    )
    recorder = RunRecorder(
        run_dir,
        logger,
        total_frames=cfg.total_frames,
        start_frames=frames,
        progress=cfg.logger.progress,
    )
    return config, logger, recorder


def run_summary(
    run_dir: Path, *, frames: int, buffer_size: int, finished: bool, last_eval: dict, plot
) -> dict[str, Any]:
    """The dict a training loop returns: counters, last evaluation and where the files are."""
    return {
        "frames": frames,
        "buffer_size": buffer_size,
        "finished": finished,
        "eval": last_eval,
        "run_dir": str(run_dir),
        "report": str(plot) if plot else None,
        "videos": sorted(str(p) for p in (run_dir / "videos").glob("*.mp4")),
    }
