"""The world-model family: DreamerV3 on the env's reward, or Dreamer with adversarial imitation.

One update, in order (the thesis's Algorithm 2 when ``algo.reward == "ail"``):

1. sample ``batch_size`` chunks of ``batch_length`` steps of the agent's own replay;
2. world model: torchrl's ``DreamerV3ModelLoss``, backward, step;
3. imagine ``horizon`` steps from every posterior state with the actor;
4. reward the imagined states: the model's reward head (plain Dreamer), or
   ``DiscriminatorReward`` (AIL) after a discriminator step on expert posterior states against
   imagined states;
5. actor and critic: :class:`~reverie.losses.dreamer.DreamerBehaviourLoss`, backward, step,
   slow-critic EMA.

With adversarial imitation the env's reward never reaches the learner: it is zeroed before
the transitions are stored, and the reward head is not trained.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import InitTracker

from reverie._shim import buffer_state, reopen_buffer
from reverie.data.demos import run_demonstrations
from reverie.data.sequences import SequenceSampler
from reverie.losses.ail import DiscriminatorLoss
from reverie.losses.dreamer import DreamerBehaviourLoss, WorldModelReward, make_world_model_loss
from reverie.modules.discriminator import make_discriminator
from reverie.modules.world_model import (
    RecurrentWorldModelPolicy,
    WorldModel,
    WorldModelPolicy,
    make_dreamer_actor,
    make_dreamer_critic,
    rssm_state_primer,
)
from reverie.pipeline import builders
from reverie.pipeline.checkpoint import save_checkpoint
from reverie.pipeline.config import DiscHead, DreamerReward, choice
from reverie.pipeline.evaluate import (
    eval_seed,
    evaluate_crafter_run,
    write_achievement_table,
)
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
from reverie.transforms.rewards import DiscriminatorReward

__all__ = [
    "train_dreamer",
    "make_eval_env",
    "DreamerParts",
    "build_dreamer",
    "dreamer_update",
    "expert_sequences",
    "expert_chunks",
    "discriminator_negatives",
]

# what the replay buffer keeps of a transition: each frame once, as the next frame
STORED = ["action", "is_init", ("next", "pixels"), ("next", "reward"), ("next", "terminated")]
STORED += [("next", "done")]


def _env(cfg: DictConfig, seed: int, *, single: bool = False):
    env_cfg = cfg.env
    if single:  # evaluation steps one env, for per-episode metrics and videos
        env_cfg = OmegaConf.merge(env_cfg, {"num_envs": None})
    return builders.make_env(env_cfg, seed=seed, transforms=[InitTracker()])


def _collect_env(env_cfg: dict, seed: int, state: tuple[int, int, int]):
    """A collection env: ``InitTracker`` and the policy's model-state primer (picklable)."""
    return builders.make_env(
        env_cfg, seed=seed, transforms=[InitTracker(), rssm_state_primer(*state)]
    )


def replay_streams(cfg: DictConfig) -> int:
    """The replay's interleaved streams: one per env of each collector worker."""
    return int(cfg.collector.workers) * int(cfg.env.get("num_envs") or 1)


def time_major(data: TensorDict) -> TensorDict:
    """A collected batch as flat time-major rows: row ``t * S + s`` is step ``t`` of stream ``s``.

    The batch is ``(steps,)`` from one env, ``(envs, steps)`` from a batched env, and
    ``(workers, steps)`` or ``(workers, envs, steps)`` with the workers stacked; every leading
    dimension is a stream, as :func:`replay_streams` counts them.

    Example:
        >>> import torch
        >>> batch = TensorDict(step=torch.arange(6).reshape(2, 3), batch_size=[2, 3])
        >>> time_major(batch)["step"].tolist()  # two streams of 3 steps, interleaved
        [0, 3, 1, 4, 2, 5]
    """
    if data.ndim == 1:
        return data
    return data.reshape(-1, data.shape[-1]).transpose(0, 1).contiguous().reshape(-1)


def collect_env_factories(cfg: DictConfig, wm: WorldModel, seed: int) -> list:
    """One picklable env builder per collector worker, each with the policy's state primer."""
    state = (wm.size.deter, wm.size.stoch * wm.size.classes, wm.num_actions)
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True, enum_to_str=True)
    return [
        functools.partial(_collect_env, env_cfg, seed, state)
        for _ in range(int(cfg.collector.workers))
    ]


