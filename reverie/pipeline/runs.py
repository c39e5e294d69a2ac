"""What every training loop does around its own updates: open a run's logging, sum it up."""

from __future__ import annotations

import math
import re
import signal
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from reverie.pipeline import builders
from reverie.pipeline.checkpoint import NonFiniteLossError, load_checkpoint
from reverie.pipeline.recorder import RunRecorder

__all__ = [
    "start_run",
    "open_run",
    "run_summary",
    "Schedule",
    "crossed",
    "check_finite",
    "non_finite_error",
    "NonFiniteLossError",
    "WorkerCrashError",
    "StopFlag",
    "watch_workers",
    "sync_weights",
    "close_collector",
]


class StopFlag:
    """Turns the first Ctrl-C (SIGINT) into a request to checkpoint and stop after this batch.

    A second Ctrl-C raises ``KeyboardInterrupt`` at once.
    """

    def __init__(self):
        self.requested = False
        self._previous = None

    def __enter__(self) -> StopFlag:
        self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc) -> None:
        signal.signal(signal.SIGINT, self._previous)


class WorkerCrashError(RuntimeError):
    """An env worker process of the collector died: the run stops, and its checkpoint stays."""


def _last_checkpoint(run_dir: str | Path | None, saved_frames: int | None) -> tuple[str, str]:
    """What checkpoint a stopped run leaves, and what to do next."""
    path = Path(run_dir) / "checkpoints" / "last.pt" if run_dir is not None else None
    if path is not None and path.exists():
        at = f" ({saved_frames} frames)" if saved_frames is not None else ""
        return (
            f"its last good checkpoint, {path}{at}, is kept as it was",
            "then resume= from that checkpoint or start again",
        )
    return "it has written no checkpoint", "then start again"


def _dead_workers(collector) -> list[tuple[int, Any]]:
    """``(index, process)`` of each env worker process of ``collector`` that has died."""
    procs = getattr(collector, "procs", None) or []
    return [
        (i, proc)
        for i, proc in enumerate(procs)
        if not getattr(proc, "_closed", False) and proc.exitcode not in (None, 0)
    ]


def _describe_worker(index: int, proc) -> str:
    code = proc.exitcode
    how = f"killed by signal {-code}" if code < 0 else f"exit code {code}"
    return f"env worker {index} (pid {proc.pid}, {how})"


def _stop_workers(collector) -> None:
    """Stop the collector's worker processes that still run: terminate, then kill."""
    for proc in getattr(collector, "procs", None) or []:
        if getattr(proc, "_closed", False) or not proc.is_alive():
            continue
        proc.terminate()
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join(5)


def _dead_ray_worker(collector, err: Exception) -> str | None:
    """Name the Ray actor of ``collector`` whose death ``err`` reports, if it does."""
    ray = sys.modules.get("ray")
    if ray is None or not isinstance(err, ray.exceptions.RayActorError):
        return None
    dead = getattr(err, "actor_id", None)
    # builders.make_ray_collector's collector keeps its actor ids; torchrl's shutdown on the
    # error has already dropped the actors themselves
    ids = getattr(collector, "actor_ids", None) or []
    index = ids.index(dead) if dead in ids else "?"
    pid = re.search(r"\bpid: (\d+)", str(err))
    return f"Ray env worker {index} (actor {dead}{f', pid {pid[1]}' if pid else ''})"


def watch_workers(collector, where: Callable[[], str]):
    """Iterate ``collector``; when one of its env workers has died, raise an error naming it.

    torchrl's multiprocess collectors notice a dead worker while they wait for its batch, but
    the error they raise can be lost to another one raised as they stop the other workers.
    This stops the remaining workers itself and raises :class:`WorkerCrashError` naming the dead
    one (index, pid, signal or exit code), followed by ``where()`` (e.g.
    :meth:`Schedule.where`: the frame and the checkpoint left). A Ray actor's death (Ray's
    ``RayActorError``) is named the same way, by the actor's index, id and pid. A
    single-process collector passes through unchanged.

    Args:
        collector: a torchrl collector.
        where: a callable giving the run's state, for the message.
    """
    batches = iter(collector)
    while True:
        try:
            data = next(batches)
        except StopIteration:
            return
        except Exception as err:
            crash = _crash_error(collector, err, where)
            if crash is err:
                raise
            raise crash from err
        yield data


