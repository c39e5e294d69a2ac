"""Tabular action values, Boltzmann exploration and the coordination of two behaviours.

After Asada et al.'s vision-based RL for RoboCup: a shooting table and a keeper-avoiding one.

- :class:`QTable` holds ``Q[num_states, num_actions]``; it reads one or more integer state keys
  (their joint index is the row) and writes ``action_value``.
- :class:`BoltzmannPolicy` samples a one-hot ``action`` from ``softmax(Q / T)`` with an annealed
  temperature ``T``, and takes the greedy action under a deterministic exploration type.
- :class:`SumQ`, :class:`SwitchQ` and :func:`combine_tables` with :class:`StateTemperature` are
  the three coordinations of a goal-directed ``Q_g`` and a reflexive ``Q_k``: summation,
  switching, and learning a new table initialised from both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

__all__ = [
    "QTable",
    "BoltzmannPolicy",
    "SumQ",
    "SwitchQ",
    "StateTemperature",
    "combine_tables",
]


def _state_index(td: TensorDictBase, keys: Sequence[NestedKey], shape: Sequence[int]):
    """The flat row index of the joint state read from ``keys`` (row-major over ``shape``)."""
    index = None
    for key, size in zip(keys, shape):
        part = td.get(key).reshape(td.batch_size).long()
        index = part if index is None else index * size + part
    return index


def _sample(probs: torch.Tensor) -> torch.Tensor:
    """One index per row of ``probs``, as ``torch.distributions.Categorical(probs).sample()``.

    The same draw from the same generator state, without the distribution object, whose
    construction costs more than the sampling once per action.
    """
    flat = probs.reshape(-1, probs.shape[-1])
    return torch.multinomial(flat, 1, True).reshape(probs.shape[:-1])


class QTable(TensorDictModuleBase):
    """A table of action values, one row per discrete state.

    With one state key the row is that key's value. With several, the state is their product
    (``shape`` gives each key's size) and the row is the row-major joint index, so a table over
    ``ball-goal state x keeper state`` reads the two keys as they are.

    The values are an ``nn.Parameter``, so :class:`reverie.losses.tabular_q.TabularQLoss` with
    plain SGD at learning rate ``alpha`` is Watkins' update.

    Args:
        num_states: the number of states, or one size per state key.
        num_actions: the number of actions.
        in_keys: the integer state keys (default ``["discrete_state"]``).
        out_keys: where the values go (default ``["action_value"]``).
        init: the initial value of every entry.

    Example:
        >>> from tensordict import TensorDict
        >>> q = QTable(5, 9)
        >>> td = q(TensorDict({"discrete_state": torch.tensor([[2], [4]])}, [2]))
        >>> td["action_value"].shape
        torch.Size([2, 9])
    """

    def __init__(
        self,
        num_states: int | Sequence[int],
        num_actions: int,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        init: float = 0.0,
    ):
        super().__init__()
        shape = (int(num_states),) if isinstance(num_states, int) else tuple(map(int, num_states))
        in_keys = list(in_keys) if in_keys is not None else ["discrete_state"]
        if len(in_keys) != len(shape):
            raise ValueError(f"QTable needs one state key per size; got {in_keys} for {shape}.")
        self.in_keys = in_keys
        self.out_keys = list(out_keys) if out_keys is not None else ["action_value"]
        self.shape = shape
        self.num_states = math.prod(shape)
        self.num_actions = int(num_actions)
        self.table = nn.Parameter(torch.full((self.num_states, self.num_actions), float(init)))

    def index(self, td: TensorDictBase) -> torch.Tensor:
        """The row index of each state in ``td`` (shape ``td.batch_size``)."""
        return _state_index(td, self.in_keys, self.shape)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the action values of the states in ``tensordict``."""
        tensordict.set(self.out_keys[0], self.table[self.index(tensordict)])
        return tensordict

    def greedy(self) -> torch.Tensor:
        """The greedy action of every state (``num_states`` action indices)."""
        return self.table.detach().argmax(-1)


class BoltzmannPolicy(TensorDictModuleBase):
    """Sample a one-hot action with probability ``softmax(Q / T)``; greedy when deterministic.

    The temperature falls geometrically from ``temperature_init`` to ``temperature_end`` over
    ``annealing_num_steps`` calls of :meth:`step` (one per collected frame), like torchrl's
    ``EGreedyModule``. Under ``ExplorationType.DETERMINISTIC`` (or ``MODE``) it takes
    ``argmax Q``, ties broken uniformly at random. With ``scale_key`` set, each sample's
    temperature is multiplied by that entry (see :class:`StateTemperature`).

    With ``relative=True`` the temperature is a share of each state's own value spread
    (``max Q - min Q``): the best action is ``exp(1 / T)`` times as likely as the worst in
    every state, whether the state lies next to the goal (values near 1) or far from it, where
    a discount of 0.8 per action leaves values, and their gaps, many times smaller. A state
    whose values are all equal is explored uniformly.

    Args:
        num_actions: the number of actions.
        temperature_init: the temperature at the start.
        temperature_end: the temperature after annealing.
        annealing_num_steps: steps of annealing; 0 keeps ``temperature_init``.
        in_keys: the action values (default ``["action_value"]``).
        out_keys: the one-hot action (default ``["action"]``).
        scale_key: an optional per-sample temperature multiplier.
        relative: the temperature is a share of each state's value spread, not a value.
        dtype: the action's dtype (the soccer env takes bool one-hots).

    Example:
        >>> from tensordict import TensorDict
        >>> pi = BoltzmannPolicy(3, temperature_init=0.1)
        >>> td = pi(TensorDict({"action_value": torch.tensor([[0.0, 5.0, 0.0]])}, [1]))
        >>> td["action"]
        tensor([[False,  True, False]])
    """

    def __init__(
        self,
        num_actions: int,
        *,
        temperature_init: float = 1.0,
        temperature_end: float = 0.1,
        annealing_num_steps: int = 0,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        scale_key: NestedKey | None = None,
        relative: bool = False,
        dtype: torch.dtype = torch.bool,
    ):
        super().__init__()
        if temperature_init <= 0 or temperature_end <= 0:
            raise ValueError(
                "Boltzmann temperatures must be positive, got "
                f"temperature_init={temperature_init} and temperature_end={temperature_end}."
            )
        self.num_actions = int(num_actions)
        self.relative = bool(relative)
        self.in_keys = list(in_keys) if in_keys is not None else ["action_value"]
        self.scale_key = scale_key
        if scale_key is not None:
            self.in_keys.append(scale_key)
        self.out_keys = list(out_keys) if out_keys is not None else ["action"]
        self.dtype = dtype
        self.register_buffer("temperature_init", torch.tensor(float(temperature_init)))
        self.register_buffer("temperature_end", torch.tensor(float(temperature_end)))
        self.register_buffer("annealing_num_steps", torch.tensor(int(annealing_num_steps)))
        self.register_buffer("steps", torch.tensor(0))

    @property
    def temperature(self) -> float:
        """The current temperature."""
        n = int(self.annealing_num_steps)
        frac = min(int(self.steps) / n, 1.0) if n > 0 else 0.0
        start, end = float(self.temperature_init), float(self.temperature_end)
        return start * (end / start) ** frac

    def step(self, frames: int = 1) -> None:
        """Advance the temperature schedule by ``frames``."""
        self.steps += int(frames)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write a one-hot action chosen from the action values in ``tensordict``."""
        q = tensordict.get(self.in_keys[0])
        if exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE):
            # uniform among the best actions: a plain argmax would take the first action in
            # every state whose values are all still zero (never rewarded), so a greedy robot
            # would drive straight on (off the field) wherever it has not learned anything
            q = q.detach()
            best = (q == q.amax(-1, keepdim=True)).to(q.dtype)
            choice = _sample(best / best.sum(-1, keepdim=True))
        else:
            temperature = torch.as_tensor(self.temperature, dtype=q.dtype)
            if self.scale_key is not None:
                scale = tensordict.get(self.scale_key).reshape(*q.shape[:-1], 1)
                temperature = temperature * scale
            q = q.detach()
            if self.relative:
                spread = q.amax(-1, keepdim=True) - q.amin(-1, keepdim=True)
                # equal values: any finite temperature gives the uniform choice
                temperature = temperature * torch.where(spread > 0, spread, 1.0)
            logits = q / temperature
            choice = _sample(torch.softmax(logits - logits.logsumexp(-1, keepdim=True), -1))
        action = nn.functional.one_hot(choice, self.num_actions).to(self.dtype)
        tensordict.set(self.out_keys[0], action)
        return tensordict


class SumQ(TensorDictModuleBase):
    """Simple summation: ``Q(s, a) = Q_g(s_g, a) + Q_k(s_k, a)``.

    Each table reads only its own state keys and ignores the other's, the paper's eq. (5).

    Args:
        q_goal: the goal-directed (shooting) table.
        q_keeper: the reflexive (keeper-avoiding) table.
        out_keys: where the summed values go (default ``["action_value"]``).

    Example:
        >>> from tensordict import TensorDict
        >>> qg = QTable(3, 2, in_keys=["discrete_state"])
        >>> qk = QTable(2, 2, in_keys=["keeper_state"])
        >>> td = TensorDict(discrete_state=torch.tensor([1]), keeper_state=torch.tensor([0]))
        >>> SumQ(qg, qk)(td)["action_value"].shape
        torch.Size([2])
    """

    def __init__(
        self, q_goal: QTable, q_keeper: QTable, *, out_keys: Sequence[NestedKey] | None = None
    ):
        super().__init__()
        self.q_goal, self.q_keeper = q_goal, q_keeper
        self.in_keys = list(dict.fromkeys([*q_goal.in_keys, *q_keeper.in_keys]))
        self.out_keys = list(out_keys) if out_keys is not None else ["action_value"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``Q_g + Q_k`` for the states in ``tensordict``."""
        goal = self.q_goal.table[self.q_goal.index(tensordict)]
        keeper = self.q_keeper.table[self.q_keeper.index(tensordict)]
        tensordict.set(self.out_keys[0], goal + keeper)
        return tensordict


class SwitchQ(TensorDictModuleBase):
    """Switching: ``Q_k(s_k, .)`` in the keeper states flagged ``avoid``, else ``Q_g(s_g, .)``.

    The rule is a boolean per keeper state, so it is explicit and can be printed. The paper's
    rule shoots "unless only the opponent can be observed very largely"; the tabular pipeline
    flags the keeper states where the keeper looks large (near) in the image, and with
    ``avoid_goal`` the ball-goal states where it is so (for example the states where neither the
    ball nor the goal is seen).

    Args:
        q_goal: the goal-directed table.
        q_keeper: the reflexive table.
        avoid: bool per state of ``q_keeper``: use ``Q_k`` there.
        avoid_goal: optional bool per state of ``q_goal`` that must also hold to switch.
        out_keys: where the values go (default ``["action_value"]``).

    Example:
        >>> from tensordict import TensorDict
        >>> qg, qk = QTable(3, 2), QTable(2, 2, in_keys=["keeper_state"])
        >>> sw = SwitchQ(qg, qk, avoid=torch.tensor([False, True]))
        >>> td = TensorDict(discrete_state=torch.tensor([1]), keeper_state=torch.tensor([1]))
        >>> bool(sw(td)["switched"])
        True
    """

    def __init__(
        self,
        q_goal: QTable,
        q_keeper: QTable,
        *,
        avoid: torch.Tensor,
        avoid_goal: torch.Tensor | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ):
        super().__init__()
        if avoid.shape != (q_keeper.num_states,):
            raise ValueError(f"avoid needs one flag per keeper state ({q_keeper.num_states}).")
        if avoid_goal is None:
            avoid_goal = torch.ones(q_goal.num_states, dtype=torch.bool)
        if avoid_goal.shape != (q_goal.num_states,):
            raise ValueError(f"avoid_goal needs one flag per goal state ({q_goal.num_states}).")
        self.q_goal, self.q_keeper = q_goal, q_keeper
        self.register_buffer("avoid", avoid.bool().clone())
        self.register_buffer("avoid_goal", avoid_goal.bool().clone())
        self.in_keys = list(dict.fromkeys([*q_goal.in_keys, *q_keeper.in_keys]))
        self.out_keys = list(out_keys) if out_keys is not None else ["action_value", "switched"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the switched values and whether ``Q_k`` was used (``switched``)."""
        s_goal, s_keeper = self.q_goal.index(tensordict), self.q_keeper.index(tensordict)
        use_keeper = self.avoid[s_keeper] & self.avoid_goal[s_goal]
        values = torch.where(
            use_keeper.unsqueeze(-1),
            self.q_keeper.table[s_keeper],
            self.q_goal.table[s_goal],
        )
        tensordict.set(self.out_keys[0], values)
        if len(self.out_keys) > 1:
            tensordict.set(self.out_keys[1], use_keeper)
        return tensordict


def combine_tables(
    q_goal: QTable,
    q_keeper: QTable,
    *,
    goal_key: NestedKey | None = None,
    goal_rows: torch.Tensor | None = None,
) -> tuple[QTable, torch.Tensor]:
    """A new table on the combined state ``(s_g, s_k)``, initialised to ``Q_g + Q_k``.

    The combined ball-goal state may have sub-states that ``Q_g`` never had (such as "the ball is
    occluded by the keeper"): ``goal_rows`` maps each combined ball-goal state to its row of
    ``Q_g``, or to ``-1`` for a new sub-state, whose rows start from ``Q_k`` alone. The returned
    mask flags those new rows, for a hotter temperature there (:class:`StateTemperature`).

    Args:
        q_goal: the learned goal-directed table (one state key).
        q_keeper: the learned reflexive table (one state key).
        goal_key: the ball-goal state key of the new table (default: ``q_goal``'s key).
        goal_rows: the row of ``Q_g`` of each new ball-goal state; default the identity.

    Returns:
        ``(table, new)``: the :class:`QTable` with ``in_keys=[goal_key, keeper key]`` and a bool
        per row, ``True`` on rows of new sub-states.

    Example:
        >>> qg, qk = QTable(3, 2), QTable(2, 2, in_keys=["keeper_state"])
        >>> q, new = combine_tables(qg, qk, goal_rows=torch.tensor([0, 1, 2, -1]))
        >>> q.table.shape, int(new.sum())
        (torch.Size([8, 2]), 2)
    """
    if len(q_goal.in_keys) != 1 or len(q_keeper.in_keys) != 1:
        raise ValueError("combine_tables takes two single-key tables.")
    if goal_rows is None:
        goal_rows = torch.arange(q_goal.num_states)
    goal_rows = goal_rows.long()
    if int(goal_rows.max()) >= q_goal.num_states:
        raise ValueError("goal_rows points past the rows of q_goal.")
    num_goal, num_keeper = goal_rows.numel(), q_keeper.num_states
    keys = [goal_key if goal_key is not None else q_goal.in_keys[0], q_keeper.in_keys[0]]
    table = QTable((num_goal, num_keeper), q_goal.num_actions, in_keys=keys)
    known = goal_rows >= 0
    goal_part = torch.zeros(num_goal, q_goal.num_actions)
    goal_part[known] = q_goal.table.detach()[goal_rows[known]]
    init = goal_part[:, None, :] + q_keeper.table.detach()[None, :, :]
    with torch.no_grad():
        table.table.copy_(init.reshape(-1, q_goal.num_actions))
    new = (~known)[:, None].expand(num_goal, num_keeper).reshape(-1)
    return table, new


class StateTemperature(TensorDictModuleBase):
    """Write a temperature multiplier per state: ``hot`` on new states, 1 elsewhere.

    Learning a coordinated behaviour keeps the temperature low (conservative) around states the
    learned tables already know and high (near random) around new sub-states.

    Args:
        table: the table whose states are flagged (its ``in_keys`` are read).
        new: bool per row of ``table``.
        hot: the multiplier on new states.
        out_keys: where the multiplier goes (default ``["temperature_scale"]``).
    """

    def __init__(
        self,
        table: QTable,
        new: torch.Tensor,
        *,
        hot: float = 10.0,
        out_keys: Sequence[NestedKey] | None = None,
    ):
        super().__init__()
        if new.shape != (table.num_states,):
            raise ValueError(f"new needs one flag per state ({table.num_states}).")
        self.in_keys = list(table.in_keys)
        self.out_keys = list(out_keys) if out_keys is not None else ["temperature_scale"]
        self.shape = table.shape
        self.register_buffer("scale", torch.where(new.bool(), float(hot), 1.0))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the multiplier of each state in ``tensordict``."""
        index = _state_index(tensordict, self.in_keys, self.shape)
        tensordict.set(self.out_keys[0], self.scale[index])
        return tensordict
