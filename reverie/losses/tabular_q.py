"""Watkins' Q-learning on a table, as a loss that plain SGD turns into the tabular update."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from reverie.modules.qtable import QTable

__all__ = ["TabularQLoss", "multi_step"]


class TabularQLoss(LossModule):
    """One-step Q-learning on a :class:`~reverie.modules.qtable.QTable`.

    The loss is ``0.5 * sum_i (y_i - Q(s_i, a_i))^2 / n_i`` with the target
    ``y = r + gamma * max_a' Q(s', a')`` (no bootstrap when ``terminated``) held fixed, and
    ``n_i`` the number of samples of the batch that share ``(s_i, a_i)``. Its gradient on the
    entry ``Q(s, a)`` is ``-(mean y - Q(s, a))``, so one SGD step at learning rate ``alpha`` is

        Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + gamma max_a' Q(s', a'))

    exactly for a batch of one transition (the paper's eq. 3), and with the batch's mean target
    where a pair repeats, so a batch never moves an entry further than one update would.

    The state is read through the table's own ``in_keys``, at the root for ``s`` and under
    ``"next"`` for ``s'``. Where the batch has ``steps_to_next_obs`` (:func:`multi_step`), the
    bootstrap is discounted by ``gamma ** steps_to_next_obs``, as torchrl's ``DQNLoss`` does.

    With ``expert_weight > 0``, rows that carry an ``expert_action`` (the index an expert
    chose in ``s``) add DQfD's large-margin term (Hester et al., 2018),
    ``expert_weight * (max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E)) / m_s``, with ``m_s``
    the rows of the batch in state ``s``: it lifts the expert's action until it leads every
    other by ``expert_margin``, by at most ``alpha * expert_weight`` per step, and is 0 once it
    does. ``expert_action`` -1 marks a row without a label. It is reported as ``loss_expert``;
    the loop minimises the sum of the ``loss_*`` entries.

    Args:
        table: the table to learn.
        gamma: the discount (0.8 for shooting, 0.1 for avoiding in the paper).
        expert_weight: the weight of the large-margin term (0: plain Q-learning).
        expert_margin: the lead the expert's action must have.

    Example:
        >>> table = QTable(4, 2)
        >>> loss = TabularQLoss(table, gamma=0.8)
        >>> td = TensorDict({
        ...     "discrete_state": torch.tensor([[0]]),
        ...     "action": torch.tensor([[True, False]]),
        ...     "next": {"discrete_state": torch.tensor([[1]]), "reward": torch.tensor([[3.0]]),
        ...              "terminated": torch.tensor([[True]]), "done": torch.tensor([[True]])},
        ... }, [1])
        >>> optim = torch.optim.SGD(table.parameters(), lr=0.5)
        >>> loss(td)["loss_qvalue"].backward(); optim.step()
        >>> float(table.table[0, 0])
        1.5
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads (the state keys are the table's ``in_keys``).

        Attributes:
            action: the one-hot action taken.
            reward: the reward, read under ``"next"``.
            terminated: the true-end flag, read under ``"next"``; no bootstrap where set.
            steps_to_next_obs: the steps between ``s`` and ``s'`` (optional; 1 without it).
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        steps_to_next_obs: NestedKey = "steps_to_next_obs"
        expert_action: NestedKey = "expert_action"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_qvalue", "td_error", "q_value"]

    def __init__(
        self,
        table: QTable,
        *,
        gamma: float = 0.8,
        expert_weight: float = 0.0,
        expert_margin: float = 0.1,
    ):
        super().__init__()
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
        if expert_weight < 0 or expert_margin < 0:
            raise ValueError(
                f"expert_weight and expert_margin must be >= 0, got {expert_weight} and "
                f"{expert_margin}."
            )
        self.expert_weight, self.expert_margin = float(expert_weight), float(expert_margin)
        self.table = table
        self.register_buffer("gamma", torch.tensor(float(gamma)))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _set_in_keys(self) -> None:
        self._in_keys = self.in_keys

    @property
    def in_keys(self):
        """The keys read from the input."""
        keys = self.tensor_keys
        states = list(self.table.in_keys)
        nxt = [("next", k) for k in [*states, keys.reward, keys.terminated]]
        return [*states, keys.action, *nxt]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Compute the Q-learning loss on a batch of transitions."""
        keys, table = self.tensor_keys, self.table
        td = tensordict.reshape(-1)
        nxt = td.get("next")
        state, next_state = table.index(td), table.index(nxt)
        action = td.get(keys.action).reshape(td.shape[0], -1).float().argmax(-1)
        q = table.table[state, action]
        with torch.no_grad():
            reward = nxt.get(keys.reward).reshape(-1).to(q.dtype)
            terminated = nxt.get(keys.terminated).reshape(-1)
            bootstrap = table.table[next_state].max(-1).values
            discount = self.gamma
            steps = td.get(keys.steps_to_next_obs, None)
            if steps is not None:
                discount = self.gamma ** steps.reshape(-1).to(q.dtype)
            target = reward + discount * bootstrap * (~terminated).to(q.dtype)
            pair = state * table.num_actions + action
            count = torch.bincount(pair, minlength=table.num_states * table.num_actions)[pair]
        error = target - q
        loss = 0.5 * (error.pow(2) / count).sum()
        out = TensorDict(
            {
                "loss_qvalue": loss,
                "td_error": error.detach().abs().mean(),
                "q_value": q.detach().mean(),
            },
            [],
        )
        expert = td.get(keys.expert_action, None)
        if self.expert_weight and expert is not None:
            out.set("loss_expert", self._margin(state, expert.reshape(-1)))
        return out

    def _margin(self, state: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
        """DQfD's large-margin term on the rows with a label (see the class docstring)."""
        labelled = expert >= 0
        state, expert = state[labelled], expert[labelled]
        if not state.numel():
            return self.table.table.sum() * 0.0
        rows = self.table.table[state]
        bonus = torch.full_like(rows, self.expert_margin)
        bonus.scatter_(1, expert[:, None], 0.0)
        lead = (rows + bonus).max(-1).values - rows.gather(1, expert[:, None]).squeeze(1)
        with torch.no_grad():
            count = torch.bincount(state, minlength=self.table.num_states)[state]
        return self.expert_weight * (lead / count).sum()


def multi_step(data: TensorDictBase, *, gamma: float, n_steps: int) -> TensorDictBase:
    """n-step transitions from a batch of consecutive ones of one env (time is the last dim).

    Transition ``t`` becomes ``t .. t+k-1``: its ``("next", "reward")`` is the discounted sum
    ``sum_i gamma^i r_{t+i}``, and every other ``"next"`` entry (the state, ``terminated``,
    ``done``) is that of transition ``t+k-1``; ``steps_to_next_obs`` is ``k``, which
    :class:`TabularQLoss` discounts the bootstrap with. ``k`` is ``n_steps``, or less where
    the episode ends (``("next", "done")``) or the batch does. Unlike torchrl's ``MultiStep``
    the end flags move with the next state, so nothing bootstraps past a terminal step.

    Args:
        data: transitions of shape ``[T]`` in time order, as a single-env collector gives them.
        gamma: the discount.
        n_steps: the most steps per transition (1 returns ``data`` as it is).
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}.")
    if n_steps == 1:
        return data
    if data.ndim != 1:
        raise ValueError(f"multi_step needs a batch of shape [T], got {tuple(data.shape)}.")
    nxt = data.get("next")
    length = data.shape[0]
    done = nxt.get("done").reshape(length).tolist()
    reward = nxt.get("reward").reshape(length)
    # every window at once, one step further per pass: a window stops at its episode's end
    time = torch.arange(length)
    ended = torch.tensor(done, dtype=torch.bool)
    summed, steps = reward.clone(), torch.ones(length, dtype=torch.long)
    open_ = torch.ones(length, dtype=torch.bool)
    for k in range(1, n_steps):
        ahead = (time + k).clamp(max=length - 1)
        open_ = open_ & (time + k < length) & ~ended[(time + k - 1).clamp(max=length - 1)]
        if not open_.any():
            break
        summed = torch.where(open_, summed + gamma**k * reward[ahead], summed)
        steps = steps + open_.long()
    last = time + steps - 1
    out = data.clone(False)
    shifted = nxt[last]
    shifted.set("reward", summed.reshape(nxt.get("reward").shape))
    out.set("next", shifted)
    out.set("steps_to_next_obs", steps.reshape(length, 1))
    return out