def sync_weights(collector, where: Callable[[], str]) -> None:
    """``collector.update_policy_weights_()``, naming a worker that died meanwhile.

    As in :func:`watch_workers`, the remaining workers are stopped and the error names the dead
    one.

    Args:
        collector: a torchrl collector.
        where: a callable giving the run's state, for the message.
    """
    try:
        collector.update_policy_weights_()
    except Exception as err:
        crash = _crash_error(collector, err, where)
        if crash is err:
            raise
        raise crash from err


def _crash_error(collector, err: Exception, where: Callable[[], str]) -> Exception:
    """The error to raise for ``err``: a :class:`WorkerCrashError` when a worker died."""
    ray_worker = _dead_ray_worker(collector, err)
    if ray_worker is not None:
        return WorkerCrashError(f"{ray_worker} of the collector died; {where()}")
    dead = _dead_workers(collector)
    if not dead:
        return err
    # torchrl terminates the others (SIGTERM) once it sees one dead: name that one
    dead = [(i, p) for i, p in dead if p.exitcode != -signal.SIGTERM] or dead
    _stop_workers(collector)
    names = ", ".join(_describe_worker(i, p) for i, p in dead)
    return WorkerCrashError(f"{names} of the collector died; {where()}")


def close_collector(collector) -> None:
    """``collector.shutdown()``, which must not hide a dead worker's error with its own."""
    if _dead_workers(collector):
        _stop_workers(collector)
        try:
            collector.shutdown()
        except Exception:  # the pipes of a dead worker are broken; the error is raised already
            pass
        return
    collector.shutdown()


def check_finite(
    values: Mapping[str, float],
    frames: int,
    run_dir: str | Path | None = None,
    saved_frames: int | None = None,
    weights: Mapping[str, torch.nn.Module] | None = None,
) -> None:
    """Stop the run when a loss (a ``loss/`` entry of ``values``) or a weight is NaN or infinite.

    A step can leave non-finite weights behind a finite loss (the loss is computed before the
    step), and the next action then fails deep in a sampler; ``weights`` names the modules to
    look at after the updates.

    Args:
        values: the latest logs of the loop's updates.
        frames: the frame (or step) counter now.
        run_dir: the run folder, whose checkpoint the error names.
        saved_frames: the frames of the last checkpoint written, when known.
        weights: modules whose parameters must stay finite, by name.

    Raises:
        NonFiniteLossError: naming the loss (or module), the frame and the last good checkpoint.
    """
    bad = [(k, v) for k, v in values.items() if k.startswith("loss/") and not math.isfinite(v)]
    for module_name, module in (weights or {}).items():
        # a NaN or inf weight makes its tensor's norm NaN or inf: one fused pass over them all
        norms = torch._foreach_norm(list(module.parameters()))
        if norms and not bool(torch.stack(norms).isfinite().all()):
            bad.append((f"a weight of {module_name}", "NaN or inf"))
    if not bad:
        return
    raise non_finite_error(*bad[0], frames, run_dir, saved_frames)


def non_finite_error(
    name: str, value, frames: int, run_dir: str | Path | None, saved_frames: int | None
) -> NonFiniteLossError:
    """The error that stops a run: what went non-finite, where, and what checkpoint is left."""
    last, then = _last_checkpoint(run_dir, saved_frames)
    return NonFiniteLossError(
        f"{name} is {value} at frame {frames}: the run stops, and {last}. Lower the learning "
        f"rate or clip the gradients, {then}."
    )


def start_run(cfg: DictConfig) -> tuple[dict | None, int]:
    """The checkpoint to resume (``None`` for a new run) and its frame counter.

    Also seeds torch with ``cfg.seed`` plus that counter, so that a resumed run draws anew
    rather than repeating the first run's draws, and sets ``cfg.threads``.
    """
    ckpt = load_checkpoint(cfg.resume) if cfg.resume else None
    frames = int(ckpt["frames"]) if ckpt else 0
    torch.manual_seed(cfg.seed + frames)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    return ckpt, frames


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


