"""Dataclass schemas for the recipe config tree, registered in Hydra's ConfigStore.

Each group file in ``reverie/recipes/<group>/`` names its schema in its defaults list, so a key
that the schema lacks, or a value of the wrong type, stops the run before any work starts and
Hydra's message names the key.

The learner schemas also carry their cross-field checks (``check``): a value that the type
allows but the learner cannot use (a negative blur, ``lem_start > lem_end``) raises a
``ValueError`` naming the key. ``__post_init__`` runs them on every instance built in Python,
and ``reverie train`` runs them on the composed node (:func:`reverie.pipeline.cli.validate`,
which adds the checks that span several groups).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, List, Optional  # noqa: UP035

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

__all__ = [
    "CrafterEnvConfig",
    "DMCEnvConfig",
    "JacoEnvConfig",
    "SoccerEnvConfig",
    "OptimConfig",
    "DQNConfig",
    "RIGConfig",
    "EvalExploration",
    "DiscNegatives",
    "BCConfig",
    "QLearnConfig",
    "DreamerConfig",
    "CollectorBackend",
    "CollectorConfig",
    "BufferConfig",
    "LoggerConfig",
    "RunConfig",
    "register_schemas",
    "choice",
]


def choice(value: Any) -> str:
    """The string of a config choice, whether Hydra gave it as an enum member or a plain string.

    Structured configs turn enum-typed fields into :class:`~enum.Enum` members; YAML written by
    hand, or read back with ``OmegaConf.to_container``, holds plain strings. Code that compares
    or prints a choice goes through this.

    Example:
        >>> choice(CollectorBackend.ray), choice("ray")
        ('ray', 'ray')
    """
    return str(value.value if isinstance(value, Enum) else value)


def _range_checks(node: Any, **bounds: str) -> None:
    """Raise naming the first of ``node``'s keys that is outside its range.

    Each keyword is ``key="kind"``: ``nonneg`` (>= 0), ``one`` (>= 1), ``unit`` (in [0, 1]),
    ``share`` (in [0, 1)) or ``nonpos`` (<= 0).
    """
    tests = {
        "nonneg": (lambda v: v >= 0, "must be >= 0"),
        "one": (lambda v: v >= 1, "must be >= 1"),
        "unit": (lambda v: 0 <= v <= 1, "must be in [0, 1]"),
        "share": (lambda v: 0 <= v < 1, "must be in [0, 1)"),
        "nonpos": (lambda v: v <= 0, "must be <= 0"),
    }
    for key, kind in bounds.items():
        value = getattr(node, key)
        ok, says = tests[kind]
        if not ok(value):
            raise ValueError(f"algo.{key} {says}, got {value}.")


# ---------------------------------------------------------------- env
@dataclass
class CrafterEnvConfig:
    """Crafter from pixels (see :class:`reverie.envs.crafter.CrafterEnv`)."""

    name: str = "crafter"
    size: int = 64
    length: int = 10000
    num_envs: Optional[int] = None
    reward: str = "crafter"


@dataclass
class DMCEnvConfig:
    """A dm_control suite task from pixels (see :class:`reverie.envs.dmc.DMCEnv`)."""

    name: str = "dmc"
    domain: str = MISSING
    task: str = MISSING
    size: int = 64
    camera: int = 0
    frame_skip: int = 1
    time_limit: Optional[float] = None
    goals: bool = False


@dataclass
class JacoEnvConfig:
    """A dm_control.manipulation vision task (see :class:`reverie.envs.jaco.JacoEnv`)."""

    name: str = "jaco"
    task: str = "reach_site_vision"
    size: int = 64
    camera: str = "front_close"  # the task's camera, or one of reverie.envs.jaco.CAMERAS
    time_limit: float = 10.0
    goals: bool = False


class SoccerReward(str, Enum):
    """The soccer env's reward."""

    shoot = "shoot"  # 3.0 on a goal, else 0
    avoid = "avoid"  # -1.0 on a collision with the keeper, else 0


