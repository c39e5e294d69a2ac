"""A tiny deterministic corridor env for the tabular transform tests.

The agent walks a line of ``length`` cells; action 0 steps right, action 1 steps left, action 2
stays. Reaching the right end terminates with ``scored`` (reward 3); ``state`` is the position.
``set_mission`` / ``set_keeper_speed`` record what a curriculum asked for, applied at reset:
the start is ``round((1 - mission) * (length - 2))`` cells from the goal's left neighbour.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase, Transform


class Corridor(EnvBase):
    def __init__(self, *, length: int = 12, time_limit: int = 40, seed: int = 0):
        super().__init__(batch_size=torch.Size([]))
        self.length, self.time_limit = length, time_limit
        self.observation_spec = Composite(
            state=Unbounded((1,), dtype=torch.float32),
            scored=Bounded(0, 1, (1,), dtype=torch.bool),
        )
        self.action_spec = OneHot(3, dtype=torch.bool)
        self.reward_spec = Unbounded((1,))
        flag = Bounded(0, 1, (1,), dtype=torch.bool)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone())
        self.mission, self.keeper_speed, self.next_mission = 1.0, 1.0, 1.0
        self.next_keeper_speed = 1.0
        self.steps = 0
        self.pos = 0
        self.set_seed(seed)

    def set_mission(self, level: float) -> None:
        self.next_mission = float(level)

    def set_keeper_speed(self, fraction: float) -> None:
        self.next_keeper_speed = float(fraction)

    def _obs(self, reward=0.0, scored=False, terminated=False, truncated=False):
        return TensorDict(
            {
                "state": torch.tensor([float(self.pos)]),
                "scored": torch.tensor([scored]),
                "reward": torch.tensor([reward]),
                "terminated": torch.tensor([terminated]),
                "truncated": torch.tensor([truncated]),
                "done": torch.tensor([terminated or truncated]),
            },
            [],
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.mission, self.keeper_speed = self.next_mission, self.next_keeper_speed
        self.pos = self.length - 2 - round((self.length - 2) * self.mission)
        self.steps = 0
        return self._obs().exclude("reward")

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        move = [1, -1, 0][int(tensordict["action"].float().argmax())]
        self.pos = max(0, min(self.length - 1, self.pos + move))
        self.steps += 1
        scored = self.pos == self.length - 1
        truncated = self.steps >= self.time_limit and not scored
        return self._obs(3.0 * scored, scored, scored, truncated)

    def _set_seed(self, seed):
        return seed


class Bins(Transform):
    """``discrete_state = state // width``: a stand-in for DiscretizeState."""

    def __init__(self, width: int = 3, cells: int = 12):
        super().__init__(in_keys=["state"], out_keys=["discrete_state"])
        self.width, self.cells = width, cells

    def _apply_transform(self, state):
        return (state // self.width).long()

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        high = (self.cells - 1) // self.width
        observation_spec["discrete_state"] = Bounded(0, high, (1,), dtype=torch.int64)
        return observation_spec
