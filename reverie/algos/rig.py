"""RIG's training loop: explore, pretrain the VAE, then goal-conditioned TD3 with relabeling.

The same loop runs the paper's comparisons by configuration: ``her`` (future relabeling only),
``pixel_mse`` (pixel-distance reward), ``state`` (the oracle on true states) and a random policy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import torch
from omegaconf import DictConfig
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.envs.utils import RandomPolicy
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import TD3Loss

from reverie._shim import buffer_state, reopen_buffer, storage_column
from reverie.data.goal_pools import SkewedGoalPool, replay_goal_pool
from reverie.losses.td3 import ForeachSoftUpdate, LeanTD3Loss
from reverie.losses.vae import VAELoss, kl_per_dim
from reverie.modules.actor_critic import make_goal_actor, make_goal_critic
from reverie.modules.vae import VAE
from reverie.pipeline import builders
from reverie.pipeline.checkpoint import load_checkpoint, save_checkpoint
from reverie.pipeline.config import (
    LatentCache,
    LatentMetric,
    RIGConfig,
    RIGReward,
    choice,
    load_run_config,
)
from reverie.pipeline.evaluate import eval_seed, evaluate_goals
from reverie.pipeline.recorder import EpisodeStats
from reverie.pipeline.runs import (
    Schedule,
    StopFlag,
    close_collector,
    crossed,
    open_run,
    run_summary,
    start_run,
    watch_workers,
)
from reverie.transforms.goals import GoalRelabel, StateGoalSpace
from reverie.transforms.latent import LatentGoalSampler, VAEEncode
from reverie.transforms.rewards import LatentDistanceReward

__all__ = [
    "train_rig",
    "build_rig_agent",
    "build_vae",
    "build_vae_loss",
    "replay_goal_pool",
    "evaluate_rig_run",
    "draw_goal_images",
    "vae_images",
    "fit_vae",
    "fit_vae_with",
    "build_td3",
    "TD3Parts",
    "td3_update",
    "sample_columns",
    "latent_spread",
    "collapsed",
    "load_goal_image",
    "reach_goal_image",
]

GOAL_STATE = ("goal", "state")
LATENT_VERSION = "latent_version"
GOAL_PIXELS = (("goal", "pixels"), ("next", "goal", "pixels"))
GOAL_IMAGES_SEED = 7919  # offset of the env seed that draws algo.vae_goal_images


def build_vae(cfg: DictConfig) -> VAE | None:
    """The run's VAE, untrained, sized by ``cfg.env.size`` and the ``algo`` node.

    Returns ``None`` for the state oracle (``algo.reward=state``), which has no VAE.
    """
    algo = cfg.algo
    if algo.reward == RIGReward.state:
        return None
    return VAE(
        size=int(cfg.env.size),
        latent_dim=algo.latent_dim,
        depth=algo.vae_depth,
        blur=algo.get("vae_blur", 0.0),  # runs from before the key have no blur
    )


def build_vae_loss(algo: DictConfig, vae: VAE) -> VAELoss:
    """The loss that trains ``vae``, weighted by the ``algo`` node's keys."""
    return VAELoss(
        vae,
        beta=algo.beta,
        free_bits=algo.free_bits,
        # a run saved before the keys existed ran without the term
        isometry=algo.get("vae_isometry", 0.0),
        isometry_blur=algo.get("vae_isometry_blur", RIGConfig.vae_isometry_blur),
    )