@dataclass
class SoccerEnvConfig:
    """The RoboCup shooting task (see :class:`reverie.envs.soccer.SoccerShootEnv`)."""

    name: str = "soccer_shoot"
    width: int = 64
    height: int = 48
    render: bool = True
    keeper: bool = False
    keeper_speed: float = 1.0
    mission: float = 1.0
    reward_mode: SoccerReward = SoccerReward.shoot
    time_limit: int = 500
    frame_skip: int = 5
    fovy: float = 45.0
    camera_height: float = 0.2
    keep_ball_in: bool = False


# ---------------------------------------------------------------- algo
class OptimName(str, Enum):
    """Optimisers that :func:`reverie.pipeline.builders.make_optimizer` builds."""

    adam = "adam"
    adamw = "adamw"
    sgd = "sgd"


@dataclass
class OptimConfig:
    """One optimiser: every optimiser of every family is a node of this shape.

    ``betas`` are Adam's and AdamW's (SGD ignores them and ``eps``); ``grad_clip`` is the
    gradient-norm clip of the parameters this optimiser steps (``null``: none).
    """

    name: OptimName = OptimName.adam
    lr: float = 1e-4
    eps: float = 1e-8
    betas: List[float] = field(default_factory=lambda: [0.9, 0.999])  # noqa: UP006
    weight_decay: float = 0.0
    grad_clip: Optional[float] = 10.0

    def __post_init__(self) -> None:
        check_optim(self, "optim")


def check_optim(node: Any, where: str) -> None:
    """Refuse an optimiser node (``algo.<where>``) whose values no optimiser can use."""
    if not node.lr > 0:
        raise ValueError(f"algo.{where}.lr must be > 0, got {node.lr}.")
    if not node.eps > 0:
        raise ValueError(f"algo.{where}.eps must be > 0, got {node.eps}.")
    betas = list(node.betas)
    if len(betas) != 2 or not all(0.0 <= b < 1.0 for b in betas):
        raise ValueError(f"algo.{where}.betas must be two values in [0, 1), got {betas}.")
    if node.weight_decay < 0:
        raise ValueError(f"algo.{where}.weight_decay must be >= 0, got {node.weight_decay}.")
    if node.grad_clip is not None and not node.grad_clip > 0:
        raise ValueError(f"algo.{where}.grad_clip must be > 0 or null, got {node.grad_clip}.")


def _optim(lr: float, *, beta2: float = 0.999, grad_clip: float | None = None):
    """A default factory of an :class:`OptimConfig` field."""
    return field(
        default_factory=lambda: OptimConfig(lr=lr, betas=[0.9, beta2], grad_clip=grad_clip)
    )


class LossFunction(str, Enum):
    """TD error penalties accepted by torchrl's ``DQNLoss``."""

    l1 = "l1"
    l2 = "l2"
    smooth_l1 = "smooth_l1"


@dataclass
class DQNConfig:
    """DQN from pixels with torchrl's ``DQNLoss``."""

    name: str = "dqn"
    gamma: float = 0.99
    double_dqn: bool = True
    loss_function: LossFunction = LossFunction.smooth_l1
    batch_size: int = 32
    updates_per_batch: int = 1
    init_random_frames: int = 1000
    eps_init: float = 1.0
    eps_end: float = 0.05
    eps_frames: int = 10000
    tau: float = 0.005
    depth: int = 32
    hidden: int = 256
    optim: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        self.check(self)

    @staticmethod
    def check(algo: Any) -> None:
        """Refuse values the types allow but DQN cannot use (``algo`` is this node)."""
        _range_checks(algo, gamma="unit", eps_init="unit", eps_end="unit")
        _range_checks(algo, batch_size="one", depth="one", hidden="one")
        _range_checks(algo, updates_per_batch="nonneg", init_random_frames="nonneg")
        _range_checks(algo, eps_frames="nonneg")
        if not 0.0 < algo.tau <= 1.0:
            raise ValueError(f"algo.tau must be in (0, 1], got {algo.tau}.")
        check_optim(algo.optim, "optim")