def make_eval_env(cfg: DictConfig):
    """The evaluation env of a dreamer run: one Crafter world on the run's evaluation seed."""
    return _env(cfg, eval_seed(cfg.seed), single=True)


def _model_groups(wm: WorldModel, algo: DictConfig) -> list[dict]:
    # the reward and continue heads learn at their own rate: at the trunk's they fit only the
    # replay's mean within the few thousand updates of a CPU run
    heads = [*wm.reward_head.parameters(), *wm.continue_head.parameters()]
    ids = {id(p) for p in heads}
    trunk = [p for p in wm.parameters() if id(p) not in ids]
    node = algo.model_optim
    return [
        builders.optim_group(node, trunk),
        builders.optim_group(node, heads, lr=float(algo.head_lr)),
    ]


@dataclass
class DreamerParts:
    """What :func:`build_dreamer` builds: the networks, their losses and optimisers.

    Attributes:
        world_model: the RSSM with its encoder, decoder and heads.
        actor: the policy on model states.
        behaviour: the actor-critic loss in imagination; it holds the critic and slow critic.
        model_loss: the world-model loss.
        policy: the actor acting in the env, filtering observations through the model, with
            its model state in the tensordict (collection envs need its primer).
        reward_fn: what rewards imagined states: the model's reward head, or
            ``DiscriminatorReward`` (AIL).
        optims: ``model`` and ``behaviour``; with AIL also ``discriminator``.
        discriminator: the AIL discriminator (``None`` for plain Dreamer).
        disc_loss: its loss (``None`` for plain Dreamer).
    """

    world_model: WorldModel
    actor: Any
    behaviour: DreamerBehaviourLoss
    model_loss: Any
    policy: RecurrentWorldModelPolicy
    reward_fn: Any
    optims: dict[str, torch.optim.Optimizer] = field(default_factory=dict)
    discriminator: Any = None
    disc_loss: DiscriminatorLoss | None = None

    @property
    def ail(self) -> bool:
        """Whether a discriminator rewards imagination."""
        return self.discriminator is not None

    def to(self, device: torch.device) -> DreamerParts:
        """Move every network in place (the optimisers keep their parameters)."""
        # the losses hold the networks and their own buffers (the AIL loss its penalty weight);
        # a network two of them share is moved once, later moves find it in place
        for module in (self.model_loss, self.behaviour, self.reward_fn, self.disc_loss):
            if module is not None:
                module.to(device)
        return self


def build_dreamer(algo: DictConfig, action_spec, image_size: int = 64) -> DreamerParts:
    """Build the world model, actor, critic, their losses and optimisers from ``cfg.algo``.

    Args:
        algo: ``cfg.algo`` of a dreamer recipe.
        action_spec: the env's one-hot action spec.
        image_size: the env's image size.

    Returns:
        The :class:`DreamerParts`; with AIL its ``discriminator``, ``disc_loss`` and
        ``optims["discriminator"]`` are set.
    """
    ail = algo.reward == DreamerReward.ail
    wm = WorldModel(
        num_actions=action_spec.shape[-1],
        size=algo.size,
        image_size=image_size,
        kernel=algo.kernel,
        standardize_heads=algo.standardize_heads,
    )
    actor = make_dreamer_actor(action_spec, wm.size, standardize=algo.standardize_heads)
    critic = make_dreamer_critic(wm.size, standardize=algo.standardize_heads)
    behaviour = DreamerBehaviourLoss(
        wm,
        actor,
        critic,
        horizon=algo.horizon,
        gamma=algo.gamma,
        lmbda=algo.lmbda,
        entropy=algo.entropy,
    )
    model_loss = make_world_model_loss(
        wm,
        free_bits=algo.free_bits,
        beta_pred=algo.beta_pred,
        beta_dyn=algo.beta_dyn,
        beta_rep=algo.beta_rep,
        reward=not ail,
    )
    optims = {
        "model": builders.make_optimizer(algo.model_optim, _model_groups(wm, algo)),
        # one optimiser, two groups: each follows its own node, and is clipped by it
        "behaviour": builders.make_optimizer(
            algo.actor_optim,
            [
                builders.optim_group(algo.actor_optim, actor.parameters()),
                builders.optim_group(algo.critic_optim, critic.parameters()),
            ],
            group_clips=[algo.actor_optim.grad_clip, algo.critic_optim.grad_clip],
        ),
    }
    parts = DreamerParts(
        world_model=wm,
        actor=actor,
        behaviour=behaviour,
        model_loss=model_loss,
        policy=RecurrentWorldModelPolicy(wm, actor),
        reward_fn=None if ail else WorldModelReward(wm),
        optims=optims,
    )
    if ail:
        keys = ["deter", "stoch"] + (["action"] if algo.disc_action else [])
        n_actions = action_spec.shape[-1] if algo.disc_action else 0
        per_action = n_actions and algo.get("disc_head", "concat") == DiscHead.per_action
        disc = make_discriminator(
            keys,
            wm.rssm.feature_size + (0 if per_action else n_actions),
            hidden=algo.disc_hidden,
            depth=algo.disc_layers,
            spectral_norm=algo.spectral_norm,
            actions=n_actions if per_action else 0,
            normalize=bool(algo.get("disc_normalize", False)),
        )
        parts.discriminator = disc
        parts.disc_loss = DiscriminatorLoss(disc, gradient_penalty=algo.gradient_penalty)
        optims["discriminator"] = builders.make_optimizer(algo.disc_optim, disc.parameters())
        parts.reward_fn = DiscriminatorReward(disc, formula=choice(algo.ail_reward))
    return parts


