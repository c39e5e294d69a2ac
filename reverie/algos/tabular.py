"""The tabular family: Q-learning on visual states with action primitives (Asada et al.).

A run is a short list of stages on one frame counter (collected actions), each learning one
Q-table with torchrl's collector, :class:`~reverie.modules.qtable.BoltzmannPolicy` and
:class:`~reverie.losses.tabular_q.TabularQLoss`:

- ``coordination=none``: one table for the env's own task (shooting, or avoiding the keeper
  with ``env.reward_mode=avoid``); with ``states=actions`` a first stage learns on the
  hand-designed grid, the grid cells are merged by their greedy action
  (:func:`~reverie.algos.statespace.construct_states`) and a second stage learns on
  the merged states, starting from the grid's values averaged over each state's cells.
- ``coordination=sum|switch|learn``: the shooting table ``Q_g`` and the avoiding table ``Q_k``
  are loaded from earlier runs (``algo.goal_run``, ``algo.keeper_run``) or learned first, for
  ``algo.goal_frames`` and ``algo.keeper_frames``; then ``sum`` and ``switch`` combine them
  as they are, and ``learn`` learns a new table on the combined state from their sum for the
  rest of ``total_frames``.

Each update target is an n-step return of ``algo.n_steps`` actions (1 is the paper's one-step
update; see :func:`~reverie.losses.tabular_q.multi_step`). With ``algo.replay_size > 0`` the
stage's transitions also go into a replay buffer, and ``algo.replay_updates`` batches of it are
replayed after each collected batch.

Evaluation plays the env's task (``cfg.env``) greedily: success rate, mean primitive steps to
a goal, and mean primitive steps between collisions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Categorical, Composite, LazyTensorStorage, ReplayBuffer
from torchrl.envs import (
    EnvBase,
    ExplorationType,
    StepCounter,
    Transform,
    set_exploration_type,
)

from reverie._shim import zero_unfilled
from reverie.algos.statespace import construct_states
from reverie.envs.soccer import FOVY, camera_fov
from reverie.envs.soccer_controller import ShootController, shoot_actions
from reverie.losses.tabular_q import TabularQLoss, multi_step
from reverie.modules.handover import Handover
from reverie.modules.qtable import (
    BoltzmannPolicy,
    QTable,
    StateTemperature,
    SumQ,
    SwitchQ,
    combine_tables,
)
from reverie.pipeline import builders
from reverie.pipeline.checkpoint import load_checkpoint, save_checkpoint
from reverie.pipeline.config import Coordination, SoccerReward, StateSpace, choice
from reverie.pipeline.evaluate import eval_seed, exploration_type
from reverie.pipeline.recorder import EpisodeStats
from reverie.pipeline.runs import Schedule, StopFlag, open_run, run_summary, start_run
from reverie.transforms.curriculum import EasyMissions, mission_stages
from reverie.transforms.primitives import MergeStates, RepeatUntilStateChange
from reverie.transforms.vision import ALIGNMENT, ColorBlobs, DiscretizeState

__all__ = [
    "DESIGNS",
    "train_qlearn",
    "Stage",
    "design_state",
    "plan_stages",
    "make_soccer_env",
    "evaluate_soccer",
    "evaluate_qlearn",
    "final_boltzmann",
    "demonstrations",
    "LearnerCosts",
    "state_sizes",
]

BALL_GOAL, KEEPER = "discrete_state", "keeper_state"
_BALL_BEARINGS = (-40.0, -20.0, -6.0, 6.0, 20.0, 40.0)  # degrees, finer near the centre
_ALIGNMENTS = (-40.0, -15.0, -5.0, 5.0, 15.0, 40.0)  # goal bearing minus ball bearing, degrees
#: The ball-goal state designs (``algo.design``), as :class:`DiscretizeState` keywords; those
#: with ``fov="env"`` have their bins in degrees and take the env's camera (``env.fovy``), and
#: expect the wide lens (``env.fovy=140``, 128 x 96 pixels, ``env.camera_height=0.25``).
#: BENCHMARKS.md (issue 12) gives each one's ceiling.
DESIGNS: dict[str, dict[str, Any]] = {
    # the paper's grid: 3 x 3 bins in image fractions, 243 states in view, 319 in all
    "grid": {},
    # bins in degrees, 7 ball bearings, the goal's orientation from its shape, the alignment
    "wide": {
        "objects": ("ball", "goal", ALIGNMENT),
        "position_bounds": {"ball": _BALL_BEARINGS},
        "orientation": "shape",
        "alignment_bounds": _ALIGNMENTS,
        "fov": "env",
    },
    # wide, with the ball's apparent height in 6 bins (degrees): today's two, then 25, 40 and
    # 60; straight ahead on the wide lens they fall about 1.45, 0.95, 0.7, 0.48 and 0.39 m
    # from the robot's centre (the ball touches its front at 0.25 m)
    "wide_near": {
        "objects": ("ball", "goal", ALIGNMENT),
        "position_bounds": {"ball": _BALL_BEARINGS},
        "size_bounds": {"ball": (7.1, 14.2, 25.0, 40.0, 60.0)},
        "orientation": "shape",
        "alignment_bounds": _ALIGNMENTS,
        "fov": "env",
    },
}


@dataclass
class Stage:
    """One stage of a tabular run: what it learns, on which states, in which env.

    Its name fixes the rest: the state keys its behaviour reads (:attr:`keys`), the env keywords
    it overrides (:attr:`overrides`), its discount (:meth:`gamma`), whether it shoots (then it
    runs the curriculum and the demonstrations, :attr:`shooting`), and how its value module and
    table are made from the run's tables (:meth:`behaviour`). :func:`train_stage` runs any
    stage. Only the three fields are data: they are what ``stages.yaml`` records.

    Attributes:
        name: ``main``, ``grid``, ``constructed``, ``goal``, ``keeper``, ``sum``, ``switch`` or
            ``learn``.
        frames: its budget of collected actions.
        learns: whether it updates a table (``sum`` and ``switch`` only play).

    Example:
        >>> Stage("keeper", 3000).keys, Stage("keeper", 3000).overrides["reward_mode"]
        (('keeper_state',), 'avoid')
    """

    name: str
    frames: int
    learns: bool = True

    @property
    def keys(self) -> tuple[str, ...]:
        """The state keys its behaviour reads."""
        if self.name == "keeper":
            return (KEEPER,)
        if self.name in ("sum", "switch", "learn"):
            return (BALL_GOAL, KEEPER)
        return (BALL_GOAL,)

    @property
    def overrides(self) -> dict[str, Any]:
        """The env keywords its training env sets over ``cfg.env``'s: Q_g and Q_k learn alone."""
        if self.name == "goal":
            return {"keeper": False, "reward_mode": "shoot"}
        if self.name == "keeper":
            return {"keeper": True, "reward_mode": "avoid"}
        return {}

    @property
    def shooting(self) -> bool:
        """Whether it learns to shoot: only such stages run the curriculum and the demos."""
        return self.name not in ("keeper", "sum", "switch")

    def gamma(self, algo: DictConfig) -> float:
        """Its discount: ``algo.keeper_gamma`` for avoiding, ``algo.gamma`` otherwise."""
        return float(algo.keeper_gamma if self.name == "keeper" else algo.gamma)

    def env_kwargs(self, algo: DictConfig, partition, design: dict | None) -> dict[str, Any]:
        """Its :func:`make_soccer_env` keywords but for the seed, curriculum and overrides.

        ``learn`` reads the ball's "occluded" sub-state, ``constructed`` the merged states of
        ``partition``; the others ignore it.
        """
        return {
            "max_repeats": int(algo.max_repeats),
            "occluded": self.name == "learn",
            "partition": partition if self.name == "constructed" else None,
            "design": design,
            "extra": list(algo.get("state_transforms") or []),
        }

    def behaviour(self, tables: dict, num_actions: int, algo, partition=None, design=None):
        """Its value module, the table it learns (or None) and its temperature scale (or None).

        The table recipe: one :class:`QTable` for the single-task stages (from ``tables`` where
        it has one), :class:`SumQ` or :class:`SwitchQ` of ``goal`` and ``keeper``, or their
        combined table for ``learn``. ``partition`` counts only for ``constructed``.
        """
        merged = partition if self.name == "constructed" else None
        return _behaviour(self, tables, num_actions, algo, merged, design)