class RIGReward(str, Enum):
    """How RIG-family recipes reward the agent in replay."""

    latent = "latent"  # -||z - z_g||, RIG
    pixel_mse = "pixel_mse"  # -mean((x - x_g)^2), the paper's pixel ablation
    state = "state"  # -||achieved - goal|| on true states, the oracle


class LatentMetric(str, Enum):
    """Distances in latent space."""

    euclidean = "euclidean"
    mahalanobis = "mahalanobis"


class TrainGoals(str, Enum):
    """Where RIG's exploration goals come from in training (``LatentGoalSampler``'s mode)."""

    prior = "prior"  # a draw from the VAE prior: RIG's imagined goal
    replay = "replay"  # the latent of a stored frame, drawn uniformly
    skew = "skew"  # the latent of a stored frame, drawn with Skew-Fit's weights (goal_skew)


class LatentCache(str, Enum):
    """How RIG keeps the latents stored in replay fresh after the VAE changes."""

    bulk = "bulk"  # re-encode every stale row after each VAE round, plus lazily when sampled
    lazy = "lazy"  # re-encode stale rows only when sampled
    off = "off"  # no cache: re-encode every sampled image (the pre-cache path)


class CollapseAction(str, Enum):
    """What RIG's VAE collapse guard does when no latent dimension is active."""

    reinit = "reinit"  # re-initialise the VAE and restart the KL warm-up
    warmup = "warmup"  # restart the KL warm-up only


@dataclass
class RIGConfig:
    """Goal-conditioned TD3 on VAE latents with imagined goals (RIG) and its ablations."""

    name: str = "rig"
    reward: RIGReward = RIGReward.latent
    metric: LatentMetric = LatentMetric.euclidean
    relabel: List[float] = field(default_factory=lambda: [0.1, 0.4, 0.5, 0.0])  # noqa: UP006
    train_goals: TrainGoals = TrainGoals.prior
    goal_skew: float = -1.0
    goal_skew_neighbours: int = 10
    latent_dim: int = 4
    beta: float = 0.5
    vae_depth: int = 16
    vae_blur: float = 0.0
    vae_isometry: float = 0.0
    vae_isometry_blur: float = 8.0
    vae_batch_size: int = 64
    vae_optim: OptimConfig = _optim(2e-3)
    explore_frames: int = 2000
    vae_pretrain_steps: int = 1000
    vae_goal_images: int = 0
    vae_every: int = 2000
    vae_steps: int = 50
    gamma: float = 0.99
    reward_scale: float = 1.0
    tau: float = 0.005
    batch_size: int = 128
    utd: float = 1.0
    latent_cache: LatentCache = LatentCache.bulk
    free_bits: float = 0.0
    collapse_threshold: float = 0.05
    collapse_kl: float = float("inf")
    collapse_check_every: int = 100
    collapse_action: CollapseAction = CollapseAction.reinit
    collapse_beta_decay: float = 0.1
    policy_delay: int = 2
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    explore_sigma: float = 0.2
    hidden: int = 256
    actor_optim: OptimConfig = _optim(1e-3)
    critic_optim: OptimConfig = _optim(1e-3)
    success_threshold: float = 0.05
    eval_goals: int = 8
    random_policy: bool = False

    def __post_init__(self) -> None:
        self.check(self)

    @staticmethod
    def check(algo: Any) -> None:
        """Refuse values the types allow but RIG cannot use (``algo`` is this node)."""
        if not algo.utd > 0:
            raise ValueError(
                f"algo.utd (TD3 updates per env step) must be > 0, got {algo.utd}; "
                f"the random baseline sets algo.random_policy=true instead."
            )
        _range_checks(
            algo, free_bits="nonneg", collapse_threshold="nonneg", collapse_kl="nonneg",
            vae_blur="nonneg", vae_goal_images="nonneg", vae_isometry="nonneg",
            vae_isometry_blur="nonneg", goal_skew="nonpos",
        )  # fmt: skip
        if not 0 < algo.collapse_beta_decay <= 1:
            raise ValueError(
                f"algo.collapse_beta_decay must be in (0, 1], got {algo.collapse_beta_decay}."
            )
        _range_checks(algo, collapse_check_every="one")
        if algo.goal_skew_neighbours < 2:
            raise ValueError(
                f"algo.goal_skew_neighbours must be >= 2, got {algo.goal_skew_neighbours}."
            )
        if choice(algo.train_goals) == "skew" and choice(algo.latent_cache) == "off":
            raise ValueError(
                "algo.train_goals=skew weighs stored frames by their cached latents: it needs "
                "algo.latent_cache bulk or lazy, got off."
            )
        for where in ("vae_optim", "actor_optim", "critic_optim"):
            check_optim(getattr(algo, where), where)