def build_rig_agent(cfg: DictConfig, vae: VAE | None, *, seed: int, eval_mode: bool):
    """The env with RIG's transforms and the keys the agent reads.

    Returns:
        ``(env, obs_keys, sampler)``: the transformed env (true goals are sampled by the env;
        pixels, latents and goals per the algo), the actor's input keys and the goal sampler
        (None for the oracle).
    """
    algo = cfg.algo
    base = builders.make_env(cfg.env, seed=seed)
    if algo.reward == RIGReward.state:
        return base, ["state", GOAL_STATE], None
    sampler = LatentGoalSampler(vae, mode="image" if eval_mode else "prior")
    var_keys = ["latent_var"] if algo.metric == LatentMetric.mahalanobis else None
    reward = LatentDistanceReward(
        metric=choice(algo.metric), var_key="latent_var" if var_keys else None
    )
    # the goal image is encoded once per episode by the sampler, not at every step
    encode = VAEEncode(vae, in_keys=["pixels"], var_keys=var_keys, version_key=LATENT_VERSION)
    env = base.append_transform(Compose(encode, sampler, reward))
    return env, ["latent", ("goal", "latent")], sampler


def evaluate_rig_run(cfg: DictConfig, env, policy) -> dict[str, Any]:
    """:func:`evaluate_goals` under a RIG run's own settings.

    Reads ``cfg.algo.eval_goals``, ``cfg.eval_max_steps`` and ``cfg.algo.success_threshold``,
    and faces the goals of ``cfg.seed + 7``, the same at every evaluation of the run.
    """
    algo = cfg.algo
    return evaluate_goals(
        env,
        policy,
        episodes=algo.eval_goals,
        max_steps=cfg.eval_max_steps,
        threshold=algo.success_threshold,
        seed=cfg.seed + 7,
    )


class TD3Parts(NamedTuple):
    """RIG's TD3 learner: the actor, its loss, the target updater and the two optimisers."""

    actor: TensorDictSequential
    loss: LeanTD3Loss
    target: ForeachSoftUpdate
    actor_optim: torch.optim.Optimizer
    critic_optim: torch.optim.Optimizer


def build_td3(algo: DictConfig, env, obs_keys: Sequence[NestedKey]) -> TD3Parts:
    """Goal-conditioned TD3 on ``obs_keys`` of ``env``, sized by the ``algo`` node.

    TD3Loss's losses are computed on plain tensors (:class:`LeanTD3Loss`), the target update is
    one foreach call and Adam is fused: the same updates as TD3Loss, SoftUpdate and Adam, in
    less time per step on CPU (BENCHMARKS.md, issue 13).
    """
    spec = env.full_action_spec["action"]
    dims = sum(env.observation_spec[k].shape[-1] for k in obs_keys)
    actor = make_goal_actor(spec, obs_keys, dims, hidden=algo.hidden)
    critic = make_goal_critic([*obs_keys, "action"], dims + spec.shape[-1], hidden=algo.hidden)
    actor(env.fake_tensordict())  # materialise shapes
    loss = LeanTD3Loss(
        actor,
        critic,
        action_spec=spec,
        policy_noise=algo.policy_noise,
        noise_clip=algo.noise_clip,
    )
    loss.make_value_estimator(gamma=algo.gamma)
    return TD3Parts(
        actor=actor,
        loss=loss,
        target=ForeachSoftUpdate(loss, tau=algo.tau),
        actor_optim=builders.make_optimizer(
            algo.actor_optim, loss.actor_network_params.values(True, True), fused=True
        ),
        critic_optim=builders.make_optimizer(
            algo.critic_optim, loss.qvalue_network_params.values(True, True), fused=True
        ),
    )


def _relabeler(algo: DictConfig, env, vae: VAE | None) -> GoalRelabel:
    """The replay's goal relabeling: on true goal states for the oracle, on latents otherwise."""
    if vae is None:
        space = StateGoalSpace(env.observation_spec[GOAL_STATE].shape[-1])
        return GoalRelabel(
            space,
            fractions=list(algo.relabel),
            pixels_key="achieved_goal",
            latent_key="achieved_goal",
            goal_key=GOAL_STATE,
            reward_scale=algo.reward_scale,
        )
    return GoalRelabel(
        vae,
        fractions=list(algo.relabel),
        metric=choice(algo.metric),
        reward=choice(algo.reward),
        cache=choice(algo.latent_cache) != "off",
        version_key=LATENT_VERSION,
        var_key="latent_var",
        reward_scale=algo.reward_scale,
    )


