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


def test_the_expert_margin_lifts_the_label_until_it_leads_then_stops():
    # state 1: Q = [0.5, 0.45]; the expert chose action 1, which must lead by 0.1
    table = QTable(5, 2)
    with torch.no_grad():
        table.table[1] = torch.tensor([0.5, 0.45])
    loss = TabularQLoss(table, gamma=0.8, expert_weight=1.0, expert_margin=0.1)
    optim = torch.optim.SGD(table.parameters(), lr=0.02)
    td = _batch([1, 1], [0, 0])
    td["expert_action"] = torch.tensor([1, -1])  # the second row carries no label
    for _ in range(40):
        optim.zero_grad()
        loss(td)["loss_expert"].backward()
        optim.step()
    q = table.table.detach()[1]
    # each step moves both entries by lr until the lead reaches the margin, then nothing
    assert q[1] - q[0] >= 0.1 - 1e-6
    assert q[1] - q[0] <= 0.1 + 0.04 + 1e-6
    assert float(loss(td)["loss_expert"]) == pytest.approx(0.0, abs=1e-6)
    # no label, or no weight: no term at all
    assert "loss_expert" not in TabularQLoss(table, gamma=0.8)(td).keys()
    assert "loss_expert" not in loss(_batch([1], [0])).keys()


def test_the_expert_margin_is_checked():
    with pytest.raises(ValueError, match="expert_weight"):
        TabularQLoss(QTable(2, 2), gamma=0.8, expert_weight=-1.0)


def test_gamma_is_checked():
    with pytest.raises(ValueError, match="gamma"):
        TabularQLoss(QTable(2, 2), gamma=1.5)


def test_multi_step_sums_rewards_and_moves_the_end_flags_with_the_next_state():
    from reverie.losses.tabular_q import multi_step

    # two episodes in one batch: states 0 1 2 (terminated after 2), then 5 6 7 (cut by the batch)
    state = torch.tensor([0, 1, 2, 5, 6, 7])
    reward = torch.tensor([0.0, 1.0, 3.0, 0.0, 0.0, 2.0])
    terminated = torch.tensor([False, False, True, False, False, False])
    td = TensorDict(
        {
            "discrete_state": state,
            "action": torch.nn.functional.one_hot(torch.zeros(6, dtype=torch.long), 2).bool(),
            "next": {
                "discrete_state": torch.tensor([1, 2, 3, 6, 7, 8]),
                "reward": reward[:, None],
                "terminated": terminated[:, None],
                "done": terminated[:, None],
            },
        },
        [6],
    )
    out = multi_step(td, gamma=0.5, n_steps=3)
    assert out["steps_to_next_obs"].flatten().tolist() == [3, 2, 1, 3, 2, 1]
    assert out["next", "discrete_state"].tolist() == [3, 3, 3, 8, 8, 8]
    # the windows stop at the terminal step, which they carry, and at the batch's end
    assert out["next", "terminated"].flatten().tolist() == [True, True, True, False, False, False]
    expected = [0 + 0.5 * 1 + 0.25 * 3, 1 + 0.5 * 3, 3.0, 0 + 0 + 0.25 * 2, 0 + 0.5 * 2, 2.0]
    assert torch.allclose(out["next", "reward"].flatten(), torch.tensor(expected))
    assert out["discrete_state"].tolist() == state.tolist()  # the start states stay
    assert multi_step(td, gamma=0.5, n_steps=1) is td
    with pytest.raises(ValueError, match="n_steps"):
        multi_step(td, gamma=0.5, n_steps=0)


def test_the_bootstrap_is_discounted_by_the_steps_to_the_next_state():
    table = QTable(4, 2)
    table.table.data[3] = torch.tensor([2.0, 1.0])
    td = TensorDict(
        {
            "discrete_state": torch.tensor([0]),
            "action": torch.tensor([[True, False]]),
            "steps_to_next_obs": torch.tensor([[3]]),
            "next": {
                "discrete_state": torch.tensor([3]),
                "reward": torch.tensor([[1.0]]),
                "terminated": torch.tensor([[False]]),
                "done": torch.tensor([[False]]),
            },
        },
        [1],
    )
    optim = torch.optim.SGD(table.parameters(), lr=1.0)
    TabularQLoss(table, gamma=0.5)(td)["loss_qvalue"].backward()
    optim.step()
    assert float(table.table.detach()[0, 0]) == pytest.approx(1.0 + 0.5**3 * 2.0)


@pytest.mark.parametrize("n", [4, 8])
def test_windows_held_across_batches_match_one_long_batch(n):
    # the training loop holds each batch's last n - 1 transitions until the next batch fills
    # their windows: batch by batch, the n-step transitions are those of the whole sequence
    from reverie.algos.tabular import _windows
    from reverie.losses.tabular_q import multi_step

    gen = torch.Generator().manual_seed(0)
    states = torch.randint(0, 4, (23,), generator=gen)
    actions = torch.randint(0, 2, (23,), generator=gen)
    whole = _batch(states, actions)
    whole["next", "done"][[6, 15]] = True  # two more episode ends inside the sequence
    parts, held = [], None
    for chunk in whole.split(5):  # with n = 8 the first batch gives nothing yet
        batch, held = _windows(chunk, held, gamma=0.8, n=n)
        parts.append(batch)
    joined = torch.cat(parts)
    expected = multi_step(whole, gamma=0.8, n_steps=n)[: whole.shape[0] - (n - 1)]
    assert joined.shape == expected.shape and held.shape[0] == n - 1
    for key in (("next", "reward"), ("next", "discrete_state"), "steps_to_next_obs"):
        assert torch.allclose(joined[key].float(), expected[key].float()), key
    assert torch.equal(joined["next", "terminated"], expected["next", "terminated"])