class CrafterTask(str, Enum):
    """The thesis's Crafter tasks."""

    circle = "circle"
    wood = "wood"
    survival = "survival"


class EvalExploration(str, Enum):
    """How a stochastic policy acts in evaluation episodes."""

    random = "random"  # sample the policy, as DreamerV3 evaluates and the random baseline acts
    deterministic = "deterministic"  # the mode (argmax) of the policy


@dataclass
class BCConfig:
    """Behaviour cloning of a scripted expert's (or human) Crafter demonstrations."""

    name: str = "bc"
    task: CrafterTask = CrafterTask.wood
    demos: Optional[str] = None
    demo_episodes: int = 16
    demo_length: int = 500
    steps: int = 2000
    batch_size: int = 64
    optim: OptimConfig = _optim(3e-4)
    depth: int = 32
    hidden: int = 256
    eval_exploration: EvalExploration = EvalExploration.random
    eval_greedy: bool = True

    def __post_init__(self) -> None:
        self.check(self)

    @staticmethod
    def check(algo: Any) -> None:
        """Refuse values the types allow but BC cannot use (``algo`` is this node)."""
        _range_checks(algo, demo_episodes="one", demo_length="one", batch_size="one")
        _range_checks(algo, depth="one", hidden="one", steps="nonneg")
        check_optim(algo.optim, "optim")


class DreamerReward(str, Enum):
    """What rewards the imagined trajectories of the world-model family."""

    env = "env"  # the model's reward head, trained on the env's reward: DreamerV3
    ail = "ail"  # a discriminator on expert vs imagined model states: Dreamer + AIL


class DiscNegatives(str, Enum):
    """What the Dreamer + AIL discriminator sees as the policy's (negative) samples."""

    imagined = "imagined"  # prior states the actor imagined (V-MAIL, the thesis)
    replay = "replay"  # posterior states of the agent's own replay: the same filter as the expert's
    both = "both"  # half of each


class DiscHead(str, Enum):
    """How a state-action discriminator combines the action with the state."""

    concat = "concat"  # one MLP on [s, a]
    per_action = "per_action"  # an MLP on s with one logit per action; the action picks its logit


class AILFormula(str, Enum):
    """The reward a discriminator gives (see ``DiscriminatorReward``)."""

    airl = "airl"  # ln D - ln(1 - D)
    gail = "gail"  # -ln(1 - D)
    logd = "logd"  # ln D