def _goal_pool(algo, rb, vae, relabel: GoalRelabel, *, seed: int):
    """The training sampler's pool of seen frames for ``algo.train_goals``, or ``None`` (prior)."""
    # a run saved before the key existed drew its goals from the prior
    mode = choice(algo.get("train_goals", "prior"))
    if mode == "replay":
        return replay_goal_pool(rb, seed=seed)
    if mode == "skew":
        return SkewedGoalPool(
            rb,
            vae,
            alpha=algo.goal_skew,
            neighbours=algo.goal_skew_neighbours,
            seed=seed,
            latent_key=relabel.latent_key,
            refresh=relabel.refresh,
        )
    return None


def _restore(ckpt: dict, td3: TD3Parts, vae, vae_optim, rb, buffer_dir: Path) -> None:
    """Load a checkpoint's learner, VAE and replay buffer (the rest is read where it is used)."""
    td3.loss.load_state_dict(ckpt["loss"])
    td3.actor_optim.load_state_dict(ckpt["actor_optim"])
    td3.critic_optim.load_state_dict(ckpt["critic_optim"])
    if vae is not None:
        vae.load_state_dict(ckpt["vae"])
        vae_optim.load_state_dict(ckpt["vae_optim"])
        vae.version = int(ckpt["vae_version"])
    reopen_buffer(rb, buffer_dir, ckpt["buffer"])


def draw_goal_images(cfg: DictConfig, n: int, seed: int) -> torch.Tensor:
    """``n`` goal images of ``cfg.env``'s goal distribution, one per reset of a fresh env.

    This is rlkit's oracle VAE dataset: images of the states the env draws as goals, not of
    where exploration goes. On Jaco, random exploration keeps the arm near its start; a VAE
    fitted to goal images places their hand to about 0.1 m (``benchmarks/jaco_cameras.py``),
    though in RIG's loop that did not bring the hand nearer its goals (BENCHMARKS.md).

    Raises:
        ValueError: when the env gives no goal images (``env.goals`` is off).

    Example:
        >>> from reverie.pipeline.cli import compose_run_config
        >>> cfg = compose_run_config(["recipe=rig_reacher", "env.size=32"])
        >>> draw_goal_images(cfg, 3, seed=0).shape
        torch.Size([3, 32, 32, 3])
    """
    env = builders.make_env(cfg.env, seed=seed)
    try:
        td = env.reset()
        if ("goal", "pixels") not in td.keys(True):
            raise ValueError(
                f"algo.vae_goal_images={n} needs goal images from the env; env "
                f"{cfg.env.name!r} gives none (set env.goals=true)."
            )
        out = [td["goal", "pixels"]] + [env.reset()["goal", "pixels"] for _ in range(n - 1)]
    finally:
        env.close()
    return torch.stack(out)


def vae_images(rb, goal_images: torch.Tensor | None = None) -> Callable[[int], TensorDictBase]:
    """The VAE's batches: ``images(n)`` draws ``n`` stored ``pixels`` from the replay ``rb``.

    With ``goal_images`` (uint8, ``(N, H, W, 3)``), the first ``n // 2`` rows of every batch
    are drawn from them instead.
    """

    def images(n: int) -> TensorDictBase:
        out = rb.storage[torch.randint(len(rb), (n,))].select("pixels")
        if goal_images is not None:
            k = n // 2
            out["pixels"][:k] = goal_images[torch.randint(len(goal_images), (k,))]
        return out

    return images