def expert_sequences(demos: TensorDict, *, first_step: bool) -> TensorDict:
    """The world model's view of demonstrations, laid out as the agent's own replay rows.

    Each row holds the action, ``is_init`` and, under ``"next"``, the frame, a zero reward (an
    imitation learner never sees one) and the expert episode's own termination flags.

    Args:
        demos: transitions with ``is_first`` (see :mod:`reverie.data.demos`).
        first_step: mark each expert episode's first step as a start (``is_init``), as the
            agent's own episodes are; ``False`` makes no distinction (the thesis's "NTI"),
            so the model state runs on across expert episodes.
    """
    is_first = demos.get("is_first").reshape(*demos.shape, 1).bool()
    nxt = demos.get("next")
    terminated = nxt.get("terminated", torch.zeros_like(is_first)).reshape(is_first.shape)
    return TensorDict(
        {
            "action": demos.get("action").bool(),
            "is_init": is_first if first_step else torch.zeros_like(is_first),
            "next": {
                "pixels": nxt.get("pixels"),
                "reward": torch.zeros(*demos.shape, 1),
                "terminated": terminated.bool(),
                "done": nxt.get("done", terminated).reshape(is_first.shape).bool(),
            },
        },
        batch_size=demos.shape,
    )


def expert_chunks(algo: DictConfig) -> int:
    """How many of a world-model batch's ``batch_size`` chunks come from the expert (AIL only)."""
    if algo.reward != DreamerReward.ail:
        return 0
    return int(round(algo.expert_share * algo.batch_size))


def _model_rows(chunks: TensorDict) -> TensorDict:
    out = chunks.select(*STORED)
    out.set("action", out.get("action").float())
    return out


def _posterior_states(states: TensorDict, actions: torch.Tensor, with_action: bool) -> TensorDict:
    """Flat model states of ``(B, T)`` chunks, each followed by its next action if asked."""
    if with_action:
        # the state after action t is followed by action t + 1
        out = states[:, :-1].clone(False)
        out.set("action", actions[:, 1:].float())
        return out.reshape(-1)
    return states.reshape(-1)


def _expert_states(wm: WorldModel, chunk: TensorDict, with_action: bool) -> TensorDict:
    """Expert model states: the posterior of the expert chunk, flattened."""
    chunk = _model_rows(chunk)
    with torch.no_grad():
        nxt = wm(chunk).get("next")
    return _posterior_states(nxt.select("deter", "stoch"), chunk.get("action"), with_action)


def _draw(states: TensorDict, count: int) -> TensorDict:
    return states[torch.randint(states.shape[0], (count,))]


def discriminator_negatives(
    kind, imagined: TensorDict, replay: TensorDict, count: int, with_action: bool
) -> TensorDict:
    """``count`` policy samples for the discriminator, drawn at random.

    Args:
        kind: ``imagined`` (the actor's imagined prior states, never the real start states),
            ``replay`` (posterior states of the agent's own replay, filtered as the expert's
            are) or ``both`` (half each).
        imagined: the ``(N, H + 1)`` imagined rollout.
        replay: flat posterior states of the agent's chunks (see :func:`_posterior_states`).
        count: how many samples.
        with_action: the samples carry the action taken next.
    """
    kind = choice(kind)
    keys = ["deter", "stoch"] + (["action"] if with_action else [])
    dreamt = imagined[:, 1:].select(*keys).reshape(-1)
    if kind == "imagined":
        return _draw(dreamt, count)
    if kind == "replay":
        return _draw(replay.select(*keys), count)
    if kind == "both":
        half = count // 2
        return torch.cat([_draw(dreamt, count - half), _draw(replay.select(*keys), half)])
    raise ValueError(f"Unknown disc_negatives {kind!r}; allowed: imagined, replay, both.")


