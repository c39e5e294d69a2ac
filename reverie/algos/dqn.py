"""The off-policy training loop (DQN family), in CleanRL's order.

collect -> store -> sample -> loss -> backward -> step -> target update -> log/eval/checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from reverie._shim import buffer_state, reopen_buffer
from reverie.pipeline import builders
from reverie.pipeline.checkpoint import save_checkpoint
from reverie.pipeline.evaluate import eval_seed, evaluate, write_achievement_table
from reverie.pipeline.recorder import EpisodeStats
from reverie.pipeline.runs import (
    Schedule,
    StopFlag,
    close_collector,
    open_run,
    run_summary,
    start_run,
    sync_weights,
    watch_workers,
)

__all__ = ["train_dqn"]


def train_dqn(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """Train DQN from pixels as ``cfg`` says, writing everything into ``run_dir``.

    With ``cfg.resume`` set, continue from that run's last checkpoint: weights, optimiser,
    exploration schedule, replay buffer and frame counter.

    Returns:
        A summary: final frames, buffer size, last evaluation metrics and the file paths.
    """
    run_dir = Path(run_dir)
    algo = cfg.algo
    ckpt, frames = start_run(cfg)

    # A resumed run seeds its envs afresh, so it does not replay the episodes it already saw.
    workers = int(cfg.collector.workers)
    env_fns = [builders.env_factory(cfg.env, seed=cfg.seed + frames + i) for i in range(workers)]
    eval_env = builders.make_env(cfg.env, seed=eval_seed(cfg.seed))
    actor, policy, loss, target = builders.make_dqn(algo, eval_env)
    optim = builders.make_optimizer(algo.optim, loss.parameters())
    builders.check_buffer_room(eval_env.fake_tensordict(), cfg.buffer.size, run_dir / "buffer")
    rb = builders.make_replay_buffer(cfg.buffer, run_dir, batch_size=algo.batch_size)
    if ckpt:
        loss.load_state_dict(ckpt["loss"])
        policy.load_state_dict(ckpt["policy"])
        optim.load_state_dict(ckpt["optim"])
        reopen_buffer(rb, run_dir / "buffer", ckpt["buffer"])
    greedy = policy[-1]

    config, logger, recorder = open_run(cfg, run_dir, ckpt, frames)
    collector = builders.make_collector(
        cfg.collector,
        env_fns,
        policy,
        total_frames=max(cfg.total_frames - frames, 0),
        init_random_frames=max(algo.init_random_frames - frames, 0),
        seed=cfg.seed + frames,
    )

    stats = EpisodeStats()
    train_logs: dict[str, float] = {}

    def checkpoint() -> None:
        save_checkpoint(
            {
                "frames": frames,
                "loss": loss.state_dict(),
                "policy": policy.state_dict(),
                "optim": optim.state_dict(),
                "buffer": buffer_state(rb),
                "wandb_id": getattr(getattr(logger, "experiment", None), "id", None),
                "config": config,
            },
            run_dir,
        )

    def run_eval() -> dict[str, float]:
        result = evaluate(eval_env, actor, episodes=cfg.eval_episodes, max_steps=cfg.eval_max_steps)
        if "table" in result:
            write_achievement_table(
                result["table"], run_dir / "achievements.csv", frames, cfg.eval_episodes
            )
        if cfg.logger.video and result["frames"] is not None:
            recorder.video("eval/video", result["frames"], step=frames)
        return result["metrics"]

    schedule = Schedule(cfg, recorder, run_eval, checkpoint, frames, run_dir)
    finished = False
    try:
        with StopFlag() as stop:
            for data in watch_workers(collector, schedule.where):
                stats.update(data)
                rb.extend(data.reshape(-1))
                before, frames = frames, frames + data.numel()
                greedy.step(data.numel())
                recorder.advance(data.numel())

                if frames >= algo.init_random_frames:
                    for _ in range(algo.updates_per_batch):
                        batch = rb.sample()
                        out = loss(batch)
                        optim.zero_grad(set_to_none=False)
                        out["loss"].backward()
                        optim.step()  # clipped at algo.optim.grad_clip (make_optimizer)
                        target.step()
                    sync_weights(collector, schedule.where)
                    train_logs["loss/dqn"] = out["loss"].item()
                train_logs["train/epsilon"] = float(greedy.eps)

                schedule.check(train_logs, frames)  # a NaN stops the run before a checkpoint
                schedule.after_batch(before, frames, lambda: {**train_logs, **stats.pop()})
                if stop.requested:
                    break
            finished = schedule.finish(frames)
    finally:
        close_collector(collector)
        plot = recorder.close(title=f"{run_dir.name}")
    return run_summary(
        run_dir,
        frames=frames,
        buffer_size=len(rb),
        finished=finished,
        last_eval=schedule.last_eval,
        plot=plot,
    )