def _vae_round(
    algo: DictConfig,
    vae_loss,
    vae_optim,
    rb,
    steps: int,
    *,
    beta: float,
    warmup: bool,
    goal_images: torch.Tensor | None = None,
) -> dict[str, float]:
    """One :func:`fit_vae` round on :func:`vae_images`' batches, as log entries."""
    images = vae_images(rb, goal_images)
    fit = fit_vae_with(algo, vae_loss, vae_optim, images, steps, beta=beta, warmup=warmup)
    logs = {"train/vae_restarts": fit["restarts"], "train/vae_active_dims": fit["active"]}
    logs["train/vae_beta"] = fit["beta"]
    logs.update({f"train/vae_spread_{d}": float(v) for d, v in enumerate(fit["spread"])})
    logs.update({f"train/vae_kl_{d}": float(v) for d, v in enumerate(fit["kl_per_dim"])})
    return {**logs, "loss/vae": fit["loss"], "loss/vae_isometry": fit["loss_isometry"]}


def _td3_round(td3: TD3Parts, rb, batch_keys, n: int, updates: int, algo, logs: dict) -> int:
    """``n`` TD3 updates from the replay, the actor and target every ``algo.policy_delay``th.

    Returns the update counter after them; the last losses go into ``logs``.
    """
    for _ in range(n):
        update_actor = updates % algo.policy_delay == 0
        batch = sample_columns(rb, batch_keys)
        actor_optim = td3.actor_optim if update_actor else None
        q, act = td3_update(td3.loss, batch, td3.critic_optim, actor_optim)
        updates += 1
        if update_actor:
            td3.target.step()
            logs["loss/actor"] = act
        logs["loss/qvalue"] = q
    return updates


