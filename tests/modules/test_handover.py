"""Handover: the learner rolls in, the true-state controller rolls out, on the real soccer env."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictSequential

from reverie.algos import tabular
from reverie.envs.soccer_controller import ShootController, shoot_action
from reverie.modules.handover import Handover
from reverie.modules.qtable import BoltzmannPolicy, QTable
from reverie.pipeline import cli

STATES = 11484  # the wide_near design's ball-goal states


def _env(seed: int = 0):
    cfg = cli.compose_run_config(["recipe=qlearn_shoot_lem", "env.time_limit=80"])
    design = tabular.design_state("wide_near", cfg.env)
    return tabular.make_soccer_env(
        cfg.env, ("discrete_state",), seed=seed, max_repeats=30, design=design, count_steps=True
    )


def _learner():
    table = QTable(STATES, 9)
    return TensorDictSequential(table, BoltzmannPolicy(9, temperature_init=1.0))


def _trials(rollout):
    """Per trial: its steps' (step_count, handover, action index, controller's action)."""
    trials, current = [], []
    for row in rollout.unbind(0):
        action = int(row["action"].float().argmax())
        current.append(
            (int(row["step_count"]), bool(row["handover"]), action, shoot_action(row["state"]))
        )
        if bool(row["next", "done"]):
            trials.append(current)
            current = []
    return trials


def test_the_controller_takes_over_after_the_roll_in_and_keeps_the_trial():
    env = _env()
    policy = Handover(_learner(), ShootController(), share=1.0, max_roll_in=4, seed=0)
    rollout = env.rollout(300, policy, break_when_any_done=False)
    trials = _trials(rollout)
    assert len(trials) >= 3
    for steps in trials:
        flags = [handed for _, handed, _, _ in steps]
        # once handed over, the trial stays with the controller, from step 0 .. 4 on
        start = flags.index(True) if True in flags else len(flags)
        assert all(flags[start:]) and not any(flags[:start])
        assert start <= 4 or start == len(flags)
        assert [count for count, _, _, _ in steps] == list(range(len(steps)))
        # the handed-over actions are the controller's, on the true state
        assert all(a == expert for _, handed, a, expert in steps if handed)
    # the learner's own actions (uniform Boltzmann on a zero table) are not the controller's
    own = [(a, expert) for trial in trials for _, handed, a, expert in trial if not handed]
    assert own and any(a != expert for a, expert in own)


def test_no_share_no_handover_and_bad_settings_are_refused():
    env = _env(1)
    rollout = env.rollout(
        60,
        Handover(_learner(), ShootController(), share=0.0, max_roll_in=0, seed=0),
        break_when_any_done=False,
    )
    assert not rollout["handover"].any()
    with pytest.raises(ValueError, match="share must lie in \\[0, 1\\], got 1.5"):
        Handover(_learner(), ShootController(), share=1.5, max_roll_in=3, seed=0)
    with pytest.raises(ValueError, match="max_roll_in must be >= 0, got -1"):
        Handover(_learner(), ShootController(), share=0.5, max_roll_in=-1, seed=0)


def test_the_draws_repeat_with_the_seed():
    runs = []
    for _ in range(2):
        env = _env(2)
        torch.manual_seed(0)  # the learner's Boltzmann draws
        policy = Handover(_learner(), ShootController(), share=0.5, max_roll_in=10, seed=7)
        runs.append(env.rollout(150, policy, break_when_any_done=False)["handover"])
    assert torch.equal(runs[0], runs[1])