@dataclass
class DreamerConfig:
    """DreamerV3 from pixels, and Dreamer with adversarial imitation in imagination."""

    name: str = "dreamer"
    reward: DreamerReward = DreamerReward.ail
    task: CrafterTask = CrafterTask.wood
    size: str = "cpu"
    kernel: int = 4
    demos: Optional[str] = None
    demo_episodes: int = 16
    demo_length: int = 500
    expert_first_step: bool = True
    ail_reward: AILFormula = AILFormula.airl
    disc_action: bool = False
    disc_head: DiscHead = DiscHead.concat
    disc_normalize: bool = False
    disc_hidden: int = 256
    disc_layers: int = 2
    gradient_penalty: float = 10.0
    spectral_norm: bool = False
    disc_optim: OptimConfig = _optim(1e-4, beta2=0.99, grad_clip=100.0)
    disc_negatives: DiscNegatives = DiscNegatives.both
    disc_action_negatives: float = 0.0
    expert_share: float = 0.25
    reward_share: float = 0.0
    batch_size: int = 16
    batch_length: int = 64
    updates_per_batch: int = 1
    init_random_frames: int = 5000
    horizon: int = 15
    imagine_starts: Optional[int] = None
    gamma: float = 0.997
    lmbda: float = 0.95
    entropy: float = 3e-4
    free_bits: float = 1.0
    beta_pred: float = 1.0
    beta_dyn: float = 0.5
    beta_rep: float = 0.1
    model_optim: OptimConfig = _optim(1e-4, beta2=0.99, grad_clip=1000.0)
    head_lr: float = 1e-3
    standardize_heads: bool = True
    actor_optim: OptimConfig = _optim(1e-4, beta2=0.99, grad_clip=100.0)
    critic_optim: OptimConfig = _optim(1e-3, beta2=0.99, grad_clip=100.0)
    eval_exploration: EvalExploration = EvalExploration.random
    eval_greedy: bool = True

    def __post_init__(self) -> None:
        self.check(self)

    @staticmethod
    def check(algo: Any) -> None:
        """Refuse values the types allow but Dreamer cannot use (``algo`` is this node)."""
        from reverie.modules.world_model import WORLD_MODEL_SIZES

        if algo.size not in WORLD_MODEL_SIZES:
            raise ValueError(
                f"algo.size={algo.size!r} is unknown; allowed: {', '.join(WORLD_MODEL_SIZES)}."
            )
        _range_checks(
            algo,
            batch_length="one",
            horizon="one",
            updates_per_batch="one",
            demo_episodes="one",
            gradient_penalty="nonneg",
        )
        if algo.imagine_starts is not None and algo.imagine_starts < 1:
            raise ValueError(
                f"algo.imagine_starts must be >= 1 or null, got {algo.imagine_starts}."
            )
        _range_checks(algo, expert_share="share", disc_action_negatives="unit")
        if algo.disc_action_negatives and not algo.disc_action:
            raise ValueError(
                f"algo.disc_action_negatives={algo.disc_action_negatives} needs "
                "algo.disc_action=true: a discriminator that sees no action cannot be shown "
                "another one."
            )
        if algo.disc_head == DiscHead.per_action and not algo.disc_action:
            raise ValueError(
                "algo.disc_head=per_action needs algo.disc_action=true: it scores the action "
                "taken; allowed without it: concat."
            )
        _range_checks(algo, reward_share="share")
        if not algo.head_lr > 0:
            raise ValueError(f"algo.head_lr must be > 0, got {algo.head_lr}.")
        for where in ("model_optim", "actor_optim", "critic_optim", "disc_optim"):
            check_optim(getattr(algo, where), where)
        ail = algo.reward == DreamerReward.ail
        if algo.reward_share and ail:
            raise ValueError(
                f"algo.reward_share={algo.reward_share} needs algo.reward=env: an imitation "
                "learner stores no reward to sample around."
            )
        if algo.batch_size - (round(algo.expert_share * algo.batch_size) if ail else 0) < 1:
            raise ValueError(
                f"algo.batch_size ({algo.batch_size}) leaves no chunk of the agent's own replay "
                f"beside the expert's share (algo.expert_share={algo.expert_share})."
            )


class Coordination(str, Enum):
    """How the tabular family combines a shooting table with a keeper-avoiding one."""

    none = "none"  # one table for the env's own task
    sum = "sum"  # Q_g + Q_k
    switch = "switch"  # Q_k where the keeper looks large, else Q_g
    learn = "learn"  # a new table on the combined state, initialised from Q_g + Q_k