def train_rig(
    cfg: DictConfig, run_dir: str | Path, *, agent: Callable | None = None
) -> dict[str, Any]:
    """Train a RIG-family recipe into ``run_dir`` (resumable like every run).

    Args:
        cfg: the composed run config.
        run_dir: the run folder.
        agent: builds the training and evaluation envs and the actor's input keys, with
            :func:`build_rig_agent`'s signature and returns (the default). A seam for studies of
            what the actor sees, e.g. ``benchmarks/rig_ceiling.py``.
    """
    run_dir, algo = Path(run_dir), cfg.algo
    agent = agent or build_rig_agent
    ckpt, frames = start_run(cfg)
    vae = build_vae(cfg)

    env, obs_keys, train_sampler = agent(cfg, vae, seed=cfg.seed + frames, eval_mode=False)
    eval_env, _, _ = agent(cfg, vae, seed=eval_seed(cfg.seed), eval_mode=True)
    td3 = build_td3(algo, env, obs_keys)
    actor, loss = td3.actor, td3.loss
    spec = env.full_action_spec["action"]
    noise = AdditiveGaussianModule(
        spec, sigma_init=algo.explore_sigma, sigma_end=algo.explore_sigma, annealing_num_steps=1
    )
    policy = RandomPolicy(spec) if algo.random_policy else TensorDictSequential(actor, noise)

    builders.check_buffer_room(env.fake_tensordict(), cfg.buffer.size, run_dir / "buffer")
    rb = TensorDictReplayBuffer(
        storage=LazyMemmapStorage(cfg.buffer.size, scratch_dir=run_dir / "buffer", existsok=True),
        batch_size=algo.batch_size,
    )
    relabel = _relabeler(algo, env, vae)
    rb.append_transform(relabel)
    relabel.attach(rb)
    if train_sampler is not None:
        pool = _goal_pool(algo, rb, vae, relabel, seed=cfg.seed + frames)
        if pool is not None:
            train_sampler.mode = "replay"
            train_sampler.set_goal_pool(pool)
    # what the update reads; with the latent cache, the stored images stay on disk
    batch_keys = list(dict.fromkeys([*loss.in_keys, *relabel.batch_keys]))
    vae_loss = build_vae_loss(algo, vae) if vae is not None else None
    # every VAE step bumps vae.version: the cached latents it made stale are re-encoded
    vae_optim = (
        vae.track(builders.make_optimizer(algo.vae_optim, vae.parameters())) if vae else None
    )
    if ckpt:
        _restore(ckpt, td3, vae, vae_optim, rb, run_dir / "buffer")
    pretrained = bool(ckpt and ckpt["vae_pretrained"]) or vae is None
    vae_beta = float(ckpt["vae_beta"]) if ckpt else float(algo.beta)

    config, logger, recorder = open_run(cfg, run_dir, ckpt, frames)
    collector = builders.make_collector(
        cfg.collector,
        [lambda: env],
        policy,
        total_frames=max(cfg.total_frames - frames, 0),
        init_random_frames=max(algo.explore_frames - frames, 0),
        seed=cfg.seed + frames,
    )

    # the env's goal distribution for the VAE (rlkit's oracle dataset), drawn again on resume
    goal_images = (
        draw_goal_images(cfg, algo.vae_goal_images, seed=cfg.seed + GOAL_IMAGES_SEED)
        if vae is not None and algo.vae_goal_images > 0 and not algo.random_policy
        else None
    )

    def train_vae(steps: int, warmup: bool = False) -> dict[str, float]:
        nonlocal vae_beta
        logs = _vae_round(
            algo, vae_loss, vae_optim, rb, steps, beta=vae_beta, warmup=warmup,
            goal_images=goal_images,
        )  # fmt: skip
        vae_beta = logs["train/vae_beta"]  # a beta the guard lowered stays lowered for fine-tuning
        return logs

    def refresh() -> None:
        # bulk: one batched pass over the stale rows now, instead of small ones when sampled
        if algo.latent_cache == LatentCache.bulk:
            relabel.refresh()

    def checkpoint() -> None:
        save_checkpoint(
            {
                "frames": frames,
                "loss": loss.state_dict(),
                "actor": actor.state_dict(),
                "actor_optim": td3.actor_optim.state_dict(),
                "critic_optim": td3.critic_optim.state_dict(),
                "vae": vae.state_dict() if vae is not None else None,
                "vae_optim": vae_optim.state_dict() if vae is not None else None,
                "vae_pretrained": pretrained,
                "vae_version": vae.version if vae is not None else 0,
                "vae_beta": vae_beta,
                "buffer": buffer_state(rb),
                "wandb_id": getattr(getattr(logger, "experiment", None), "id", None),
                "config": config,
            },
            run_dir,
        )

    def run_eval() -> dict[str, float]:
        result = evaluate_rig_run(cfg, eval_env, policy if algo.random_policy else actor)
        if cfg.logger.video and result["frames"] is not None:
            recorder.video("eval/goal_video", result["frames"], step=frames)
        return result["metrics"]

    stats, logs, updates, finished, owed = EpisodeStats(), {}, 0, False, 0.0
    schedule = Schedule(cfg, recorder, run_eval, checkpoint, frames, run_dir)
    try:
        with StopFlag() as stop:
            for data in watch_workers(collector, schedule.where):
                stats.update(data)
                # the env's goal images are for evaluation; replay relabels from latents
                rb.extend(data.reshape(-1).exclude(*GOAL_PIXELS))
                before, frames = frames, frames + data.numel()
                recorder.advance(data.numel())
                if not algo.random_policy and frames >= algo.explore_frames:
                    if not pretrained:
                        logs.update(train_vae(algo.vae_pretrain_steps, True))
                        logs["loss/vae_pretrain"] = logs.pop("loss/vae")
                        pretrained = True
                        refresh()
                    elif vae is not None and crossed(before, frames, algo.vae_every):
                        logs.update(train_vae(algo.vae_steps))
                        refresh()
                    # utd updates per env step; a fractional utd carries its remainder over
                    owed += algo.utd * data.numel()
                    updates = _td3_round(td3, rb, batch_keys, int(owed), updates, algo, logs)
                    owed -= int(owed)
                schedule.check(logs, frames)  # a NaN stops the run before a checkpoint
                schedule.after_batch(before, frames, lambda: {**logs, **stats.pop()})
                if stop.requested:
                    break
            finished = schedule.finish(frames)
    finally:
        close_collector(collector)
        plot = recorder.close(title=run_dir.name)
    return run_summary(
        run_dir,
        frames=frames,
        buffer_size=len(rb),
        finished=finished,
        last_eval=schedule.last_eval,
        plot=plot,
    )


