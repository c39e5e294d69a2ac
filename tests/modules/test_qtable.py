"""Tests of the Q-table, the Boltzmann policy, the keeper coordinations and state construction."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs import ExplorationType, set_exploration_type

from reverie.algos.statespace import action_based_states, construct_states
from reverie.modules.qtable import (
    BoltzmannPolicy,
    QTable,
    StateTemperature,
    SumQ,
    SwitchQ,
    combine_tables,
)


def _td(**keys) -> TensorDict:
    return TensorDict(
        {k: torch.as_tensor(v)[:, None] for k, v in keys.items()}, [len(next(iter(keys.values())))]
    )


def _table(rows, **kw) -> QTable:
    rows = torch.as_tensor(rows, dtype=torch.float32)
    q = QTable(rows.shape[0], rows.shape[1], **kw)
    with torch.no_grad():
        q.table.copy_(rows)
    return q


def test_qtable_reads_one_or_several_state_keys():
    single = _table([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]])
    td = single(_td(discrete_state=[2, 0]))
    assert td["action_value"].tolist() == [[4.0, 5.0], [0.0, 1.0]]
    joint = QTable((3, 2), 2, in_keys=["ball", "keeper"])
    with torch.no_grad():
        joint.table.copy_(torch.arange(12.0).reshape(6, 2))
    td = joint(_td(ball=[2, 1], keeper=[1, 0]))
    assert td["action_value"][:, 0].tolist() == [10.0, 4.0]  # rows 2*2+1=5, 1*2+0=2
    with pytest.raises(ValueError, match="one state key per size"):
        QTable((3, 2), 2)


def test_boltzmann_samples_by_temperature_and_is_greedy_when_deterministic():
    torch.manual_seed(0)
    values = torch.tensor([[0.0, 1.0, 0.5]]).expand(4000, 3)
    pi = BoltzmannPolicy(3, temperature_init=1.0)
    action = pi(TensorDict({"action_value": values}, [4000]))["action"]
    assert action.dtype == torch.bool and (action.sum(-1) == 1).all()
    freq = action.float().mean(0)
    assert torch.allclose(freq, torch.softmax(values[0], -1), atol=0.03)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = pi(TensorDict({"action_value": values}, [4000]))["action"]
    assert greedy[:, 1].all()


def test_boltzmann_draws_as_torch_categorical_does():
    # the policy samples without building a distribution; the draws must be Categorical's
    values = torch.randn(5, 9) * 0.3
    pi = BoltzmannPolicy(9, temperature_init=0.2)
    for seed in range(20):
        torch.manual_seed(seed)
        action = pi(TensorDict({"action_value": values}, [5]))["action"].float().argmax(-1)
        torch.manual_seed(seed)
        expected = torch.distributions.Categorical(logits=values / 0.2).sample()
        assert torch.equal(action, expected)


def test_relative_temperature_explores_alike_at_every_value_scale():
    # far from the goal a discount of 0.8 per action shrinks values and gaps ~1000x
    torch.manual_seed(0)
    near = torch.tensor([[0.2, 1.0, 0.6]])
    far = near * 1e-3
    flat = torch.zeros(1, 3)
    values = torch.cat([near, far, flat]).repeat(3000, 1)
    relative = BoltzmannPolicy(3, temperature_init=0.5, relative=True)
    act = relative(TensorDict({"action_value": values}, [9000]))["action"].float()
    # the same share of the spread in both states: softmax((q - min) / (0.5 * spread))
    expected = torch.softmax(torch.tensor([0.0, 2.0, 1.0]), -1)
    assert torch.allclose(act[0::3].mean(0), expected, atol=0.03)
    assert torch.allclose(act[1::3].mean(0), expected, atol=0.03)
    assert torch.allclose(act[2::3].mean(0), torch.full((3,), 1 / 3), atol=0.03)
    # an absolute temperature of the same number is near uniform on the far state
    absolute = BoltzmannPolicy(3, temperature_init=0.5)
    act = absolute(TensorDict({"action_value": far.expand(3000, 3)}, [3000]))["action"].float()
    assert torch.allclose(act.mean(0), torch.full((3,), 1 / 3), atol=0.03)


def test_greedy_breaks_ties_at_random():
    # regression: argmax took action 0 in every all-zero (never rewarded) state
    torch.manual_seed(0)
    pi = BoltzmannPolicy(3)
    values = torch.tensor([[0.0, 0.0, 0.0], [0.0, 2.0, 2.0]]).repeat(3000, 1)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        action = pi(TensorDict({"action_value": values}, [6000]))["action"].float()
    zeros, tied = action[0::2].mean(0), action[1::2].mean(0)
    assert torch.allclose(zeros, torch.full((3,), 1 / 3), atol=0.03)
    assert tied[0] == 0 and torch.allclose(tied[1:], torch.full((2,), 0.5), atol=0.03)


def test_boltzmann_temperature_anneals_geometrically_and_scales_per_state():
    pi = BoltzmannPolicy(2, temperature_init=1.0, temperature_end=0.01, annealing_num_steps=100)
    pi.step(50)
    assert pi.temperature == pytest.approx(0.1)
    pi.step(1000)
    assert pi.temperature == pytest.approx(0.01)
    # near-tied values: cold is almost greedy, hot (x100) is almost uniform
    hot = BoltzmannPolicy(2, temperature_init=0.01, scale_key="temperature_scale")
    td = TensorDict(
        {
            "action_value": torch.tensor([[0.0, 0.1]]).expand(2000, 2),
            "temperature_scale": torch.cat([torch.ones(1000), torch.full((1000,), 100.0)]),
        },
        [2000],
    )
    action = hot(td)["action"].float()
    assert action[:1000, 1].mean() > 0.99
    assert 0.4 < action[1000:, 1].mean() < 0.6
    assert pi.state_dict()["steps"] == 1050


def test_sum_and_switch_coordinations():
    q_goal = _table([[1.0, 0.0], [0.0, 1.0]])
    q_keeper = _table([[0.0, 0.0], [0.0, -5.0]], in_keys=["keeper_state"])
    td = _td(discrete_state=[1, 1], keeper_state=[0, 1])
    summed = SumQ(q_goal, q_keeper)(td.clone())["action_value"]
    assert summed.tolist() == [[0.0, 1.0], [0.0, -4.0]]
    switch = SwitchQ(q_goal, q_keeper, avoid=torch.tensor([False, True]))
    out = switch(td.clone())
    assert out["action_value"].tolist() == [[0.0, 1.0], [0.0, -5.0]]
    assert out["switched"].tolist() == [False, True]
    gated = SwitchQ(
        q_goal, q_keeper, avoid=torch.tensor([False, True]), avoid_goal=torch.tensor([True, False])
    )
    assert not gated(td.clone())["switched"].any()
    with pytest.raises(ValueError, match="one flag per keeper state"):
        SwitchQ(q_goal, q_keeper, avoid=torch.tensor([True]))


def test_combined_table_starts_from_the_sum_with_hot_new_substates():
    q_goal = _table([[1.0, 0.0], [0.0, 2.0]])
    q_keeper = _table([[0.0, -1.0], [-3.0, 0.0], [0.5, 0.5]], in_keys=["keeper_state"])
    # combined ball-goal states: the two known ones and a new "occluded" sub-state
    q, new = combine_tables(q_goal, q_keeper, goal_rows=torch.tensor([0, 1, -1]))
    assert q.in_keys == ["discrete_state", "keeper_state"] and q.num_states == 9
    td = q(_td(discrete_state=[1, 2], keeper_state=[1, 2]))
    assert td["action_value"].tolist() == [[-3.0, 2.0], [0.5, 0.5]]
    assert new.tolist() == [False] * 6 + [True] * 3
    temps = StateTemperature(q, new, hot=10.0)
    policy = TensorDictSequential(temps, q, BoltzmannPolicy(2, scale_key="temperature_scale"))
    out = policy(_td(discrete_state=[0, 2], keeper_state=[0, 0]))
    assert out["temperature_scale"].tolist() == [1.0, 10.0]
    # the new table is a copy: learning it leaves the behaviours alone
    with torch.no_grad():
        q.table.add_(1.0)
    assert q_goal.table[0, 0] == 1.0


def test_action_based_states_merges_neighbours_with_the_same_action():
    # a 3x3 grid whose greedy actions form three regions, plus two off-grid "lost" cells
    grid = [
        [0, 0, 1],
        [0, 1, 1],
        [2, 2, 1],
    ]
    greedy = torch.tensor([a for row in grid for a in row] + [5, 5])
    p = action_based_states(greedy, [3, 3])
    assert p.num_states == 4
    assert p.mapping.tolist() == [0, 0, 1, 0, 1, 1, 2, 2, 1, 3, 3]
    assert p.actions.tolist() == [0, 1, 2, 5]
    # two separate patches of action 0 stay two states unless connectivity is dropped
    greedy = torch.tensor([0, 1, 0])
    assert action_based_states(greedy, [3]).num_states == 3
    assert action_based_states(greedy, [3], connected=False).num_states == 2


def test_action_based_states_attaches_unvisited_cells_to_a_neighbour():
    greedy = torch.tensor([0, 0, 7, 1, 1])
    visited = torch.tensor([True, True, False, True, True])
    p = action_based_states(greedy, [5], visited=visited)
    assert p.num_states == 2
    assert p.mapping[2] in (p.mapping[1], p.mapping[3])


def test_constructed_states_ignore_all_zero_cells_and_start_from_the_grid_values():
    # regression: cells never followed by a reward (values all 0) took argmax 0 and merged as
    # if "both forward" were their best action, and the merged table restarted from zeros
    table = torch.tensor([[0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [2.0, 0.0]])
    visits = torch.tensor([2, 9, 9, 0, 4])
    cells, init = construct_states(table, visits, [5])
    # the cells without evidence join the region next to them, not one another
    assert cells.mapping.tolist() == [0, 0, 0, 1, 1]
    assert init.tolist() == [[0.0, 1.0], [2.0, 0.0]]
    plain = action_based_states(table.argmax(-1), [5], visited=visits > 0)
    assert plain.mapping.tolist() != cells.mapping.tolist()