class StateSpace(str, Enum):
    """Which discrete states the tabular learner uses."""

    grid = "grid"  # the hand-designed ball-goal grid
    actions = "actions"  # grid cells merged by their greedy action (action-based states)


class StateDesign(str, Enum):
    """The bins of the ball-goal state (:data:`reverie.algos.tabular.DESIGNS`)."""

    grid = "grid"  # the paper's 3 x 3 bins in image fractions: 243 in view, 319 states
    wide = "wide"  # bins in degrees for a 150-degree lens, finer ball bearings, the alignment
    wide_near = "wide_near"  # wide, and the ball's apparent height in 6 bins: 11484 states


class SwitchRule(str, Enum):
    """When the switching coordination hands over to the keeper-avoiding table."""

    keeper_large = "keeper_large"  # the keeper looks large (near) in the image
    keeper_large_alone = "keeper_large_alone"  # ... and neither ball nor goal is in view


@dataclass
class QLearnConfig:
    """Tabular Q-learning over visual states with action primitives (Asada et al.)."""

    name: str = "qlearn"
    gamma: float = 0.8
    alpha: float = 0.02
    temperature_init: float = 0.2
    temperature_end: float = 0.02
    temperature_frames: Optional[int] = None
    temperature_relative: bool = False
    max_repeats: int = 30
    states: StateSpace = StateSpace.grid
    design: StateDesign = StateDesign.grid
    construct_frames: int = 7500
    lem: bool = False
    lem_start: float = 0.0
    lem_step: float = 0.1
    lem_end: float = 1.0
    lem_keeper_speeds: List[float] = field(default_factory=lambda: [1.0])  # noqa: UP006
    lem_window: int = 20
    lem_threshold: float = 0.3
    coordination: Coordination = Coordination.none
    goal_run: Optional[str] = None
    keeper_run: Optional[str] = None
    goal_frames: int = 15000
    keeper_frames: int = 3000
    keeper_gamma: float = 0.1
    new_state_temperature: float = 10.0
    collision_penalty: float = 1.0
    switch_rule: SwitchRule = SwitchRule.keeper_large
    replay_size: int = 100_000
    replay_batch: int = 64
    replay_updates: int = 8
    n_steps: int = 8
    demo_trials: int = 0
    demo_updates: int = 8
    handover_share: float = 0.0
    failure_penalty: float = 0.0
    action_cost: float = 0.0
    timeout_penalty: float = 0.0
    state_transforms: List[Any] = field(default_factory=list)  # noqa: UP006
    handover_actions: int = 60
    expert_weight: float = 0.0
    expert_margin: float = 0.1
    expert_labels: bool = False
    dagger_trials: int = 0
    dagger_every: int = 5000
    eval_exploration: EvalExploration = EvalExploration.deterministic
    eval_greedy: bool = True

    def __post_init__(self) -> None:
        self.check(self)

    @staticmethod
    def check(algo: Any) -> None:
        """Refuse values the types allow but Q-learning cannot use (``algo`` is this node)."""
        if not 0.0 < algo.alpha <= 1.0:
            raise ValueError(f"algo.alpha must be in (0, 1], got {algo.alpha}.")
        _range_checks(algo, gamma="unit", keeper_gamma="unit")
        _range_checks(algo, max_repeats="one", lem_window="one", replay_batch="one", n_steps="one")
        _range_checks(
            algo,
            replay_size="nonneg",
            replay_updates="nonneg",
            demo_trials="nonneg",
            demo_updates="nonneg",
            handover_actions="nonneg",
            failure_penalty="nonneg",
            action_cost="nonneg",
            timeout_penalty="nonneg",
            expert_weight="nonneg",
            expert_margin="nonneg",
            dagger_trials="nonneg",
        )
        _range_checks(algo, dagger_every="one", handover_share="unit")
        if algo.expert_labels and not algo.expert_weight:
            raise ValueError(
                "algo.expert_labels=true labels the learner's states for the expert margin, "
                f"which algo.expert_weight={algo.expert_weight} turns off; allowed: an "
                "expert_weight > 0, or expert_labels=false."
            )
        if algo.dagger_trials and not algo.expert_weight:
            raise ValueError(
                f"algo.dagger_trials={algo.dagger_trials} labels greedy trials for the expert "
                f"margin, which algo.expert_weight={algo.expert_weight} turns off; allowed: an "
                "expert_weight > 0, or dagger_trials=0."
            )
        extra = list(algo.state_transforms or [])
        grid_only = algo.coordination != Coordination.none or algo.states != StateSpace.grid
        if extra and grid_only:
            raise ValueError(
                f"algo.state_transforms ({len(extra)} given) works with coordination=none and "
                f"states=grid only, got coordination={choice(algo.coordination)}, "
                f"states={choice(algo.states)}; allowed there: []."
            )
        for node in extra:
            if not hasattr(node, "get") or "_target_" not in node:
                raise ValueError(
                    f"algo.state_transforms entries are Hydra nodes with a _target_ (a "
                    f"torchrl Transform's class path), got {node!r}."
                )
        if not 0.0 <= algo.lem_start <= algo.lem_end <= 1.0 or algo.lem_step <= 0:
            raise ValueError(
                f"Need 0 <= algo.lem_start <= algo.lem_end <= 1 and algo.lem_step > 0, got "
                f"lem_start={algo.lem_start}, lem_end={algo.lem_end}, lem_step={algo.lem_step}."
            )


