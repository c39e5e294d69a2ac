"""Tests of EasyMissions (Learning from Easy Missions) on the corridor env."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from reverie.transforms.curriculum import EasyMissions, mission_stages
from reverie.transforms.primitives import RepeatUntilStateChange
from tests.transforms._corridor import Bins, Corridor

RIGHT = torch.nn.functional.one_hot(torch.tensor(0), 3).bool()
STAY = torch.nn.functional.one_hot(torch.tensor(2), 3).bool()


def _walk(env, episodes, action):
    for _ in range(episodes):
        env.rollout(100, lambda td: td.set("action", action), break_when_any_done=True)


def test_mission_stages():
    assert mission_stages(step=0.5) == [(0.0, 1.0), (0.5, 1.0), (1.0, 1.0)]
    assert mission_stages(start=1.0, keeper_speeds=(0.0, 0.5, 1.0)) == [
        (1.0, 0.0),
        (1.0, 0.5),
        (1.0, 1.0),
    ]
    # a curriculum that stops short of arbitrary starts, then schedules the keeper there
    assert mission_stages(start=0.2, step=0.1, end=0.4, keeper_speeds=(0.0, 1.0)) == [
        (0.2, 0.0),
        (0.3, 0.0),
        (0.4, 0.0),
        (0.4, 1.0),
    ]
    assert mission_stages(start=0.25, end=0.25, keeper_speeds=(0.0, 1.0)) == [
        (0.25, 0.0),
        (0.25, 1.0),
    ]
    with pytest.raises(ValueError, match="step"):
        mission_stages(step=0.0)
    with pytest.raises(ValueError, match="end=0.2"):
        mission_stages(start=0.5, end=0.2)


def test_success_advances_the_mission_and_then_the_keeper():
    lem = EasyMissions(mission_stages(step=0.5, keeper_speeds=(0.0, 1.0)), window=3, threshold=0.6)
    env = TransformedEnv(Corridor(time_limit=30), Compose(Bins(3), RepeatUntilStateChange(), lem))
    check_env_specs(env)
    env.reset()
    assert env.base_env.mission == 0.0 and env.base_env.keeper_speed == 0.0
    _walk(env, 3, RIGHT)  # three successes open stage 1
    assert lem.mission == 0.5 and lem.metrics()["train/lem_stage"] == 1.0
    env.reset()
    assert env.base_env.mission == 0.5
    _walk(env, 6, RIGHT)
    assert (lem.mission, lem.keeper_speed) == (1.0, 1.0)
    env.reset()
    assert env.base_env.keeper_speed == 1.0


def test_failures_hold_the_stage():
    lem = EasyMissions(mission_stages(step=0.5), window=2, threshold=0.5)
    env = TransformedEnv(Corridor(time_limit=5), lem)
    _walk(env, 5, STAY)
    assert lem.mission == 0.0 and lem.success_rate() == 0.0
    assert int(lem.episodes) == 5


def test_state_dict_restores_the_stage_on_a_fresh_env():
    lem = EasyMissions(mission_stages(step=0.25), window=2, threshold=0.5)
    env = TransformedEnv(Corridor(time_limit=30), lem)
    _walk(env, 4, RIGHT)
    assert lem.mission == 0.5
    state = lem.state_dict()
    fresh = EasyMissions(mission_stages(step=0.25), window=2, threshold=0.5)
    fresh.load_state_dict(state)
    env2 = TransformedEnv(Corridor(time_limit=30), fresh)
    env2.reset()
    assert env2.base_env.mission == 0.5  # the first episode already plays the restored stage
    assert fresh.metrics()["train/mission"] == 0.5


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="window"):
        EasyMissions([(0.0, 0.0)], window=0)
    with pytest.raises(ValueError, match="stage"):
        EasyMissions([])
