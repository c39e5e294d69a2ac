"""Contract and convergence tests of TabularQLoss."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reverie.losses.tabular_q import TabularQLoss
from reverie.modules.qtable import QTable

# A deterministic chain: states 0..3, actions 0 (left) and 1 (right); reaching 3 ends with
# reward 3. State 4 is a trap: action 0 in state 0 leads there and the episode ends with 0.
NEXT = torch.tensor([[4, 1], [0, 2], [1, 3], [3, 3], [4, 4]])
REWARD = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 3.0], [0.0, 0.0], [0.0, 0.0]])
TERMINAL = torch.tensor([False, False, False, True, True])


def _value_iteration(gamma: float, sweeps: int = 200) -> torch.Tensor:
    q = torch.zeros(5, 2)
    for _ in range(sweeps):
        end = TERMINAL[NEXT]
        q = REWARD + gamma * q.max(-1).values[NEXT] * (~end)
    q[TERMINAL] = 0.0
    return q


def _batch(states, actions) -> TensorDict:
    states, actions = torch.as_tensor(states), torch.as_tensor(actions)
    nxt = NEXT[states, actions]
    return TensorDict(
        {
            "discrete_state": states[:, None],
            "action": torch.nn.functional.one_hot(actions, 2).bool(),
            "next": {
                "discrete_state": nxt[:, None],
                "reward": REWARD[states, actions][:, None],
                "terminated": TERMINAL[nxt][:, None],
                "done": TERMINAL[nxt][:, None],
            },
        },
        [states.numel()],
    )


def test_one_sgd_step_is_the_watkins_update():
    table = QTable(5, 2)
    with torch.no_grad():
        table.table.copy_(torch.randn(5, 2))
    before = table.table.detach().clone()
    loss = TabularQLoss(table, gamma=0.8)
    optim = torch.optim.SGD(table.parameters(), lr=0.3)
    td = _batch([1], [1])
    out = loss(td)
    optim.zero_grad()
    out["loss_qvalue"].backward()
    optim.step()
    expected = 0.7 * before[1, 1] + 0.3 * (0.0 + 0.8 * before[2].max())
    assert torch.allclose(table.table[1, 1], expected)
    changed = (table.table.detach() != before).sum()
    assert changed == 1
    assert set(out.keys()) == set(loss.out_keys)


def test_terminal_transitions_do_not_bootstrap():
    table = QTable(5, 2, init=1.0)
    loss = TabularQLoss(table, gamma=0.9)
    optim = torch.optim.SGD(table.parameters(), lr=1.0)
    loss(_batch([2], [1]))["loss_qvalue"].backward()
    optim.step()
    assert torch.isclose(table.table[2, 1], torch.tensor(3.0))


def test_repeated_pairs_move_an_entry_by_one_update_of_the_mean_target():
    table = QTable(5, 2)
    loss = TabularQLoss(table, gamma=0.8)
    optim = torch.optim.SGD(table.parameters(), lr=0.5)
    loss(_batch([2, 2, 2], [1, 1, 1]))["loss_qvalue"].backward()
    optim.step()
    assert torch.isclose(table.table[2, 1], torch.tensor(1.5))


@pytest.mark.parametrize("gamma", [0.8, 0.1])
def test_updates_converge_to_value_iteration(gamma):
    torch.manual_seed(0)
    table = QTable(5, 2)
    loss = TabularQLoss(table, gamma=gamma)
    optim = torch.optim.SGD(table.parameters(), lr=0.5)
    pairs = torch.cartesian_prod(torch.arange(3), torch.arange(2))
    for _ in range(300):
        order = pairs[torch.randperm(len(pairs))]
        for s, a in order:
            optim.zero_grad()
            loss(_batch([s], [a]))["loss_qvalue"].backward()
            optim.step()
    q_star = _value_iteration(gamma)
    assert torch.allclose(table.table.detach()[:3], q_star[:3], atol=1e-4)


def test_set_keys_and_gradients():
    table = QTable(5, 2)
    loss = TabularQLoss(table, gamma=0.8)
    loss.set_keys(reward="bonus", action="act", terminated="end")
    td = _batch([0, 1], [1, 1])
    td.rename_key_("action", "act")
    td["next"].rename_key_("reward", "bonus")
    td["next"].rename_key_("terminated", "end")
    td["next", "bonus"] += 1.0
    td_before = td.clone()
    out = loss(td)
    out["loss_qvalue"].backward()
    assert table.table.grad.abs().sum() > 0
    assert ("next", "bonus") in loss.in_keys
    assert (td == td_before).all()


def test_gamma_is_checked():
    with pytest.raises(ValueError, match="gamma"):
        TabularQLoss(QTable(2, 2), gamma=1.5)