def sample_columns(rb: TensorDictReplayBuffer, keys: Sequence[NestedKey]) -> TensorDictBase:
    """``rb.sample()`` that gathers only ``keys`` from storage, then runs the buffer's transforms.

    The indices are drawn by the buffer's own sampler, as ``rb.sample()`` draws them, and set
    under ``index``. Entries not in ``keys`` (the uint8 images, most of a row's bytes, when the
    latent cache is on) are not read: gathering all of a sampled batch's entries from the
    memmap cost the RIG recipe most of its sampling time.

    Raises:
        ValueError: when the sampler returns more than indices (priorities), which this drops.
    """
    index, info = rb.sampler.sample(rb.storage, rb.batch_size)
    if info:
        raise ValueError(f"sample_columns needs a plain sampler, got info {sorted(info)}.")
    columns = {key: storage_column(rb, key)[index] for key in keys if key != "index"}
    batch = TensorDict(columns, batch_size=index.shape)
    batch.set("index", index)
    return rb.transform(batch)


def td3_update(
    loss: TD3Loss,
    batch: TensorDictBase,
    critic_optim: torch.optim.Optimizer,
    actor_optim: torch.optim.Optimizer | None,
) -> tuple[float, float | None]:
    """One TD3 step: the critic always, the actor (delayed) when ``actor_optim`` is given.

    The actor's loss is only computed on the steps that use it (TD3Loss's ``forward`` computes
    both every time), which makes the update about a fifth cheaper on CPU. The actor loss reads
    the critic detached: both backward passes run before either optimiser changes weights.

    Returns:
        The critic loss and the actor loss (None on critic-only steps), as floats.
    """
    loss_q, _ = loss.value_loss(batch)
    total = loss_q
    loss_a = None
    if actor_optim is not None:
        loss_a, _ = loss.actor_loss(batch)
        total = total + loss_a
        actor_optim.zero_grad()
    critic_optim.zero_grad()
    total.backward()
    critic_optim.step()
    if actor_optim is not None:
        actor_optim.step()
    return loss_q.item(), None if loss_a is None else loss_a.item()


COLLAPSE_ACTIONS = ("reinit", "warmup")
#: The KL (nats) below which a latent dimension counts as collapsed (``algo.collapse_kl``):
#: by default none, so the spread alone decides. A KL criterion (0.1) tells a slow start
#: from a collapse, but in the loop the spread's restart at a lower beta gave Jaco a usable
#: latent where leaving the slow start alone did not (BENCHMARKS.md).
COLLAPSE_KL = math.inf


def fit_vae_with(
    algo: DictConfig,
    vae_loss: VAELoss,
    optim: torch.optim.Optimizer,
    images: Callable[[int], TensorDictBase],
    steps: int,
    *,
    beta: float,
    warmup: bool,
) -> dict[str, Any]:
    """:func:`fit_vae` with the batch size and the collapse guard's keys of the ``algo`` node."""
    return fit_vae(
        vae_loss,
        optim,
        images,
        steps,
        beta=beta,
        batch_size=algo.vae_batch_size,
        warmup=warmup,
        threshold=algo.collapse_threshold,
        # a run saved before the key existed gets the default, which is how it ran
        kl_threshold=algo.get("collapse_kl", COLLAPSE_KL),
        check_every=algo.collapse_check_every,
        action=choice(algo.collapse_action),
        decay=algo.collapse_beta_decay,
    )