def other_action_negatives(expert: TensorDict, count: int, tries: int = 8) -> TensorDict:
    """``count`` expert states, each paired with an action the expert did not take there.

    A state-action discriminator can tell the expert from the agent by the state alone, and then
    scores every action from a state alike: no reward for the move, only for where it leads.
    These negatives differ from expert samples only in the action, so they pay only a
    discriminator that judges the action. The action is another expert row's (the expert's own
    mix of actions, so that D must learn which one fits the state, not which ones the expert
    uses); a row that keeps drawing its own action ``tries`` times takes a uniform other one.

    Args:
        expert: the discriminator's expert samples, with a one-hot ``action``.
        count: how many negatives.
        tries: draws of another row's action before the uniform fallback.
    """
    drawn = _draw(expert, count).clone()
    own = drawn.get("action").argmax(-1)
    pool = expert.get("action").argmax(-1)
    n = drawn.get("action").shape[-1]
    other = own.clone()
    for _ in range(tries):
        same = other == own
        if not same.any():
            break
        other[same] = pool[torch.randint(pool.shape[0], (int(same.sum()),), device=pool.device)]
    same = other == own  # a uniform draw among the n - 1 other actions: shift past its own
    other[same] = (own[same] + torch.randint(1, n, own[same].shape, device=own.device)) % n
    drawn.set("action", torch.nn.functional.one_hot(other, n).to(drawn.get("action").dtype))
    return drawn