def plan_stages(cfg: DictConfig) -> list[Stage]:
    """The stages of a run, in order; their frames add up to ``total_frames``."""
    algo, total = cfg.algo, int(cfg.total_frames)
    coordination = choice(algo.coordination)  # the last stage's name
    if algo.coordination == Coordination.none:
        if cfg.env.reward_mode == SoccerReward.avoid:
            return [Stage("keeper", total)]
        if algo.states == StateSpace.actions:
            first = int(algo.construct_frames)
            return [Stage("grid", first), Stage("constructed", total - first)]
        return [Stage("main", total)]
    stages = []
    if algo.goal_run is None:
        stages.append(Stage("goal", int(algo.goal_frames)))
    if algo.keeper_run is None:
        stages.append(Stage("keeper", int(algo.keeper_frames)))
    rest = total - sum(s.frames for s in stages)
    return [*stages, Stage(coordination, rest, learns=coordination == "learn")]


def design_state(name: str, env_cfg: Any) -> dict[str, Any]:
    """The ball-goal :class:`DiscretizeState` keywords of design ``name`` on ``env_cfg``'s camera.

    Args:
        name: a key of :data:`DESIGNS`.
        env_cfg: ``cfg.env`` (its ``fovy``, ``width`` and ``height`` give the lens).

    Example:
        >>> design_state("grid", {})
        {}
        >>> wide = design_state("wide", {"fovy": 140.0, "width": 128, "height": 96})
        >>> tuple(round(f) for f in wide["fov"])
        (149, 140)
    """
    if name not in DESIGNS:
        raise ValueError(f"design must be one of {sorted(DESIGNS)}, got {name!r}.")
    state = dict(DESIGNS[name])
    if state.get("fov") == "env":
        env = builders.env_options(env_cfg)
        fovy = float(env.get("fovy", FOVY))
        state["fov"] = camera_fov(fovy, int(env.get("width", 64)), int(env.get("height", 48)))
    return state


def _discretizer(
    keys: tuple[str, ...], *, occluded: bool = False, design: dict | None = None
) -> list[Transform]:
    out: list[Transform] = []
    if BALL_GOAL in keys:
        kwargs = {"objects": ("ball", "goal"), **(design or {})}
        out.append(DiscretizeState(occluded=occluded, **kwargs))
    if KEEPER in keys:
        # a design in degrees keeps the keeper's default bins at the same angles
        fov = (design or {}).get("fov")
        out.append(DiscretizeState(objects=("keeper",), out_keys=[KEEPER], fov=fov))
    return out


def _grid_shape(design: dict | None) -> tuple[int, ...]:
    """The bins on each axis of the ball-goal grid in view, in the state index's order."""
    states = _discretizer((BALL_GOAL,), design=design)[0]
    return tuple(len(d) for o in states.objects for d in states.dims[o])