# ---------------------------------------------------------------- keys that optim nodes replaced
_DREAMER_OPTIMS = ("model_optim", "actor_optim", "critic_optim", "disc_optim")
#: the algo keys the optimiser nodes replaced on 2026-12-18, and the (node, field) pairs each
#: became; ``betas.1`` is Adam's second-moment decay (the first stayed 0.9)
LEGACY_OPTIM_KEYS: dict[str, list[tuple[str, str]]] = {
    "lr": [("optim", "lr")],
    "vae_lr": [("vae_optim", "lr")],
    "actor_lr": [("actor_optim", "lr")],
    "critic_lr": [("critic_optim", "lr")],
    "model_lr": [("model_optim", "lr")],
    "disc_lr": [("disc_optim", "lr")],
    "model_grad_clip": [("model_optim", "grad_clip")],
    "disc_grad_clip": [("disc_optim", "grad_clip")],
    "behaviour_grad_clip": [("actor_optim", "grad_clip"), ("critic_optim", "grad_clip")],
    "adam_eps": [(node, "eps") for node in _DREAMER_OPTIMS],
    "adam_beta2": [(node, "betas.1") for node in _DREAMER_OPTIMS],
}
_LEGACY = re.compile(r"algo\.(\w+)=(.*)")


def legacy_overrides(overrides: list[str]) -> tuple[list[str], list[str]]:
    """Command-line overrides with the replaced optimiser keys written as their nodes' fields.

    So that a run started before the optimiser nodes resumes with the command that started it.
    Returns the overrides and one note per rewritten key.

    Example:
        >>> legacy_overrides(["recipe=rig_reacher", "algo.vae_lr=0.001"])[0]
        ['recipe=rig_reacher', 'algo.vae_optim.lr=0.001']
    """
    out, notes = [], []
    for override in overrides:
        found = _LEGACY.fullmatch(override)
        if found is None or found.group(1) not in LEGACY_OPTIM_KEYS:
            out.append(override)
            continue
        key, value = found.group(1), found.group(2)
        written = [
            f"algo.{node}.betas=[0.9,{value}]"
            if name == "betas.1"
            else f"algo.{node}.{name}={value}"
            for node, name in LEGACY_OPTIM_KEYS[key]
        ]
        out += written
        notes.append(f"algo.{key} is now {', '.join(w.split('=')[0] for w in written)}")
    return out, notes


