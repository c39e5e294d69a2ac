"""The tabular family's stages: what each carries, and how a run is planned into them."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torchrl.data as torchrl_data
import torchrl.envs.transforms as torchrl_transforms
from omegaconf import OmegaConf

from reverie.algos.tabular import (
    BALL_GOAL,
    KEEPER,
    Stage,
    make_soccer_env,
    plan_stages,
    state_sizes,
)
from reverie.modules.qtable import QTable, SumQ, SwitchQ

ALGO = OmegaConf.create(
    {
        "gamma": 0.8,
        "keeper_gamma": 0.1,
        "max_repeats": 20,
        "switch_rule": "keeper_large",
        "new_state_temperature": 10.0,
    }
)


def _cfg(total=100, **algo):
    base = {
        "coordination": "none",
        "states": "grid",
        "construct_frames": 40,
        "goal_run": None,
        "keeper_run": None,
        "goal_frames": 50,
        "keeper_frames": 20,
    }
    env = {"reward_mode": algo.pop("reward_mode", "shoot")}
    return OmegaConf.create({"total_frames": total, "env": env, "algo": {**base, **algo}})


@pytest.mark.parametrize(
    "overrides, names",
    [
        ({}, ["main"]),
        ({"reward_mode": "avoid"}, ["keeper"]),
        ({"states": "actions"}, ["grid", "constructed"]),
        ({"coordination": "learn"}, ["goal", "keeper", "learn"]),
        ({"coordination": "switch", "goal_run": "/g"}, ["keeper", "switch"]),
        ({"coordination": "sum", "goal_run": "/g", "keeper_run": "/k"}, ["sum"]),
    ],
)
def test_a_run_is_planned_into_stages_that_share_its_frames(overrides, names):
    stages = plan_stages(_cfg(**overrides))
    assert [s.name for s in stages] == names
    assert sum(s.frames for s in stages) == 100
    assert [s.learns for s in stages] == [n not in ("sum", "switch") for n in names]


def test_a_stage_records_only_its_name_frames_and_learns():
    # stages.yaml writes each stage's __dict__: the rest is derived from the name
    assert [f.name for f in dataclasses.fields(Stage)] == ["name", "frames", "learns"]
    assert Stage("goal", 5).__dict__ == {"name": "goal", "frames": 5, "learns": True}


def test_a_stage_carries_its_keys_env_and_discount():
    goal, keeper, learn = Stage("goal", 1), Stage("keeper", 1), Stage("learn", 1)
    assert goal.keys == (BALL_GOAL,) and keeper.keys == (KEEPER,)
    assert learn.keys == (BALL_GOAL, KEEPER)
    assert goal.overrides == {"keeper": False, "reward_mode": "shoot"}
    assert keeper.overrides == {"keeper": True, "reward_mode": "avoid"}
    assert Stage("main", 1).overrides == {} and learn.overrides == {}
    assert goal.gamma(ALGO) == 0.8 and keeper.gamma(ALGO) == 0.1 and learn.gamma(ALGO) == 0.8
    shooting = {n: Stage(n, 1).shooting for n in ("main", "goal", "keeper", "sum", "learn")}
    assert shooting == {"main": True, "goal": True, "keeper": False, "sum": False, "learn": True}
    partition = torch.tensor([0, 0, 1])
    assert learn.env_kwargs(ALGO, partition, None)["occluded"] is True
    assert learn.env_kwargs(ALGO, partition, None)["partition"] is None
    merged = Stage("constructed", 1).env_kwargs(ALGO, partition, None)
    assert merged["partition"] is partition and merged["occluded"] is False
    assert merged["max_repeats"] == 20


def test_a_stage_makes_its_table_from_the_runs_tables():
    main = torch.arange(319 * 9, dtype=torch.float32).reshape(319, 9)
    value, learned, temps = Stage("main", 1).behaviour({"main": main}, 9, ALGO)
    assert isinstance(value, QTable) and learned is value and temps is None
    assert torch.equal(learned.table, main)
    # constructed: one row per merged state of the partition
    partition = torch.tensor([0, 1, 1, 2])
    value, learned, _ = Stage("constructed", 1).behaviour({}, 9, ALGO, partition)
    assert learned.table.shape == (3, 9)
    # the partition counts only for the constructed stage
    assert Stage("grid", 1).behaviour({}, 9, ALGO, partition)[1].table.shape == (319, 9)
    # sum and switch play their two tables and learn none
    for name, kind in (("sum", SumQ), ("switch", SwitchQ)):
        value, learned, temps = Stage(name, 1).behaviour({}, 9, ALGO)
        assert isinstance(value, kind) and learned is None and temps is None


def test_only_a_trial_that_ends_without_a_goal_is_penalised():
    from tensordict import TensorDict

    from reverie.algos.tabular import LearnerCosts

    # a goal, the robot off the field, the time limit, a step on
    flags = {
        "scored": [[True], [False], [False], [False]],
        "terminated": [[True], [True], [False], [False]],
        "truncated": [[False], [False], [True], [False]],
    }
    nxt = {k: torch.tensor(v) for k, v in flags.items()}
    data = TensorDict({"next": {**nxt, "reward": torch.tensor([[3.0], [0.0], [0.0], [0.0]])}}, [4])
    LearnerCosts().apply(data)
    assert data["next", "reward"].reshape(-1).tolist() == [3.0, 0.0, 0.0, 0.0]
    LearnerCosts(failure_penalty=1.0).apply(data)
    assert data["next", "reward"].reshape(-1).tolist() == [3.0, -1.0, 0.0, 0.0]
    LearnerCosts(action_cost=0.25).apply(data)  # a cost on every action
    assert data["next", "reward"].reshape(-1).tolist() == [2.75, -1.25, -0.25, -0.25]
    LearnerCosts(timeout_penalty=0.5).apply(data)  # a cost on the time limit's end
    assert data["next", "reward"].reshape(-1).tolist() == [2.75, -1.25, -0.75, -0.25]


class FoldCollision(torchrl_transforms.Transform):
    """A state transform of a user: ``discrete_state * 2 + collision`` (twice the states)."""

    def __init__(self):
        super().__init__(in_keys=["discrete_state"], out_keys=["discrete_state"])

    def _call(self, tensordict):
        state, hit = tensordict.get("discrete_state"), tensordict.get("collision")
        return tensordict.set("discrete_state", state * 2 + hit.reshape(state.shape).long())

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def _inv_call(self, tensordict):  # the primitives' state comparison sees the plain state
        if "discrete_state" in tensordict.keys():
            tensordict.set("discrete_state", tensordict.get("discrete_state") // 2)
        return tensordict

    def transform_observation_spec(self, observation_spec):
        """``discrete_state`` has twice the states."""
        old = observation_spec["discrete_state"]
        observation_spec["discrete_state"] = torchrl_data.Categorical(
            old.space.n * 2, shape=old.shape, dtype=old.dtype, device=old.device
        )
        return observation_spec


FOLD = "algo.state_transforms=[{_target_:tests.pipeline.test_tabular_stages.FoldCollision}]"


def test_a_users_state_transform_reaches_the_loop_and_sizes_its_table(tmp_path):
    from reverie.algos.tabular import train_qlearn
    from reverie.pipeline.checkpoint import load_checkpoint
    from reverie.pipeline.cli import compose_run_config, validate
    from reverie.pipeline.recorder import MetricsCSV

    assert state_sizes((BALL_GOAL,), extra=[{"_target_": f"{__name__}.FoldCollision"}]) == [638]
    run = tmp_path / "run"
    args = ["recipe=qlearn_shoot_grid", "total_frames=40", "eval_every=40", "eval_episodes=2"]
    args += ["checkpoint_every=40", "env.time_limit=60", "logger.progress=false", FOLD]
    cfg = compose_run_config([*args, f"run_dir={run}"])
    validate(cfg)
    train_qlearn(cfg, run)
    table = load_checkpoint(run)["tables"]["main"]
    assert tuple(table.shape) == (638, 9)
    # every env of the stage carries it: its spec and its states are the folded ones
    kwargs = plan_stages(cfg)[0].env_kwargs(cfg.algo, None, None)
    env = make_soccer_env(cfg.env, (BALL_GOAL,), seed=0, **kwargs)
    assert env.observation_spec[BALL_GOAL].space.n == 638
    assert type(env.transform[-1]).__name__ == "FoldCollision"
    assert [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("eval/success_rate")]
    bad = compose_run_config(["recipe=qlearn_keeper_sum", FOLD])
    with pytest.raises(ValueError, match="coordination=none and states=grid only"):
        validate(bad)
