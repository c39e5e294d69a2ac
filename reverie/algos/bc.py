"""The behaviour-cloning loop: demonstrations, torchrl's BCLoss, then the task's evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from torchrl.objectives import BCLoss

from reverie.data.demos import run_demonstrations
from reverie.modules.encoders import make_pixel_policy
from reverie.pipeline import builders
from reverie.pipeline.checkpoint import save_checkpoint
from reverie.pipeline.evaluate import (
    eval_seed,
    evaluate_crafter_run,
    write_achievement_table,
)
from reverie.pipeline.runs import (
    StopFlag,
    check_finite,
    crossed,
    open_run,
    run_summary,
    start_run,
)

__all__ = ["train_bc", "make_bc_policy"]


def make_bc_policy(cfg: DictConfig):
    """The conv policy of a BC run, sized by ``cfg.env`` and ``cfg.algo`` (untrained)."""
    probe = builders.make_env(cfg.env, seed=cfg.seed)
    spec = probe.action_spec
    probe.close()
    return make_pixel_policy(spec, size=cfg.env.size, depth=cfg.algo.depth, hidden=cfg.algo.hidden)


@torch.no_grad()
def _evaluate(cfg: DictConfig, policy) -> tuple[dict[str, float], Any]:
    env = builders.make_env(cfg.env, seed=eval_seed(cfg.seed))
    metrics, episodes = evaluate_crafter_run(cfg, env, policy)
    env.close()
    frames = torch.cat([episodes[0]["pixels"], episodes[0]["next", "pixels"][-1:]])
    return metrics, frames


def train_bc(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """Clone the demonstrations into a conv policy and evaluate it on the task's metrics.

    The step counter plays the frame counter's part: logging, checkpoints, evaluations and
    ``resume`` count gradient steps. A fresh run evaluates its untrained policy first (step 0),
    then every ``eval_every`` steps, and always at the end: the curve starts where learning
    does.
    """
    run_dir, algo = Path(run_dir), cfg.algo
    ckpt, step = start_run(cfg)
    demos = run_demonstrations(cfg, run_dir)
    data = demos.select("pixels", "action").to_tensordict()
    # torchrl's OneHotCategorical scores float one-hots; the env's are bool
    data.set("action", data["action"].float())
    policy = make_bc_policy(cfg)
    loss = BCLoss(policy)
    optim = builders.make_optimizer(algo.optim, loss.parameters())
    if ckpt:
        policy.load_state_dict(ckpt["policy"])
        optim.load_state_dict(ckpt["optim"])
    config, logger, recorder = open_run(cfg, run_dir, ckpt, step)
    recorder.bar.total = algo.steps

    def checkpoint() -> None:
        state = {"frames": step, "policy": policy.state_dict(), "optim": optim.state_dict()}
        save_checkpoint({**state, "config": config}, run_dir)

    last_eval, finished, saved = {}, False, step or None

    def evaluation() -> Any:
        nonlocal last_eval
        last_eval, frames = _evaluate(cfg, policy)
        recorder.log(step, last_eval)
        table = {k.split("/")[-1]: v for k, v in last_eval.items() if "/success/" in k}
        write_achievement_table(table, run_dir / "achievements.csv", step, cfg.eval_episodes)
        return frames

    try:
        with StopFlag() as stop:
            if step == 0 and cfg.eval_every > 0:
                evaluation()  # the untrained policy: where the curve starts
            while step < algo.steps and not stop.requested:
                batch = data[torch.randint(data.shape[0], (algo.batch_size,))]
                out = loss(batch)
                optim.zero_grad()
                out["loss_bc"].backward()
                optim.step()
                step += 1
                recorder.advance(1)
                logs = {"loss/bc": out["loss_bc"].item()}
                check_finite(logs, step, run_dir, saved)  # a NaN stops the run before a checkpoint
                if crossed(step - 1, step, cfg.logger.log_every):
                    recorder.log(step, logs)
                if crossed(step - 1, step, cfg.eval_every) and step < algo.steps:
                    evaluation()
                if crossed(step - 1, step, cfg.checkpoint_every):
                    checkpoint()
                    saved = step
            finished = step >= algo.steps
            if finished:
                frames = evaluation()
                if cfg.logger.video:
                    recorder.video("eval/video", frames, step=step)
            checkpoint()
    finally:
        plot = recorder.close(title=run_dir.name)
    summary = {k: v for k, v in last_eval.items() if "/success/" not in k}
    return run_summary(
        run_dir,
        frames=step,
        buffer_size=data.shape[0],
        finished=finished,
        last_eval=summary,
        plot=plot,
    )