def _step(optim: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """Backward and step; the optimiser clips (see ``builders.make_optimizer``)."""
    optim.zero_grad(set_to_none=False)
    loss.backward()
    optim.step()


def credit_actions(imagined: TensorDict, key: str = "reward") -> TensorDict:
    """Move a state-action score to the step its action reaches: ``r[t + 1] = D(s_t, a_t)``.

    A discriminator that sees the action scores the pair ``(s_t, a_t)`` at step ``t``. The
    behaviour loss reads ``reward[t + 1]`` as the reward of the transition that ``a_t`` makes,
    so unshifted, ``a_t``'s advantage would hold ``D(s_{t+1}, a_{t+1})`` but never its own
    score, and an action-dependent reward would not reach the action it judges.
    """
    reward = imagined.get(key)
    imagined.set(key, torch.cat([torch.zeros_like(reward[:, :1]), reward[:, :-1]], 1))
    return imagined


def dreamer_update(
    parts: DreamerParts,
    algo: DictConfig,
    batch: TensorDict,
    expert_batch: TensorDict | None = None,
) -> dict[str, float]:
    """One update of every part, in the order of the module docstring; returns the logs.

    With adversarial imitation and ``algo.expert_share > 0``, the expert chunks join the
    agent's in the world-model batch (as V-MAIL trains its model on both), and their posterior
    states are the discriminator's expert samples; otherwise the expert chunks are filtered
    separately for the discriminator only.

    Args:
        parts: what :func:`build_dreamer` built.
        algo: ``cfg.algo``.
        batch: ``(B, T)`` chunks of the agent's replay.
        expert_batch: ``(E, T)`` chunks of :func:`expert_sequences` (Dreamer + AIL only).
    """
    wm, behaviour, optims = parts.world_model, parts.behaviour, parts.optims
    ail = parts.ail
    if ail and expert_batch is None:
        raise ValueError("Dreamer + AIL needs an expert_batch for its discriminator.")
    agent = _model_rows(batch)
    joint = ail and algo.expert_share > 0
    model_batch = torch.cat([agent, _model_rows(expert_batch)], 0) if joint else agent
    losses, out = parts.model_loss(model_batch)
    model_total = sum(v for k, v in losses.items() if k.startswith("loss_")).squeeze()
    _step(optims["model"], model_total)
    states = out.get("next").select("deter", "stoch")
    starts = states.reshape(-1)
    if algo.imagine_starts and algo.imagine_starts < starts.shape[0]:
        # imagination and behaviour learning cost grows with the starts, the model's does not
        starts = starts[torch.randperm(starts.shape[0])[: algo.imagine_starts]]
    imagined = behaviour.imagine(starts)
    logs = {f"loss/{k[5:]}": v.item() for k, v in losses.items() if k.startswith("loss_")}
    if ail:
        with_action = bool(algo.disc_action)
        n = agent.shape[0]
        if joint:
            expert_states = _posterior_states(
                states[n:], model_batch.get("action")[n:], with_action
            )
        else:
            expert_states = _expert_states(wm, expert_batch, with_action)
        replay = _posterior_states(states[:n], agent.get("action"), with_action)
        count = expert_states.shape[0]
        others = round(algo.disc_action_negatives * count) if with_action else 0
        policy = discriminator_negatives(
            algo.disc_negatives, imagined, replay, count - others, with_action
        )
        if others:
            policy = torch.cat([policy, other_action_negatives(expert_states, others)])
        sample = TensorDict(expert=expert_states, policy=policy, batch_size=[])
        d = parts.disc_loss(sample)
        _step(optims["discriminator"], d["loss_discriminator"])
        logs["loss/discriminator"] = d["loss_discriminator"].item()
        logs["train/expert_probability"] = d["expert_probability"].item()
        logs["train/policy_probability"] = d["policy_probability"].item()
    imagined = parts.reward_fn(imagined)
    if ail and algo.disc_action:
        imagined = credit_actions(imagined)
    b = behaviour(imagined)
    _step(optims["behaviour"], b["loss_actor"] + b["loss_value"])
    behaviour.update_slow_critic()
    logs.update({"loss/actor": b["loss_actor"].item(), "loss/value": b["loss_value"].item()})
    for key in ("entropy", "imagined_return", "imagined_reward", "return_scale"):
        logs[f"train/{key}"] = b[key].item()
    logs.update(grad_norm_logs(optims))
    return logs


#: the names of each optimiser's clipped sets (the behaviour optimiser's two groups)
_NORM_NAMES = {"behaviour": ("actor", "critic")}


def grad_norm_logs(optims: dict[str, torch.optim.Optimizer]) -> dict[str, float]:
    """``train/grad_norm_NAME``: the gradient norm each clip saw in the last step, before it.

    One entry per clipped set of each optimiser (``builders.make_optimizer``'s ``grad_norms``;
    a set without a clip has none): ``model``, ``actor``, ``critic`` and ``discriminator``. A
    norm above its node's ``grad_clip`` is a step the clip shortened.
    """
    logs = {}
    for key, optim in optims.items():
        norms = getattr(optim, "grad_norms", [])
        numbered = [f"{key}_{i}" for i in range(len(norms))]
        names = [key] if len(norms) == 1 else _NORM_NAMES.get(key, numbered)
        for name, norm in zip(names, norms, strict=True):
            if norm is not None:
                logs[f"train/grad_norm_{name}"] = float(norm)
    return logs


def train_dreamer(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """Train DreamerV3 (``algo.reward=env``) or Dreamer + AIL (``algo.reward=ail``) on Crafter.

    With ``cfg.resume`` set, continue from that run's last checkpoint: networks, optimisers,
    return statistics, replay buffer and frame counter.

    Returns:
        A summary: final frames, buffer size, last evaluation metrics and the file paths.
    """
    run_dir, algo = Path(run_dir), cfg.algo
    ail = algo.reward == DreamerReward.ail
    ckpt, frames = start_run(cfg)

    device = builders.learner_device(cfg.device)
    eval_env = make_eval_env(cfg)
    parts = build_dreamer(algo, eval_env.action_spec, image_size=cfg.env.size)
    parts.to(device)
    wm, behaviour = parts.world_model, parts.behaviour
    policy, optims = parts.policy, parts.optims
    eval_policy = WorldModelPolicy(wm, parts.actor)
    seq, streams = algo.batch_length, replay_streams(cfg)
    # the expert's share of a world-model batch; without one, a whole batch for the discriminator
    n_expert = expert_chunks(algo)
    builders.check_buffer_room(eval_env.fake_tensordict(), cfg.buffer.size, run_dir / "buffer")
    rb = builders.make_replay_buffer(
        cfg.buffer,
        run_dir,
        batch_size=(algo.batch_size - n_expert) * seq,
        sampler=SequenceSampler(seq, streams=streams, marked_share=algo.reward_share),
    )
    if ail:
        demos = expert_sequences(
            run_demonstrations(cfg, run_dir), first_step=algo.expert_first_step
        )
        expert = ReplayBuffer(
            storage=LazyTensorStorage(demos.shape[0]),
            sampler=SequenceSampler(seq),
            batch_size=(n_expert or algo.batch_size) * seq,
        )
        expert.extend(demos)
    if ckpt:
        for name, module in [("world_model", wm), ("behaviour", behaviour)]:
            module.load_state_dict(ckpt[name])
        if ail:
            parts.discriminator.load_state_dict(ckpt["discriminator"])
        for name, optim in optims.items():
            optim.load_state_dict(ckpt["optims"][name])
        reopen_buffer(rb, run_dir / "buffer", ckpt["buffer"])
        rb.sampler.load_state_dict(ckpt["sampler"])

    config, logger, recorder = open_run(cfg, run_dir, ckpt, frames)
    collector = builders.make_collector(
        cfg.collector,
        collect_env_factories(cfg, wm, cfg.seed + frames),
        policy,
        total_frames=max(cfg.total_frames - frames, 0),
        init_random_frames=max(algo.init_random_frames - frames, 0),
        seed=cfg.seed + frames,
        stack_workers=True,
    )
    stats, train_logs = EpisodeStats(), {}

    def checkpoint() -> None:
        state = {
            "frames": frames,
            "world_model": wm.state_dict(),
            "behaviour": behaviour.state_dict(),
            "optims": {name: optim.state_dict() for name, optim in optims.items()},
            "buffer": buffer_state(rb),
            "sampler": rb.sampler.state_dict(),
            "wandb_id": getattr(getattr(logger, "experiment", None), "id", None),
            "config": config,
        }
        if ail:
            state["discriminator"] = parts.discriminator.state_dict()
        save_checkpoint(state, run_dir)

    @torch.no_grad()
    def run_eval() -> dict[str, float]:
        # every evaluation plays the same seeded worlds, as BC's and the random baseline's do
        metrics, episodes = evaluate_crafter_run(
            cfg, eval_env, eval_policy, before_episode=eval_policy.reset_state
        )
        table = {k.split("/")[-1]: v for k, v in metrics.items() if "/success/" in k}
        write_achievement_table(table, run_dir / "achievements.csv", frames, cfg.eval_episodes)
        if cfg.logger.video:
            ep = episodes[0]
            video = torch.cat([ep["pixels"], ep["next", "pixels"][-1:]])
            recorder.video("eval/video", video, step=frames)
        return {k: v for k, v in metrics.items() if "/success/" not in k}

    def update() -> dict[str, float]:
        batch = rb.sample().reshape(-1, seq)
        expert_batch = None
        if ail:  # without a share in the model batch, a whole batch for the discriminator
            expert_batch = expert.sample()
            expert_batch = builders.to_learner(expert_batch.reshape(-1, seq), device)
        return dreamer_update(parts, algo, builders.to_learner(batch, device), expert_batch)

    schedule = Schedule(cfg, recorder, run_eval, checkpoint, frames, run_dir)
    finished = False
    try:
        with StopFlag() as stop:
            for data in watch_workers(collector, schedule.where):
                stats.update(data)
                data = time_major(data).select(*STORED)
                data.set("action", data.get("action").bool())
                if ail:
                    # the env's reward never reaches an imitation learner
                    data.set(("next", "reward"), torch.zeros_like(data.get(("next", "reward"))))
                index = rb.extend(data)
                if algo.reward_share:  # the rare rewarded rows, for a share of each batch
                    paid = data.get(("next", "reward")).reshape(-1) != 0
                    rb.sampler.mark(torch.as_tensor(index).reshape(-1)[paid])
                before, frames = frames, frames + data.numel()
                recorder.advance(data.numel())
                if frames >= algo.init_random_frames and len(rb) >= rb.sampler.span:
                    for _ in range(algo.updates_per_batch):
                        try:
                            train_logs.update(update())
                        # a step can leave NaN weights behind a finite loss: imagination says so
                        except FloatingPointError as err:
                            raise schedule.fail(str(err), frames) from None
                    sync_weights(collector, schedule.where)  # worker processes act on the new ones
                schedule.check(train_logs, frames)  # a NaN stops the run before a checkpoint
                schedule.after_batch(before, frames, lambda: {**train_logs, **stats.pop()})
                if stop.requested:
                    break
            finished = schedule.finish(frames)
    finally:
        close_collector(collector)
        eval_env.close()
        plot = recorder.close(title=run_dir.name)
    return run_summary(
        run_dir,
        frames=frames,
        buffer_size=len(rb),
        finished=finished,
        last_eval=schedule.last_eval,
        plot=plot,
    )