def make_soccer_env(
    env_cfg: Any,
    keys: tuple[str, ...],
    *,
    seed: int,
    max_repeats: int,
    occluded: bool = False,
    partition: torch.Tensor | None = None,
    lem: EasyMissions | None = None,
    design: dict | None = None,
    count_steps: bool = False,
    extra: Sequence[Any] = (),
    **overrides,
) -> EnvBase:
    """The soccer env with the transforms of a tabular behaviour.

    ``ColorBlobs`` (from pixels, when the env renders), a ``DiscretizeState`` per state key,
    ``MergeStates`` when a ``partition`` is given, :class:`RepeatUntilStateChange` over the
    keys, the ``extra`` transforms, and the curriculum last (it must see whole actions, not the
    parent's copies).

    Args:
        env_cfg: ``cfg.env``.
        keys: the state keys (``discrete_state`` for ball and goal, ``keeper_state``).
        seed: the env seed.
        max_repeats: the cap of primitives per action.
        occluded: give the ball an "occluded" sub-state.
        partition: a merged state of each ball-goal state.
        lem: an :class:`EasyMissions` curriculum to append.
        design: keywords of the ball-goal :class:`DiscretizeState` (its state design), beside
            the defaults (the paper's grid).
        count_steps: append torchrl's ``StepCounter``: the trial's action count in
            ``step_count`` (what :class:`~reverie.modules.handover.Handover` reads).
        extra: transforms on whole actions (``algo.state_transforms``): ``Transform``
            objects, or Hydra nodes with a ``_target_``, built afresh for this env. One that
            changes a state key's ``Categorical`` size changes the table's
            (:func:`state_sizes`).
        **overrides: env keywords that replace ``env_cfg``'s.
    """
    kwargs = {**builders.env_options(env_cfg), **overrides}
    transforms: list[Transform] = [ColorBlobs()] if kwargs.get("render", True) else []
    transforms += _discretizer(keys, occluded=occluded, design=design)
    if partition is not None:
        transforms.insert(len(transforms) - (KEEPER in keys), MergeStates(partition))
    transforms.append(
        RepeatUntilStateChange(in_keys=list(keys), max_repeats=max_repeats, any_keys=["collision"])
    )
    transforms += _built(extra)
    if lem is not None:
        transforms.append(lem)
    if count_steps:
        transforms.append(StepCounter())
    return builders.make_env(kwargs, seed=seed, transforms=transforms)


@torch.no_grad()
def evaluate_soccer(
    env: EnvBase,
    policy,
    *,
    episodes: int,
    max_steps: int,
    exploration: ExplorationType = ExplorationType.DETERMINISTIC,
) -> dict[str, float]:
    """Play episodes: success rate, mean primitive steps to a goal and between collisions.

    The policy acts greedily (``ExplorationType.DETERMINISTIC``) unless ``exploration`` says
    otherwise (``RANDOM`` samples it).

    Steps are primitive steps (the ``repeats`` of each action). With no collision at all the
    steps between collisions are the total steps played (a lower bound). The trials that did
    not score either ran out of time (``eval/timeout_rate``: the env's limit, or
    ``max_steps`` actions) or ended off the field (``eval/out_rate``).
    """
    scored, to_goal, steps, collisions, returns, timeouts = 0, [], 0, 0, [], 0
    with set_exploration_type(exploration):
        for _ in range(episodes):
            ro = env.rollout(max_steps, policy, break_when_any_done=True)
            n = int(ro["next", "repeats"].sum())
            steps += n
            collisions += int(ro["next", "collision"].sum())
            returns.append(float(ro["next", "reward"].sum()))
            if bool(ro["next", "scored"].any()):
                scored += 1
                to_goal.append(n)
            elif not bool(ro["next", "terminated"][-1].any()):
                timeouts += 1
    return {
        "eval/timeout_rate": timeouts / episodes,
        "eval/out_rate": (episodes - scored - timeouts) / episodes,
        "eval/success_rate": scored / episodes,
        "eval/steps_to_success": sum(to_goal) / len(to_goal) if to_goal else float("nan"),
        "eval/steps_between_collisions": steps / max(collisions, 1),
        "eval/collisions_per_episode": collisions / episodes,
        "eval/return": sum(returns) / episodes,
        "eval/episode_length": steps / episodes,
    }


def final_boltzmann(algo: DictConfig, num_actions: int) -> BoltzmannPolicy:
    """The Boltzmann policy at the end of ``algo``'s schedule: what sampled evaluations play."""
    end = float(algo.temperature_end)
    return BoltzmannPolicy(
        num_actions,
        temperature_init=end,
        temperature_end=end,
        relative=bool(algo.get("temperature_relative", False)),
    )


def evaluate_qlearn(env: EnvBase, policy, algo: DictConfig, *, episodes: int, max_steps: int):
    """:func:`evaluate_soccer` under a run's ``algo.eval_exploration`` and ``algo.eval_greedy``.

    ``deterministic`` plays greedily (the paper's trials). ``random`` samples ``policy``'s
    Boltzmann policy; with ``eval_greedy`` the trials are played greedily as well, and those
    metrics are added under names ending in ``_greedy``. On aliased states the two can differ
    far: a greedy memoryless policy can cycle between two states that a sampled one leaves.
    """
    kind = exploration_type(algo.get("eval_exploration", "deterministic"))
    out = evaluate_soccer(env, policy, episodes=episodes, max_steps=max_steps, exploration=kind)
    if kind != ExplorationType.DETERMINISTIC and bool(algo.get("eval_greedy", True)):
        greedy = evaluate_soccer(env, policy, episodes=episodes, max_steps=max_steps)
        out.update({f"{k}_greedy": v for k, v in greedy.items()})
    return out


def _built(extra: Sequence[Any]) -> list[Transform]:
    """Each of ``extra`` as a new transform: a ``Transform`` as it is, a node instantiated."""
    from hydra.utils import instantiate

    return [t if isinstance(t, Transform) else instantiate(t) for t in extra]


