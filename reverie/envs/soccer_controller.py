"""The true-state shooting controller of the soccer task: an oracle that reads positions.

It aims at a point behind the ball on the line from the goal's centre, drives there, and pushes
once it is behind the ball and in line; it turns on the spot when the target is far off its
heading. It reads the env's ``state`` (true positions), which no camera learner sees: it
bounds what a learner could reach, and it provides demonstrations
(``algo.demo_trials`` of the tabular family).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn

from reverie.envs.soccer import GOAL_X, PRIMITIVES

__all__ = ["shoot_action", "shoot_actions", "ShootController"]

AIM = np.array([GOAL_X + 0.2, 0.0])  # a point inside the goal's mouth
# indices into PRIMITIVES
FORWARD, RIGHT, SPIN_RIGHT, LEFT, SPIN_LEFT = 0, 1, 2, 3, 6


def shoot_action(state: np.ndarray) -> int:
    """The primitive (an index into ``PRIMITIVES``) that steers behind the ball and pushes it.

    Args:
        state: the env's true ``state``: robot x, y, heading, ball x, y, ...

    Example:
        >>> import numpy as np
        >>> shoot_action(np.array([0.0, 0.0, 0.0, 1.0, 0.0]))  # behind the ball, in line: push
        0
    """
    rx, ry, heading, bx, by = np.asarray(state, dtype=float)[:5]
    robot, ball = np.array([rx, ry]), np.array([bx, by])
    line = (AIM - ball) / np.linalg.norm(AIM - ball)
    rel = robot - ball
    along, side = rel @ line, rel[0] * line[1] - rel[1] * line[0]
    if along < -0.15 and abs(side) < 0.12:  # behind the ball and in line: push through it
        target = ball + 0.3 * line
    elif along < 0 or abs(side) > 0.3:  # go to the spot behind the ball
        target = ball - 0.35 * line
    else:  # beside or in front of the ball: go round it on its own side first
        target = ball - 0.35 * line - 0.3 * np.array([-line[1], line[0]]) * np.sign(side + 1e-9)
    to = target - robot
    error = (math.atan2(to[1], to[0]) - heading + math.pi) % (2 * math.pi) - math.pi
    if abs(error) < 0.25:
        return FORWARD
    if abs(error) > 1.2:
        return SPIN_LEFT if error > 0 else SPIN_RIGHT
    return LEFT if error > 0 else RIGHT


def shoot_actions(state: torch.Tensor) -> torch.Tensor:
    """:func:`shoot_action` over a batch of true states: indices of shape ``state.shape[:-1]``.

    Example:
        >>> # facing the ball: push; facing away: spin round (2 is a spin to the right)
        >>> shoot_actions(torch.tensor([[0.0, 0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 3.1, 1.0, 0.0]]))
        tensor([0, 2])
    """
    flat = state.reshape(-1, state.shape[-1]).cpu().numpy()
    return torch.tensor([shoot_action(s) for s in flat]).reshape(state.shape[:-1])


class ShootController(nn.Module):
    """:func:`shoot_action` as a TensorDict policy: ``state`` in, a one-hot ``action`` out.

    Args:
        state_key: the true state's key.
        action_key: where the one-hot (bool) action goes.

    Example:
        >>> from reverie.envs import make_env
        >>> env = make_env("soccer_shoot", render=False, mission=0.0, seed=0)
        >>> td = env.rollout(200, ShootController(), break_when_any_done=True)
        >>> bool(td["next", "scored"].any())  # from the easiest start it scores
        True
    """

    def __init__(self, state_key: str = "state", action_key: str = "action"):
        super().__init__()
        self.state_key, self.action_key = state_key, action_key

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the controller's action for each state of ``tensordict`` (any batch shape)."""
        state = tensordict.get(self.state_key)
        index = shoot_actions(state)
        action = nn.functional.one_hot(index, len(PRIMITIVES)).bool().to(state.device)
        return tensordict.set(self.action_key, action)