@torch.no_grad()
def latent_spread(vae: VAE, pixels: torch.Tensor) -> torch.Tensor:
    """Each latent dimension's spread: the std over ``pixels`` of its posterior mean."""
    return vae.encode(pixels)[0].flatten(0, -2).std(0)


def collapsed(vae: VAE, pixels: torch.Tensor, threshold: float, kl_threshold: float) -> bool:
    """Whether the posterior has collapsed onto the prior on ``pixels``.

    It has when no latent dimension is alive. A dimension is alive when its spread (the std of
    its posterior mean over the images) exceeds ``threshold``, or its KL from the prior
    exceeds ``kl_threshold`` (``inf``: the spread alone decides). A collapsed posterior is the
    prior for every image: a spread near 0 and a KL near 0. On Jaco's frames a fresh VAE
    first spreads little too, about 0.02 for up to 1400 steps, but with a narrow posterior
    (std about 0.05, KL 2.5-5 nats per dimension), and then spreads by itself
    (BENCHMARKS.md). A finite ``kl_threshold`` tells the two apart.
    """
    with torch.no_grad():
        mean, var = vae.encode(pixels)
        spread = mean.flatten(0, -2).std(0)
        kl = kl_per_dim(mean, var)
    return not bool(((spread > threshold) | (kl > kl_threshold)).any())


