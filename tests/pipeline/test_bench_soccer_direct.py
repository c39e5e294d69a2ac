"""The soccer benchmark of the tabular learners on the camera state, on the real env."""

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


def test_q_learning_moves_towards_the_discounted_max_of_the_next_state():
    s = direct.Settings(learner="q_learning", seed=0, primitives=1, alpha=0.5, gamma=0.9)
    ql = direct.QLearning(3, 2, s, np.random.default_rng(0))
    ql.q[1] = [0.2, 0.8]
    # decisions (state, action, primitive index): state 0 for 2 primitives, then 1 until 5
    ql.learn([(0, 1, 0), (1, 0, 2)], "goal", 5)
    assert np.isclose(ql.q[0, 1], 0.5 * 0.9**2 * 0.8)  # the max of state 1, not its action 0
    assert np.isclose(ql.q[1, 0], 0.2 + 0.5 * (0.9**3 - 0.2))
    ql.learn([(2, 0, 0)], "robot_out", 1)
    assert np.isclose(ql.q[2, 0], 0.5 * 0.9 * -1.0)  # the end is one primitive on


def test_dyna_q_backs_up_the_expected_target_of_every_counted_outcome():
    s = direct.Settings(learner="dyna_q", seed=0, primitives=1, gamma=0.5, plan_per_decision=0)
    dq = direct.DynaQ(2, 1, s, np.random.default_rng(0))
    dq.learn([(0, 0, 0)], "goal", 1)  # state 0 then a goal one primitive on: 0.5
    dq.learn([(0, 0, 0)], "robot_out", 2)  # the same pair, then a failure two on: -0.25
    dq.learn([(0, 0, 0)], "robot_out", 2)
    assert dq.backups == 0 and sum(dq.model[(0, 0)].values()) == 3
    dq.backup((0, 0))
    assert np.isclose(dq.q[0, 0], (0.5 - 2 * 0.25) / 3)
    s.plan_per_decision = 4
    dq.learn([(1, 0, 0), (0, 0, 1)], "goal", 2)  # 2 decisions, so 8 backups after the trial
    assert dq.backups == 9


def test_stalls_say_what_a_time_out_ends_seeing():
    design = {**direct.ceiling.design_of(*direct.DESIGN, []), "memory": "none"}
    player = direct.ceiling.Player(design, 0)
    states = player.states
    both = next(i for i in range(states.num_states) if "lost" not in str(states.decode(i)))
    lost = next(
        i
        for i in range(states.num_states)
        if all(sub[0] == "lost" for o, sub in states.decode(i).items() if o in ("ball", "goal"))
    )
    trials = [
        {"end": "timeout", "states": [lost, both, both], "agree": 1, "ball_distance": 0.4},
        {"end": "timeout", "states": [both, lost], "agree": 0, "ball_distance": 2.0},
        {"end": "goal", "states": [lost, both, lost], "agree": 3, "ball_distance": 0.0},
    ]
    out = direct.stalls(states, player.kinds, trials)
    player.env.close()
    assert out["timeouts"] == 2
    assert out["in_view"] == {"both": 1, "neither": 1}
    assert np.isclose(out["ball_distance_m"], 1.2) and out["tail_states"] == 2.0
    assert np.isclose(out["agreement"], 4 / 8)


@pytest.mark.parametrize("learner", direct.LEARNERS)
def test_a_short_run_learns_from_the_controller_and_records_its_seed(learner, tmp_path):
    s = direct.Settings(learner=learner, seed=0, primitives=600, demo_trials=4, trials=3)
    row = direct.train(s)
    assert row["primitives"] >= 600 and row["demo_primitives"] > 0
    assert set(row["greedy"]) == {"success", "ends", "stalls"}
    assert row["greedy"]["stalls"]["timeouts"] == row["greedy"]["ends"].get("timeout", 0)
    assert sum(row["greedy"]["ends"].values()) == 3 == sum(row["sampled"]["ends"].values())
    out = tmp_path / "direct.json"
    direct.record(out, row, "python soccer_direct.py")
    saved = json.loads(out.read_text())
    assert saved["summary"][learner]["success_greedy"] == [row["greedy"]["success"]]
    assert {"command", "date", "machine", "budget"} <= set(saved)
