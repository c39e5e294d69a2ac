"""The soccer benchmark of Sarsa(lambda) and the tabular policy gradient, on the real env."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import soccer_direct as direct  # noqa: E402


def test_lambda_returns_span_one_step_sarsa_to_monte_carlo():
    q = np.array([0.1, 0.2, 0.4])
    gaps = np.array([2, 1, 3])
    mc = direct.lambda_returns(q, gaps, 1.0, 0.9, 1.0)
    assert np.allclose(mc, [0.9**6, 0.9**4, 0.9**3])
    one_step = direct.lambda_returns(q, gaps, 1.0, 0.9, 0.0)
    assert np.allclose(one_step, [0.9**2 * 0.2, 0.9 * 0.4, 0.9**3])


def test_policy_gradient_raises_a_scoring_action_and_lowers_a_failing_one():
    s = direct.Settings(learner="policy_gradient", seed=0, primitives=1, lr=1.0)
    pg = direct.PolicyGradient(3, 4, s, np.random.default_rng(0))
    pg.baseline[:] = 0.0
    before = pg.probs(0)[2], pg.probs(1)[3]
    pg.learn([(0, 2, 0)], "goal", 1)
    pg.learn([(1, 3, 0)], "robot_out", 1)
    assert pg.probs(0)[2] > before[0]
    assert pg.probs(1)[3] < before[1]
    assert np.isclose(pg.probs(0).sum(), 1.0)


@pytest.mark.parametrize("learner", direct.LEARNERS)
def test_a_short_run_learns_from_the_controller_and_records_its_seed(learner, tmp_path):
    s = direct.Settings(learner=learner, seed=0, primitives=600, demo_trials=4, trials=3)
    row = direct.train(s)
    assert row["primitives"] >= 600 and row["demo_primitives"] > 0
    assert set(row["greedy"]) == {"success", "ends"}
    assert sum(row["greedy"]["ends"].values()) == 3 == sum(row["sampled"]["ends"].values())
    out = tmp_path / "direct.json"
    direct.record(out, row, "python soccer_direct.py")
    saved = json.loads(out.read_text())
    assert saved["summary"][learner]["success_greedy"] == [row["greedy"]["success"]]
    assert {"command", "date", "machine", "budget"} <= set(saved)