class Schedule:
    """Logging, evaluation and checkpoints on the frame counter, the same for every loop.

    Args:
        cfg: the run config (``logger.log_every``, ``eval_every``, ``checkpoint_every``).
        recorder: the run's recorder.
        evaluate: runs an evaluation and returns its ``eval/`` metrics.
        checkpoint: writes a checkpoint.
        start_frames: the frame counter when the loop starts (for frames/s).
        run_dir: the run folder, named when :meth:`check` stops the run.
    """

    def __init__(
        self,
        cfg: DictConfig,
        recorder: RunRecorder,
        evaluate: Callable[[], dict[str, float]],
        checkpoint: Callable[[], None],
        start_frames: int,
        run_dir: str | Path | None = None,
    ):
        self.cfg, self.recorder = cfg, recorder
        self.evaluate, self._checkpoint = evaluate, checkpoint
        self.t0, self.start_frames = time.perf_counter(), start_frames
        self.last_eval: dict[str, float] = {}
        self.eval_frames = -1
        self.run_dir = run_dir
        self.saved_frames: int | None = start_frames or None
        self.frames = start_frames

    def checkpoint(self) -> None:
        """Write a checkpoint now, and remember at which frame."""
        try:
            self._checkpoint()
        except NonFiniteLossError as err:
            raise NonFiniteLossError(f"At frame {self.frames}: {err}") from None
        self.saved_frames = self.frames

    def check(
        self,
        values: Mapping[str, float],
        frames: int,
        weights: Mapping[str, torch.nn.Module] | None = None,
    ) -> None:
        """Stop the run when a loss or a weight is NaN or infinite (:func:`check_finite`).

        Call it after the updates of each batch, before :meth:`after_batch`, so that no
        checkpoint is written after the weights went bad.
        """
        check_finite(values, frames, self.run_dir, self.saved_frames, weights)

    def where(self) -> str:
        """The run's state for an error that stops it: the frame and the checkpoint left."""
        last, then = _last_checkpoint(self.run_dir, self.saved_frames)
        return f"the run stops at frame {self.frames}, and {last}; {then}."

    def fail(self, what: str, frames: int) -> NonFiniteLossError:
        """The error for ``what`` (e.g. "a weight of the world model") gone non-finite."""
        return non_finite_error(what, "NaN or inf", frames, self.run_dir, self.saved_frames)

    def after_batch(self, before: int, frames: int, logs: Callable[[], dict[str, float]]) -> None:
        """Log, evaluate and checkpoint when ``before -> frames`` crosses their intervals.

        ``logs`` is called only when a row is due (it may pop per-episode statistics).
        """
        cfg, self.frames = self.cfg, frames
        if crossed(before, frames, cfg.logger.log_every):
            fps = (frames - self.start_frames) / max(time.perf_counter() - self.t0, 1e-9)
            self.recorder.log(frames, {**logs(), "perf/fps": fps})
        if crossed(before, frames, cfg.eval_every):
            self.last_eval, self.eval_frames = self.evaluate(), frames
            self.recorder.log(frames, self.last_eval)
        if crossed(before, frames, cfg.checkpoint_every):
            self.checkpoint()

    def finish(self, frames: int) -> bool:
        """Evaluate once more if the budget is spent (and not just evaluated); checkpoint.

        Returns:
            Whether the run reached ``total_frames``.
        """
        finished, self.frames = frames >= self.cfg.total_frames, frames
        if finished and self.eval_frames != frames:
            self.last_eval = self.evaluate()
            self.recorder.log(frames, self.last_eval)
        self.checkpoint()
        return finished


def crossed(before: int, after: int, every: int) -> bool:
    """Whether a frame counter moving from ``before`` to ``after`` passed a multiple of ``every``.

    ``every <= 0`` never fires.
    """
    return every > 0 and after // every > before // every