def state_sizes(
    keys: tuple[str, ...],
    *,
    occluded: bool = False,
    design: dict | None = None,
    extra: Sequence[Any] = (),
) -> list[int]:
    """The number of states of each key in ``keys`` for :func:`make_soccer_env`'s options.

    The design's count, then what each ``extra`` transform's ``transform_observation_spec``
    makes of a ``Categorical`` spec of that size (a transform that folds the last primitive
    into the state multiplies it, say).

    Example:
        >>> state_sizes((BALL_GOAL,))
        [319]
    """
    sizes = [t.num_states for t in _discretizer(keys, occluded=occluded, design=design)]
    if not extra:
        return sizes
    spec = Composite({k: Categorical(n, shape=(), dtype=torch.int64) for k, n in zip(keys, sizes)})
    for transform in _built(extra):
        spec = transform.transform_observation_spec(spec)
    return [int(spec[k].space.n) for k in keys]


def _occluded_rows(design: dict | None = None) -> torch.Tensor:
    """The row of the plain ball-goal table of each state with the "occluded" sub-state."""
    plain = _discretizer((BALL_GOAL,), design=design)[0]
    rich = _discretizer((BALL_GOAL,), occluded=True, design=design)[0]
    rows = [
        -1 if rich.decode(i)["ball"] == ("occluded",) else plain.encode(rich.decode(i))
        for i in range(rich.num_states)
    ]
    return torch.tensor(rows)


