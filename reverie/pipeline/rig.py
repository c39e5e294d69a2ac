"""RIG's training loop: explore, pretrain the VAE, then goal-conditioned TD3 with relabeling.

The same loop runs the paper's comparisons by configuration: ``her`` (future relabeling only),
``pixel_mse`` (pixel-distance reward), ``state`` (the oracle on true states) and a random policy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.envs.utils import RandomPolicy
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate, TD3Loss

from reverie._shim import buffer_state, reopen_buffer
from reverie.losses.vae import VAELoss
from reverie.modules.actor_critic import make_goal_actor, make_goal_critic
from reverie.modules.vae import VAE
from reverie.pipeline import builders
from reverie.pipeline.checkpoint import load_checkpoint, save_checkpoint
from reverie.pipeline.evaluate import evaluate_goals
from reverie.pipeline.offpolicy import StopFlag
from reverie.pipeline.recorder import EpisodeStats
from reverie.pipeline.runs import Schedule, crossed, open_run, run_summary, start_run
from reverie.transforms.goals import GoalRelabel, StateGoalSpace
from reverie.transforms.latent import LatentGoalSampler, VAEEncode
from reverie.transforms.rewards import LatentDistanceReward

__all__ = ["train_rig", "build_rig_agent", "load_goal_image", "reach_goal_image"]

GOAL_STATE = ("goal", "state")


def _value(x):
    return getattr(x, "value", x)


def build_rig_agent(cfg: DictConfig, vae: VAE | None, *, seed: int, eval_mode: bool):
    """The env with RIG's transforms and the keys the agent reads.

    Returns:
        ``(env, obs_keys, sampler)``: the transformed env (true goals are sampled by the env;
        pixels, latents and goals per the algo), the actor's input keys and the goal sampler
        (None for the oracle).
    """
    algo = cfg.algo
    base = builders.make_env(cfg.env, seed=seed)
    if _value(algo.reward) == "state":
        return base, ["state", GOAL_STATE], None
    sampler = LatentGoalSampler(vae, mode="image" if eval_mode else "prior")
    var_keys = ["latent_var"] if _value(algo.metric) == "mahalanobis" else None
    reward = LatentDistanceReward(
        metric=_value(algo.metric), var_key="latent_var" if var_keys else None
    )
    # the goal image is encoded once per episode by the sampler, not at every step
    encode = VAEEncode(vae, in_keys=["pixels"], var_keys=var_keys)
    env = base.append_transform(Compose(encode, sampler, reward))
    return env, ["latent", ("goal", "latent")], sampler


def train_rig(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """Train a RIG-family recipe into ``run_dir`` (resumable like every run)."""
    run_dir, algo = Path(run_dir), cfg.algo
    ckpt, frames = start_run(cfg)
    oracle = _value(algo.reward) == "state"
    size = int(cfg.env.size)
    vae = None if oracle else VAE(size=size, latent_dim=algo.latent_dim, depth=algo.vae_depth)

    env, obs_keys, _ = build_rig_agent(cfg, vae, seed=cfg.seed + frames, eval_mode=False)
    eval_env, _, _ = build_rig_agent(cfg, vae, seed=cfg.seed + 1_000_003, eval_mode=True)
    spec = env.full_action_spec["action"]
    dims = sum(env.observation_spec[k].shape[-1] for k in obs_keys)
    actor = make_goal_actor(spec, obs_keys, dims, hidden=algo.hidden)
    critic = make_goal_critic([*obs_keys, "action"], dims + spec.shape[-1], hidden=algo.hidden)
    actor(env.fake_tensordict())  # materialise shapes
    loss = TD3Loss(
        actor,
        critic,
        action_spec=spec,
        policy_noise=algo.policy_noise,
        noise_clip=algo.noise_clip,
    )
    loss.make_value_estimator(gamma=algo.gamma)
    target = SoftUpdate(loss, tau=algo.tau)
    noise = AdditiveGaussianModule(
        spec, sigma_init=algo.explore_sigma, sigma_end=algo.explore_sigma, annealing_num_steps=1
    )
    policy = RandomPolicy(spec) if algo.random_policy else TensorDictSequential(actor, noise)
    actor_optim = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=algo.actor_lr)
    critic_optim = torch.optim.Adam(
        loss.qvalue_network_params.values(True, True), lr=algo.critic_lr
    )

    rb = TensorDictReplayBuffer(
        storage=LazyMemmapStorage(cfg.buffer.size, scratch_dir=run_dir / "buffer", existsok=True),
        batch_size=algo.batch_size,
    )
    if oracle:
        space = StateGoalSpace(env.observation_spec[GOAL_STATE].shape[-1])
        relabel = GoalRelabel(
            space,
            fractions=list(algo.relabel),
            pixels_key="achieved_goal",
            latent_key="achieved_goal",
            goal_key=GOAL_STATE,
        )
    else:
        relabel = GoalRelabel(
            vae,
            fractions=list(algo.relabel),
            metric=_value(algo.metric),
            reward=_value(algo.reward),
        )
    rb.append_transform(relabel)
    relabel.attach(rb)
    vae_loss = VAELoss(vae, beta=algo.beta) if vae is not None else None
    vae_optim = torch.optim.Adam(vae.parameters(), lr=algo.vae_lr) if vae is not None else None
    if ckpt:
        loss.load_state_dict(ckpt["loss"])
        actor_optim.load_state_dict(ckpt["actor_optim"])
        critic_optim.load_state_dict(ckpt["critic_optim"])
        if vae is not None:
            vae.load_state_dict(ckpt["vae"])
            vae_optim.load_state_dict(ckpt["vae_optim"])
        reopen_buffer(rb, run_dir / "buffer", ckpt["buffer"])
    pretrained = bool(ckpt and ckpt["vae_pretrained"]) or vae is None

    config, logger, recorder = open_run(cfg, run_dir, ckpt, frames)
    collector = builders.make_collector(
        cfg.collector,
        [lambda: env],
        policy,
        total_frames=max(cfg.total_frames - frames, 0),
        init_random_frames=max(algo.explore_frames - frames, 0),
        seed=cfg.seed + frames,
    )

    def train_vae(steps: int, warmup: bool = False) -> float:
        # KL warm-up: beta rises from 0 over the first half of pretraining; without it the
        # posterior collapses on small moving objects (measured on reacher, BENCHMARKS.md)
        value = float("nan")
        for i in range(steps):
            beta = algo.beta * min(1.0, 2.0 * i / steps) if warmup else algo.beta
            vae_loss.beta.fill_(beta)
            idx = torch.randint(len(rb), (algo.vae_batch_size,))
            batch = rb.storage[idx].select("pixels")
            out = vae_loss(batch)
            vae_optim.zero_grad()
            out["loss_vae"].backward()
            vae_optim.step()
            value = out["loss_vae"].item()
        return value

    def checkpoint() -> None:
        save_checkpoint(
            {
                "frames": frames,
                "loss": loss.state_dict(),
                "actor": actor.state_dict(),
                "actor_optim": actor_optim.state_dict(),
                "critic_optim": critic_optim.state_dict(),
                "vae": vae.state_dict() if vae is not None else None,
                "vae_optim": vae_optim.state_dict() if vae is not None else None,
                "vae_pretrained": pretrained,
                "buffer": buffer_state(rb),
                "wandb_id": getattr(getattr(logger, "experiment", None), "id", None),
                "config": config,
            },
            run_dir,
        )

    def run_eval() -> dict[str, float]:
        eval_policy = policy if algo.random_policy else actor
        result = evaluate_goals(
            eval_env,
            eval_policy,
            episodes=algo.eval_goals,
            max_steps=cfg.eval_max_steps,
            threshold=algo.success_threshold,
            seed=cfg.seed + 7,
        )
        if cfg.logger.video and result["frames"] is not None:
            recorder.video("eval/goal_video", result["frames"], step=frames)
        return result["metrics"]

    stats, logs, updates, finished = EpisodeStats(), {}, 0, False
    schedule = Schedule(cfg, recorder, run_eval, checkpoint, frames)
    try:
        with StopFlag() as stop:
            for data in collector:
                stats.update(data)
                rb.extend(data.reshape(-1))
                before, frames = frames, frames + data.numel()
                recorder.advance(data.numel())
                if not algo.random_policy and frames >= algo.explore_frames:
                    if not pretrained:
                        logs["loss/vae_pretrain"] = train_vae(algo.vae_pretrain_steps, True)
                        pretrained = True
                    elif vae is not None and crossed(before, frames, algo.vae_every):
                        logs["loss/vae"] = train_vae(algo.vae_steps)
                    for _ in range(algo.updates_per_batch):
                        out = loss(rb.sample())
                        updates += 1
                        update_actor = updates % algo.policy_delay == 0
                        # the actor loss reads the critic (detached): both backward passes run
                        # before either optimiser changes weights in place
                        total = out["loss_qvalue"]
                        if update_actor:
                            total = total + out["loss_actor"]
                        critic_optim.zero_grad()
                        actor_optim.zero_grad()
                        total.backward()
                        critic_optim.step()
                        if update_actor:
                            actor_optim.step()
                            target.step()
                    logs["loss/qvalue"] = out["loss_qvalue"].item()
                    logs["loss/actor"] = out["loss_actor"].item()
                schedule.after_batch(before, frames, lambda: {**logs, **stats.pop()})
                if stop.requested:
                    break
            finished = schedule.finish(frames)
    finally:
        collector.shutdown()
        plot = recorder.close(title=run_dir.name)
    return run_summary(
        run_dir,
        frames=frames,
        buffer_size=len(rb),
        finished=finished,
        last_eval=schedule.last_eval,
        plot=plot,
    )


def load_goal_image(path: str | Path, size: int) -> torch.Tensor:
    """Read a goal image file as uint8 (size, size, 3); a clear error if it cannot be used."""
    import imageio.v2 as imageio

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"goal_image={str(path)!r} is not a file.")
    try:
        image = imageio.imread(path)
    except Exception as err:  # imageio raises many types for undecodable files
        raise ValueError(f"goal_image={str(path)!r} could not be read as an image: {err}") from err
    image = torch.as_tensor(image)
    if image.ndim == 2:
        image = image.unsqueeze(-1).expand(*image.shape, 3)
    if image.ndim != 3 or image.shape[-1] not in (3, 4):
        raise ValueError(
            f"goal_image={str(path)!r} has shape {tuple(image.shape)}; expected H x W x 3."
        )
    image = image[..., :3]
    if tuple(image.shape[:2]) != (size, size):
        raise ValueError(
            f"goal_image={str(path)!r} is {image.shape[1]}x{image.shape[0]} pixels; "
            f"this run's env renders {size}x{size}."
        )
    if image.dtype != torch.uint8:
        raise ValueError(f"goal_image={str(path)!r} has dtype {image.dtype}; expected 8-bit RGB.")
    return image.contiguous()


@torch.no_grad()
def reach_goal_image(run_dir: str | Path, goal_image: str | Path, *, episodes: int = 1) -> dict:
    """Load a trained RIG run and try to reach the goal shown in an image file.

    Returns:
        The final latent distance to the goal (and the true distance where the env knows the
        goal's position, which it does not for a user's image), plus the video path.
    """
    from reverie.pipeline.recorder import write_video

    run_dir = Path(run_dir)
    cfg = OmegaConf.load(run_dir / "config.yaml")
    if _value(cfg.algo.reward) == "state":
        raise ValueError(f"{run_dir} is an oracle run on true states; it cannot read goal images.")
    image = load_goal_image(goal_image, int(cfg.env.size))
    ckpt = load_checkpoint(run_dir)
    vae = VAE(size=int(cfg.env.size), latent_dim=cfg.algo.latent_dim, depth=cfg.algo.vae_depth)
    vae.load_state_dict(ckpt["vae"])
    env, obs_keys, sampler = build_rig_agent(cfg, vae, seed=cfg.seed + 2_000_003, eval_mode=True)
    spec = env.full_action_spec["action"]
    dims = sum(env.observation_spec[k].shape[-1] for k in obs_keys)
    actor = make_goal_actor(spec, obs_keys, dims, hidden=cfg.algo.hidden)
    actor(env.fake_tensordict())
    actor.load_state_dict(ckpt["actor"])
    sampler.set_goal_image(image)
    dists, clips = [], []
    for _ in range(episodes):
        ro = env.rollout(cfg.eval_max_steps, actor, break_when_any_done=True)
        last = ro[-1]["next"]
        dists.append(float((last["latent"] - last["goal", "latent"]).norm()))
        goal = image.expand_as(ro["next", "pixels"])
        clips.append(torch.cat([ro["next", "pixels"], goal], dim=-2))
    video = write_video(torch.cat(clips), run_dir / "videos" / "goal_image_eval.mp4")
    return {"final_latent_distance": sum(dists) / len(dists), "video": str(video)}