def fit_vae(
    vae_loss: VAELoss,
    optim: torch.optim.Optimizer,
    images: Callable[[int], TensorDictBase],
    steps: int,
    *,
    beta: float,
    batch_size: int = 64,
    warmup: bool = False,
    threshold: float = 0.05,
    kl_threshold: float = COLLAPSE_KL,
    check_every: int = 100,
    max_restarts: int = 3,
    action: str = "reinit",
    decay: float = 0.1,
) -> dict[str, Any]:
    """Train the VAE of ``vae_loss`` for ``steps`` steps, guarded against posterior collapse.

    KL warm-up (``warmup``): beta rises from 0 over the first half of the steps. Every
    ``check_every`` steps at full beta the guard encodes 256 images and measures each latent
    dimension's spread and KL. When no dimension's spread exceeds ``threshold`` and none's KL
    exceeds ``kl_threshold`` (every image encodes as the prior: the posterior has collapsed,
    :func:`collapsed`) it acts, at most ``max_restarts`` times, and the round gets its
    ``steps`` again. Each time it multiplies beta by ``decay``
    and restarts the KL warm-up; with ``"reinit"`` it first re-initialises the VAE's weights
    and the optimiser state. On real reacher frames a restarted warm-up at the same beta, or at
    half of it, collapsed again on every seed (BENCHMARKS.md), hence the lower beta: the KL
    weight itself is what the arm's few pixels cannot pay for.

    Args:
        vae_loss: the :class:`~reverie.losses.vae.VAELoss` (its ``beta`` buffer is driven here).
        optim: the optimiser of the VAE's parameters.
        images: ``images(n)`` returns a TensorDict of ``n`` uint8 images under ``pixels``.
        steps: optimiser steps in the round.
        beta: the KL weight after warm-up.
        batch_size: images per step.
        warmup: ramp beta up from 0 (pretraining).
        threshold: the spread below which a dimension counts as collapsed (0: no guard).
        kl_threshold: the KL (nats) below which a dimension counts as collapsed; ``inf``
            (the default) judges by the spread alone.
        check_every: steps between checks.
        max_restarts: the most times the guard acts in one round.
        action: ``"reinit"`` or ``"warmup"``.
        decay: the factor on beta at each restart.

    Returns:
        ``loss`` and ``loss_isometry`` (last step), ``kl_per_dim`` and ``spread`` (per
        dimension, at the end), ``active`` (dimensions with spread above ``threshold``),
        ``restarts`` and ``beta`` (the KL weight the round ended with).
    """
    if action not in COLLAPSE_ACTIONS:
        raise ValueError(f"collapse action must be one of {COLLAPSE_ACTIONS}, got {action!r}.")
    vae = vae_loss.vae
    ramp = steps // 2 if warmup else 0
    start, total, restarts, i, out = 0, steps, 0, 0, None
    while i < total:
        target = beta * decay**restarts
        vae_loss.beta.fill_(target * min(1.0, (i - start) / ramp) if ramp else target)
        out = vae_loss(images(batch_size))
        optim.zero_grad()
        out["loss_vae"].backward()
        optim.step()
        i += 1
        # a fresh or warming-up VAE spreads little too: judge only at full beta
        settled = i - start >= max(ramp, check_every)
        check = threshold > 0 and settled and i % check_every == 0 and restarts < max_restarts
        if check and collapsed(vae, images(256)["pixels"], threshold, kl_threshold):
            restarts += 1
            if action == "reinit":
                for module in vae.modules():
                    if module is not vae and hasattr(module, "reset_parameters"):
                        module.reset_parameters()
                optim.state.clear()
                vae.bump()
            start, total = i, i + steps
            ramp = max(steps // 2, check_every)
    spread = latent_spread(vae, images(256)["pixels"])
    return {
        "loss": out["loss_vae"].item(),
        "loss_isometry": out["loss_isometry"].item(),
        "kl_per_dim": out["kl_per_dim"],
        "spread": spread,
        "active": int((spread > threshold).sum()),
        "restarts": restarts,
        "beta": beta * decay**restarts,
    }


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
def reach_goal_image(
    run_dir: str | Path,
    goal_image: str | Path,
    *,
    episodes: int = 1,
    cfg: DictConfig | None = None,
    ckpt: dict | None = None,
) -> dict:
    """Load a trained RIG run and try to reach the goal shown in an image file.

    Args:
        run_dir: the run folder.
        goal_image: the image file (the run's size, RGB).
        episodes: how many episodes.
        cfg: the run's config with evaluation overrides (default: its ``config.yaml``).
        ckpt: a checkpoint of the run (default: its last).

    Returns:
        ``final_latent_distance`` to the goal image's encoding (mean over episodes),
        ``final_achieved_goal`` (the true achieved position, e.g. the fingertip, at the end of
        each episode: compare it with the pose a goal image was rendered from) and ``video``.
    """
    from reverie.pipeline.recorder import write_video

    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir) if cfg is None else cfg
    if cfg.algo.reward == RIGReward.state:
        raise ValueError(f"{run_dir} is an oracle run on true states; it cannot read goal images.")
    image = load_goal_image(goal_image, int(cfg.env.size))
    ckpt = load_checkpoint(run_dir) if ckpt is None else ckpt
    vae = build_vae(cfg)
    vae.load_state_dict(ckpt["vae"])
    env, obs_keys, sampler = build_rig_agent(cfg, vae, seed=cfg.seed + 2_000_003, eval_mode=True)
    spec = env.full_action_spec["action"]
    dims = sum(env.observation_spec[k].shape[-1] for k in obs_keys)
    actor = make_goal_actor(spec, obs_keys, dims, hidden=cfg.algo.hidden)
    actor(env.fake_tensordict())
    actor.load_state_dict(ckpt["actor"])
    sampler.set_goal_image(image)
    dists, clips, achieved = [], [], []
    for _ in range(episodes):
        ro = env.rollout(cfg.eval_max_steps, actor, break_when_any_done=True)
        last = ro[-1]["next"]
        dists.append(float((last["latent"] - last["goal", "latent"]).norm()))
        if "achieved_goal" in last.keys():
            achieved.append(last["achieved_goal"].tolist())
        goal = image.expand_as(ro["next", "pixels"])
        clips.append(torch.cat([ro["next", "pixels"], goal], dim=-2))
    video = write_video(torch.cat(clips), run_dir / "videos" / "goal_image_eval.mp4")
    return {
        "final_latent_distance": sum(dists) / len(dists),
        "final_achieved_goal": achieved,
        "video": str(video),
    }