def _switch_masks(rule: str, design: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    ball_goal, keeper = _discretizer((BALL_GOAL, KEEPER), design=design)
    avoid = [keeper.decode(i)["keeper"][-1] == "large" for i in range(keeper.num_states)]
    alone = [
        all(v[0] in ("lost", "occluded") for v in ball_goal.decode(i).values())
        for i in range(ball_goal.num_states)
    ]
    goal = alone if rule == "keeper_large_alone" else [True] * len(alone)
    return torch.tensor(avoid), torch.tensor(goal)


def _loaded_table(run: str, names: tuple[str, ...]) -> torch.Tensor:
    tables = load_checkpoint(run)["tables"]
    for name in names:
        if name in tables:
            return tables[name]
    raise ValueError(f"The run {run} has no table among {names}; it has {sorted(tables)}.")


def _behaviour(stage: Stage, tables: dict, num_actions: int, algo, partition, design=None):
    """The value module of a stage, the table it learns (or None) and its temperature scale."""
    extra = list(algo.get("state_transforms") or []) if algo is not None else []
    sizes = dict(
        zip((BALL_GOAL, KEEPER), state_sizes((BALL_GOAL, KEEPER), design=design, extra=extra))
    )
    if partition is not None:
        sizes[BALL_GOAL] = int(partition.max()) + 1

    def single(name, key):
        q = QTable(sizes[key], num_actions, in_keys=[key])
        if name in tables:
            q.table.data.copy_(tables[name])
        return q

    if stage.name in ("main", "grid", "constructed", "goal"):
        q = single(stage.name, BALL_GOAL)
        return q, q, None
    if stage.name == "keeper":
        q = single("keeper", KEEPER)
        return q, q, None
    q_goal, q_keeper = single("goal", BALL_GOAL), single("keeper", KEEPER)
    if stage.name == "sum":
        return SumQ(q_goal, q_keeper), None, None
    if stage.name == "switch":
        avoid, avoid_goal = _switch_masks(choice(algo.switch_rule), design)
        return SwitchQ(q_goal, q_keeper, avoid=avoid, avoid_goal=avoid_goal), None, None
    q, new = combine_tables(q_goal, q_keeper, goal_rows=_occluded_rows(design))
    if "learn" in tables:
        q.table.data.copy_(tables["learn"])
    temps = StateTemperature(q, new, hot=float(algo.new_state_temperature))
    return q, q, temps


def _replay_buffer(algo) -> ReplayBuffer | None:
    """The stage's replay of its own transitions (``None`` with ``algo.replay_size=0``).

    Each stage has its own state space, so its buffer starts empty; it is kept in memory (a
    transition is a few numbers) and saved whole with the checkpoint.
    """
    if not int(algo.replay_size):
        return None
    storage = LazyTensorStorage(int(algo.replay_size))
    return ReplayBuffer(storage=storage, batch_size=int(algo.replay_batch))


def _plain(held: TensorDict | None) -> dict | None:
    """Held transitions as plain data, for a weights-only checkpoint."""
    if held is None:
        return None
    return {"batch_size": list(held.batch_size), "entries": held.to_dict()}


def _unplain(saved: dict | None) -> TensorDict | None:
    """The held transitions :func:`_plain` stored."""
    if saved is None:
        return None
    return TensorDict.from_dict(saved["entries"], batch_size=saved["batch_size"])


def _windows(data, held, *, gamma: float, n: int):
    """The batch's n-step transitions, and the last ``n - 1`` held back for the next batch.

    The held transitions' windows run into the next batch, so they are computed once it comes
    (prepended to it): every window has its ``n`` steps, or ends with its episode. With
    ``n = 1`` the batch is used as it is. The held transitions go into the checkpoint; only
    the stage's last ``n - 1`` are never learned from.
    """
    if n == 1:
        return data, None
    joined = data.reshape(-1) if held is None else torch.cat([held, data.reshape(-1)])
    cut = max(joined.shape[0] - (n - 1), 0)
    return multi_step(joined, gamma=gamma, n_steps=n)[:cut], joined[cut:].clone()


@dataclass(frozen=True)
class LearnerCosts:
    """What a shooting stage subtracts from the env's reward before it learns.

    ``failure_penalty`` goes on the step that ends a trial without a goal, ``action_cost`` on
    every step, ``timeout_penalty`` on the step where the time limit ends a trial.

    A failure is a true end (``terminated``) without ``scored``: the robot (or, with the ball
    free to leave the field, the ball) off the field. The camera state does not show the
    field's line, so the same state can be safe or one action from the line; with rewards that
    are never negative, the end there is worth 0, as a far state is, and a greedy table cannot
    tell them apart. A cost per action makes a cycle between two states lose value with every
    turn. The time limit (``truncated``) still bootstraps; its penalty reaches the pairs of the
    last actions, which in a two-state cycle are the cycle's own.

    Example:
        >>> costs = LearnerCosts(failure_penalty=1.0)
        >>> bool(costs)
        True
    """

    failure_penalty: float = 0.0
    action_cost: float = 0.0
    timeout_penalty: float = 0.0

    @classmethod
    def of(cls, algo: DictConfig) -> LearnerCosts:
        """The costs ``algo`` names: ``failure_penalty``, ``action_cost``, ``timeout_penalty``."""
        return cls(
            *(
                float(algo.get(k, 0.0))
                for k in ("failure_penalty", "action_cost", "timeout_penalty")
            )
        )

    def __bool__(self) -> bool:
        return bool(self.failure_penalty or self.action_cost or self.timeout_penalty)

    def apply(self, data: TensorDict) -> TensorDict:
        """Subtract the costs from ``("next", "reward")``, in place; no costs leave it as it is."""
        if self:
            nxt = data.get("next")
            reward = nxt.get("reward")
            scored = nxt.get("scored")
            failed = (nxt.get("terminated") & ~scored).reshape(reward.shape).to(reward.dtype)
            timed_out = nxt.get("truncated", torch.zeros_like(scored)) & ~scored
            timed_out = timed_out.reshape(reward.shape).to(reward.dtype)
            nxt.set(
                "reward",
                reward
                - self.failure_penalty * failed
                - self.timeout_penalty * timed_out
                - self.action_cost,
            )
        return data


def demonstrations(
    env: EnvBase,
    trials: int,
    *,
    seed: int,
    gamma: float,
    n_steps: int,
    max_actions: int | None = None,
    costs: LearnerCosts = LearnerCosts(),
) -> tuple[TensorDict, int]:
    """The true-state controller's trials on a stage's env, as that stage's n-step transitions.

    :class:`~reverie.envs.soccer_controller.ShootController` plays through the stage's own
    state and actions (a primitive repeats until the state changes), reading the true
    positions the learner never sees, from starts spread over the mission levels: trial ``i``
    starts at mission ``i / (trials - 1)``, from the goal mouth out to anywhere. The env must
    carry no curriculum: these trials must not move it.

    Args:
        env: a :func:`make_soccer_env` without ``lem``.
        trials: how many trials.
        seed: seeds the env for the trials.
        gamma: the discount of the n-step returns.
        n_steps: steps per return (:func:`~reverie.losses.tabular_q.multi_step`).
        max_actions: the action cap of one trial; ``None``: the env's own time limit ends it.
        costs: subtracted from the rewards (:class:`LearnerCosts`), as the learner sees its own.

    Returns:
        The transitions, and how many of the trials scored.
    """
    controller, base, batches, scored = ShootController(), env.base_env, [], 0
    max_actions = max_actions or int(base.time_limit)  # an action is at least one step
    env.set_seed(seed)
    for i in range(trials):
        base.set_mission(i / max(trials - 1, 1))
        rollout = env.rollout(max_actions, controller, break_when_any_done=True)
        scored += int(rollout["next", "scored"].any())
        costs.apply(rollout)
        batches.append(multi_step(rollout, gamma=gamma, n_steps=n_steps))
    return torch.cat(batches), scored


def _demo_replay(data: TensorDict, keys: list, batch: int) -> ReplayBuffer:
    """The demonstrations' own replay: kept whole for the stage, sampled uniformly."""
    replay = ReplayBuffer(storage=LazyTensorStorage(data.shape[0]), batch_size=batch)
    replay.extend(data.select(*keys, strict=False))
    return replay


def _stage_demos(
    cfg: DictConfig, stage: Stage, loss: TabularQLoss, recorder, frames: int, **env_kwargs
) -> ReplayBuffer:
    """The controller's ``algo.demo_trials`` trials on ``stage``'s env, as a replay of their own.

    ``env_kwargs`` are the stage env's :func:`make_soccer_env` keywords, without its curriculum.
    The same trials again on resume: the controller and its seed are fixed. Logs how many
    transitions they gave and how many trials scored.
    """
    algo, seed = cfg.algo, cfg.seed + 3_000_017
    env = make_soccer_env(cfg.env, stage.keys, seed=seed, **env_kwargs)
    played, scored = demonstrations(
        env,
        int(algo.demo_trials),
        seed=seed,
        gamma=float(loss.gamma),
        n_steps=int(algo.n_steps),
        costs=LearnerCosts.of(algo),
    )
    env.close()
    recorder.log(
        frames,
        {
            "train/demo_transitions": float(played.shape[0]),
            "train/demo_success_rate": scored / int(algo.demo_trials),
        },
    )
    if loss.expert_weight:  # DQfD: the demonstrations' own actions are the expert's
        played.set("expert_action", played["action"].float().argmax(-1))
    keys = [*loss.in_keys, "steps_to_next_obs", "expert_action"]
    return _demo_replay(played, keys, int(algo.replay_batch))


def expert_labels(data: TensorDict) -> torch.Tensor:
    """The true-state controller's primitive (an index) at the start of each action of ``data``.

    It reads the true ``state`` the env keeps beside the camera state; the learner's table never
    sees it. These are the labels DAgger (Ross et al., 2011) puts on the learner's own states.
    """
    return shoot_actions(data.get("state")).reshape(data.shape)


def _tabular_step(loss: TabularQLoss, optim: torch.optim.Optimizer, data) -> Any:
    """One tabular update from a batch of transitions: loss, backward, SGD step."""
    out = loss(data)
    optim.zero_grad()
    sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
    optim.step()
    return out


@dataclass
class _Run:
    """What the stages of one tabular run share: tables, frame counter, logs and hooks."""

    cfg: DictConfig
    run_dir: Path
    stages: list[Stage]
    tables: dict[str, torch.Tensor]
    partition: torch.Tensor | None
    saved: dict  # the checkpoint's stage state: the stage it stopped in resumes from it
    design: dict
    frames: int
    eval_env: EnvBase | None = None
    num_actions: int = 0
    config: Any = None
    recorder: Any = None
    schedule: Schedule | None = None
    stats: EpisodeStats | None = None
    train_logs: dict[str, float] = field(default_factory=dict)
    current: dict[str, Any] = field(default_factory=lambda: {"policy": None, "stage": None})

    @property
    def final(self) -> Stage:
        return self.stages[-1]

    def final_env(self) -> EnvBase:
        """The evaluation env: the final stage's states (its partition once it has one)."""
        kwargs = self.final.env_kwargs(self.cfg.algo, self.partition, self.design)
        return make_soccer_env(
            self.cfg.env, self.final.keys, seed=eval_seed(self.cfg.seed), **kwargs
        )

    def checkpoint(self) -> None:
        """Save the tables, the partition and the current stage's schedule, curriculum, replay."""
        current = self.current
        if current.get("replay"):
            zero_unfilled(current["replay"])  # no leftover memory goes into the checkpoint
        state = {
            k: current[k].state_dict() for k in ("boltzmann", "lem", "replay") if current.get(k)
        }
        save_checkpoint(
            {
                "frames": self.frames,
                "tables": {k: v.detach().clone() for k, v in self.tables.items()},
                "partition": self.partition,
                "primitive_steps": self.train_logs["train/primitive_steps"],
                "dagger_actions": self.train_logs.get("train/dagger_actions", 0.0),
                "stage_state": {
                    "stage": current["stage"],
                    "held": _plain(current.get("held")),
                    **state,
                },
                "config": self.config,
            },
            self.run_dir,
        )

    def evaluate(self) -> dict[str, float]:
        """Play the final task with the current behaviour (see :func:`evaluate_qlearn`)."""
        cfg, algo = self.cfg, self.cfg.algo
        # the goal table plays the final task alone until a coordinated behaviour exists
        if self.current["stage"] in ("goal", "keeper") or self.current["policy"] is None:
            if "goal" not in self.tables or self.final.keys == ("keeper",):
                return {}
            env = make_soccer_env(
                cfg.env,
                (BALL_GOAL,),
                seed=eval_seed(cfg.seed),
                max_repeats=int(algo.max_repeats),
                design=self.design,
            )
            value = _behaviour(
                Stage("goal", 0), self.tables, self.num_actions, algo, None, self.design
            )[0]
            policy = TensorDictSequential(value, final_boltzmann(algo, self.num_actions))
        else:
            env, policy = self.eval_env, self.current["policy"]
        return evaluate_qlearn(
            env, policy, algo, episodes=cfg.eval_episodes, max_steps=cfg.eval_max_steps
        )


def _curriculum(algo: DictConfig) -> EasyMissions:
    """The easy-missions curriculum of a shooting stage (``algo.lem``)."""
    return EasyMissions(
        mission_stages(
            start=float(algo.lem_start),
            step=float(algo.lem_step),
            end=float(algo.lem_end),
            keeper_speeds=list(algo.lem_keeper_speeds),
        ),
        window=int(algo.lem_window),
        threshold=float(algo.lem_threshold),
    )


@dataclass
class _Updates:
    """A learning stage's updates from each collected batch.

    The exact tabular step on the batch's n-step windows, then ``algo.replay_updates`` batches
    of its replay and ``algo.demo_updates`` of its demonstrations, then the visit counts.
    """

    stage: Stage
    algo: DictConfig
    table: QTable
    gamma: float
    replay: ReplayBuffer | None
    visits: torch.Tensor
    demos: ReplayBuffer | None = None
    held: TensorDict | None = None  # the last n_steps - 1 transitions, until their windows fill
    loss: TabularQLoss = field(init=False)
    optim: torch.optim.Optimizer = field(init=False)
    costs: LearnerCosts = field(init=False)

    def __post_init__(self):
        self.costs = LearnerCosts.of(self.algo)
        self.loss = TabularQLoss(
            self.table,
            gamma=self.gamma,
            expert_weight=float(self.algo.get("expert_weight", 0.0)),
            expert_margin=float(self.algo.get("expert_margin", 0.1)),
        )
        self.optim = torch.optim.SGD(self.table.parameters(), lr=float(self.algo.alpha))

    @property
    def keep(self) -> list:
        """The keys replayed: the loss's, the n-step count, and the expert's label if any."""
        return [*self.loss.in_keys, "steps_to_next_obs", "expert_action"]

    def __call__(self, data: TensorDict, logs: dict[str, float]) -> None:
        algo, nxt, loss, optim = self.algo, data["next"], self.loss, self.optim
        if self.stage.name == "learn" and algo.collision_penalty:
            penalty = nxt["collision"].float() * float(algo.collision_penalty)
            nxt.set("reward", nxt["reward"] - penalty.reshape(nxt["reward"].shape))
        if self.stage.shooting:
            self.costs.apply(data)
            if algo.get("expert_labels", False):  # DAgger's labels: the controller, here
                data.set("expert_action", expert_labels(data))
        batch, self.held = _windows(data, self.held, gamma=self.gamma, n=int(algo.n_steps))
        if batch.shape[0]:  # empty while the first windows still fill
            out = _tabular_step(loss, optim, batch)
            logs["loss/qvalue"] = out["loss_qvalue"].item()
            logs["loss/td_error"] = out["td_error"].item()
            if "loss_expert" in out.keys():
                logs["loss/expert"] = out["loss_expert"].item()
            if self.replay is not None:
                self.replay.extend(batch.select(*self.keep, strict=False).reshape(-1))
        if self.replay is not None and len(self.replay):
            # the stored transitions, replayed: value travels back faster
            for _ in range(int(algo.replay_updates)):
                _tabular_step(loss, optim, self.replay.sample())
        if self.demos is not None:
            # the controller's transitions, kept for the whole stage
            for _ in range(int(algo.demo_updates)):
                _tabular_step(loss, optim, self.demos.sample())
        self.visits.index_add_(0, self.table.index(data), torch.ones(data.numel()))


def _handed_over(policy, algo: DictConfig, share: float, *, seed: int):
    """``policy``, or a :class:`Handover` to the controller for ``share`` of the trials."""
    if share <= 0:
        return policy
    # the controller finishes a share of the trials (AggreVaTe's roll-outs)
    return Handover(
        policy, ShootController(), share=share, max_roll_in=int(algo.handover_actions), seed=seed
    )


@dataclass
class _DaggerRounds:
    """DAgger's rounds inside a shooting stage (``algo.dagger_trials``, every ``dagger_every``).

    The current table plays ``trials`` greedy trials from arbitrary starts (the evaluation's
    start distribution, without the curriculum); the true-state controller labels each action
    (:func:`expert_labels`), and the labelled n-step transitions get one tabular update and go
    into the stage's replay, where the margin term (``algo.expert_weight``) keeps them. These
    are env actions beyond the collector's: their count is logged as ``train/dagger_actions``.
    """

    env: EnvBase
    policy: TensorDictSequential
    trials: int
    every: int
    max_actions: int
    actions: int = 0

    @classmethod
    def of(cls, run: _Run, stage: Stage, policy, stage_env: dict) -> _DaggerRounds | None:
        """The rounds a shooting stage's ``algo`` asks for (``None`` without dagger_trials)."""
        cfg, algo = run.cfg, run.cfg.algo
        if not int(algo.get("dagger_trials", 0)):
            return None
        env = make_soccer_env(
            cfg.env,
            stage.keys,
            seed=cfg.seed + run.frames + 7_000_003,
            **{**stage_env, "mission": 1.0},
        )
        return cls(
            env,
            policy,
            trials=int(algo.dagger_trials),
            every=int(algo.dagger_every),
            max_actions=int(cfg.eval_max_steps),
            actions=int(run.train_logs.get("train/dagger_actions", 0.0)),
        )

    def due(self, before: int, after: int) -> bool:
        """Whether a round falls between the frame counts ``before`` and ``after``."""
        return after // self.every > before // self.every

    def play(self, updates: _Updates, logs: dict[str, float]) -> None:
        """One round: the greedy trials, labelled, learned from once and kept in replay."""
        batches, scored = [], 0
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(self.trials):
                ro = self.env.rollout(self.max_actions, self.policy, break_when_any_done=True)
                scored += int(ro["next", "scored"].any())
                self.actions += ro.shape[0]
                logs["train/primitive_steps"] += float(ro["next", "repeats"].sum())
                ro.set("expert_action", expert_labels(ro))
                updates.costs.apply(ro)
                batches.append(
                    multi_step(ro, gamma=updates.gamma, n_steps=int(updates.algo.n_steps))
                )
        batch = torch.cat(batches)
        _tabular_step(updates.loss, updates.optim, batch)
        if updates.replay is not None:
            updates.replay.extend(batch.select(*updates.keep, strict=False).reshape(-1))
        logs["train/dagger_actions"] = float(self.actions)
        logs["train/dagger_success_rate"] = scored / self.trials


def train_stage(run: _Run, stage: Stage, end: int, stop: StopFlag) -> None:
    """Run one stage of a tabular run until its frame counter reaches ``end`` (or a stop).

    Builds the stage's behaviour (``stage.behaviour``; the constructed states first, when the
    stage needs them), its Boltzmann schedule, curriculum and replay, restored from the
    checkpoint when the run stopped in this stage; then collects, updates the table
    (:class:`_Updates`), logs, and leaves evaluations and checkpoints to the run's schedule.
    """
    cfg, algo, tables = run.cfg, run.cfg.algo, run.tables
    if stage.name == "constructed" and run.partition is None:
        cells, init = construct_states(
            tables["grid"], tables["grid_visits"], _grid_shape(run.design)
        )
        run.partition, tables["constructed"] = cells.mapping, init
        run.recorder.log(run.frames, {"train/constructed_states": float(cells.num_states)})
    value, learned, temps = stage.behaviour(
        tables, run.num_actions, algo, run.partition, run.design
    )
    boltzmann = BoltzmannPolicy(
        run.num_actions,
        temperature_init=float(algo.temperature_init),
        temperature_end=float(algo.temperature_end),
        # by default the temperature falls over the stage's own budget
        annealing_num_steps=int(algo.temperature_frames or stage.frames),
        scale_key="temperature_scale" if temps is not None else None,
        relative=bool(algo.get("temperature_relative", False)),
    )
    lem = _curriculum(algo) if algo.lem and stage.shooting else None
    replay = _replay_buffer(algo) if learned is not None else None
    resumed = run.saved.get("stage") == stage.name
    if resumed and "boltzmann" in run.saved:  # a stage that ended before its first frame has none
        boltzmann.load_state_dict(run.saved["boltzmann"])
        if lem is not None and "lem" in run.saved:
            lem.load_state_dict(run.saved["lem"])
        if replay is not None and "replay" in run.saved:
            replay.load_state_dict(run.saved["replay"])
    policy = TensorDictSequential(*[m for m in (temps, value, boltzmann) if m is not None])
    run.current.update(
        stage=stage.name, policy=policy, boltzmann=boltzmann, lem=lem, replay=replay, held=None
    )
    if stage is run.final:
        run.eval_env.close()
        run.eval_env = run.final_env()
    # the stage's env but for its seed and curriculum: the demonstrations play it too
    stage_env = {**stage.env_kwargs(algo, run.partition, run.design), **stage.overrides}
    handover = float(algo.get("handover_share", 0.0)) if stage.shooting else 0.0
    env = make_soccer_env(
        cfg.env,
        stage.keys,
        seed=cfg.seed + run.frames,
        lem=lem,
        count_steps=handover > 0,
        **stage_env,
    )
    behaviour = _handed_over(policy, algo, handover, seed=cfg.seed + run.frames + 5_000_011)
    updates = None
    if learned is not None:
        visits = tables.get(f"{stage.name}_visits", torch.zeros(learned.num_states))
        tables[f"{stage.name}_visits"] = visits
        updates = _Updates(stage, algo, learned, stage.gamma(algo), replay, visits)
        if int(algo.get("demo_trials", 0)) and stage.shooting:
            demos = _stage_demos(cfg, stage, updates.loss, run.recorder, run.frames, **stage_env)
            updates.demos = demos
        updates.held = _unplain(run.saved.get("held")) if resumed else None
    learns_shooting = updates is not None and stage.shooting
    dagger = _DaggerRounds.of(run, stage, policy, stage_env) if learns_shooting else None
    collector = builders.make_collector(
        cfg.collector, [env], behaviour, total_frames=end - run.frames, seed=cfg.seed + run.frames
    )
    logs, stats = run.train_logs, run.stats
    # a NaN stops the run before a checkpoint, or the next action, takes it
    weights = {f"the {stage.name} table": learned} if learned is not None else None
    try:
        for data in collector:
            # collect
            stats.update(data)
            before, run.frames = run.frames, run.frames + data.numel()
            run.recorder.advance(data.numel())
            boltzmann.step(data.numel())
            nxt = data["next"]
            ended = nxt["done"].reshape(-1)
            logs["train/primitive_steps"] += float(nxt["repeats"].sum())
            if ended.any():
                logs["train/success_rate"] = float(nxt["scored"].reshape(-1)[ended].float().mean())
            if "handover" in data.keys():  # the share of actions the controller took
                logs["train/handover_share"] = float(data["handover"].float().mean())
            # loss, backward, step: one exact tabular update per distinct pair
            if updates is not None:
                updates(data, logs)
                if dagger is not None and dagger.due(before, run.frames):
                    dagger.play(updates, logs)
                run.current["held"] = updates.held
                tables[stage.name] = learned.table.detach()
            # log
            logs["train/temperature"] = boltzmann.temperature
            logs["train/stage"] = float(run.stages.index(stage))
            if lem is not None:
                logs.update(lem.metrics())
            run.schedule.check(logs, run.frames, weights)
            run.schedule.after_batch(before, run.frames, lambda: {**logs, **stats.pop()})
            if stop.requested:
                break
    finally:
        collector.shutdown()
        if dagger is not None:
            dagger.env.close()


def train_qlearn(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """Run the stages of a tabular recipe, one :func:`train_stage` each, into ``run_dir``.

    The stages come from :func:`plan_stages`, on one frame counter; a stage the counter has
    passed is skipped. With ``cfg.resume`` set, continue from the last checkpoint: the tables,
    the stage, the temperature schedule, the curriculum, the replay and the frame counter.
    """
    run_dir, algo = Path(run_dir), cfg.algo
    ckpt, frames = start_run(cfg)
    stages = plan_stages(cfg)
    tables: dict[str, torch.Tensor] = dict(ckpt["tables"]) if ckpt else {}
    if algo.goal_run is not None:
        tables["goal"] = _loaded_table(algo.goal_run, ("goal", "main"))
    if algo.keeper_run is not None:
        tables["keeper"] = _loaded_table(algo.keeper_run, ("keeper",))
    run = _Run(
        cfg,
        run_dir,
        stages,
        tables,
        partition=ckpt.get("partition") if ckpt else None,
        saved=ckpt.get("stage_state", {}) if ckpt else {},
        design=design_state(choice(algo.get("design", "grid")), cfg.env),
        frames=frames,
    )
    # the constructed states' partition is known only once its stage starts: rebuilt then
    run.eval_env = run.final_env()
    run.num_actions = run.eval_env.action_spec.shape[-1]
    run.config, _, run.recorder = open_run(cfg, run_dir, ckpt, frames)
    run.stats = EpisodeStats()
    steps = float(ckpt.get("primitive_steps", 0.0)) if ckpt else 0.0
    if ckpt and ckpt.get("dagger_actions"):
        run.train_logs["train/dagger_actions"] = float(ckpt["dagger_actions"])
    run.train_logs["train/primitive_steps"] = steps
    run.schedule = Schedule(cfg, run.recorder, run.evaluate, run.checkpoint, frames, run_dir)
    finished = False
    try:
        with StopFlag() as stop:
            end = 0
            for stage in stages:
                end += stage.frames
                if run.frames >= end:
                    continue
                train_stage(run, stage, end, stop)
                if stop.requested:
                    break
            if not stop.requested and run.current["stage"] != run.final.name:
                # a final stage without frames of its own: only its evaluation remains, and the
                # last stage's schedule, curriculum, replay and held windows are not its own
                value = run.final.behaviour(tables, run.num_actions, algo, None, run.design)[0]
                run.current.update(
                    stage=run.final.name,
                    policy=TensorDictSequential(value, final_boltzmann(algo, run.num_actions)),
                    boltzmann=None,
                    lem=None,
                    replay=None,
                    held=None,
                )
            finished = run.schedule.finish(run.frames)
    finally:
        plot = run.recorder.close(title=run_dir.name)
    OmegaConf.save(
        OmegaConf.create({"stages": [s.__dict__ for s in stages]}), run_dir / "stages.yaml"
    )
    return run_summary(
        run_dir,
        frames=run.frames,
        buffer_size=0,
        finished=finished,
        last_eval=run.schedule.last_eval,
        plot=plot,
    )