def migrate_legacy_algo(algo: Any) -> list[str]:
    """Rewrite a loaded run config's algo node from the replaced optimiser keys, in place.

    A ``config.yaml`` written before the optimiser nodes has ``algo.vae_lr`` and the like; its
    family's nodes are added with the schema's defaults, the old values moved into them. Returns
    the keys moved (none for a current config).
    """
    schema = {"rig": RIGConfig, "bc": BCConfig, "dreamer": DreamerConfig}.get(str(algo.get("name")))
    moved = [key for key in LEGACY_OPTIM_KEYS if schema is not None and key in algo]
    if not moved:
        return []
    defaults = OmegaConf.structured(schema)
    for key in moved:
        value = algo.pop(key)
        for node, name in LEGACY_OPTIM_KEYS[key]:
            if node not in defaults:
                continue
            if node not in algo:
                algo[node] = OmegaConf.to_container(defaults[node], enum_to_str=True)
            if name == "betas.1":
                algo[node].betas = [0.9, value]
            else:
                algo[node][name] = value
    return moved


def load_run_config(run_dir: str | Path) -> DictConfig:
    """A run folder's ``config.yaml``, with the replaced optimiser keys moved into their nodes."""
    cfg = OmegaConf.load(Path(run_dir) / "config.yaml")
    if "algo" in cfg:
        migrate_legacy_algo(cfg.algo)
    return cfg


# ---------------------------------------------------------------- collector, buffer, logger
class CollectorBackend(str, Enum):
    """Where the env workers run: processes of this machine, or Ray actors."""

    local = "local"
    ray = "ray"


@dataclass
class CollectorConfig:
    """How frames are collected.

    ``backend=ray`` runs ``workers`` env workers as Ray actors (torchrl's ``RayCollector``);
    ``ray_address`` null starts a local Ray, ``auto`` or ``HOST:PORT`` joins a running one.
    """

    frames_per_batch: int = 100
    workers: int = 1
    backend: CollectorBackend = CollectorBackend.local
    ray_address: Optional[str] = None


@dataclass
class BufferConfig:
    """The replay buffer: uint8 frames in a memory-mapped store inside the run folder."""

    size: int = 100_000
    prefetch: int = 0


class LoggerBackend(str, Enum):
    """Loggers beside the always-written ``metrics.csv``."""

    csv = "csv"
    wandb = "wandb"
    tensorboard = "tensorboard"


@dataclass
class LoggerConfig:
    """Where scalars, the config and videos go."""

    backend: LoggerBackend = LoggerBackend.csv
    project: str = "reverie"
    log_every: int = 1000
    video: bool = True
    progress: bool = True


# ---------------------------------------------------------------- the whole run
@dataclass
class RunConfig:
    """The top of the tree: the groups plus the run-wide keys."""

    env: Any = MISSING
    algo: Any = MISSING
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seed: int = 0
    total_frames: int = 100_000
    eval_every: int = 10_000
    eval_episodes: int = 4
    eval_max_steps: int = 1000
    checkpoint_every: int = 10_000
    run_dir: Optional[str] = None
    resume: Optional[str] = None
    device: str = "cpu"
    threads: Optional[int] = 1


def register_schemas() -> ConfigStore:
    """Register every schema in Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="run_schema", node=RunConfig)
    cs.store(group="env", name="crafter_schema", node=CrafterEnvConfig)
    cs.store(group="env", name="dmc_schema", node=DMCEnvConfig)
    cs.store(group="env", name="jaco_schema", node=JacoEnvConfig)
    cs.store(group="env", name="soccer_schema", node=SoccerEnvConfig)
    cs.store(group="algo", name="dqn_schema", node=DQNConfig)
    cs.store(group="algo", name="rig_schema", node=RIGConfig)
    cs.store(group="algo", name="bc_schema", node=BCConfig)
    cs.store(group="algo", name="qlearn_schema", node=QLearnConfig)
    cs.store(group="algo", name="dreamer_schema", node=DreamerConfig)
    cs.store(group="collector", name="collector_schema", node=CollectorConfig)
    cs.store(group="buffer", name="buffer_schema", node=BufferConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)
    return cs
