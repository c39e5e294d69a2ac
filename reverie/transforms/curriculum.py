"""Learning from Easy Missions (LEM): start where success is likely, make it harder as it comes.

Asada et al. first place the ball near the goal in front of the robot and move the start
towards arbitrary positions as the robot learns; against a goal keeper they start with a
stationary keeper, then a half-speed one, then a full-speed one.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import Transform

__all__ = ["EasyMissions", "mission_stages"]


def mission_stages(
    *,
    start: float = 0.0,
    step: float = 0.25,
    end: float = 1.0,
    keeper_speeds: Sequence[float] = (1.0,),
) -> list[tuple[float, float]]:
    """The ``(mission, keeper_speed)`` stages of a curriculum, easiest first.

    Missions go from ``start`` to ``end`` (1: arbitrary starts) in steps of ``step`` with the
    first keeper speed; then, at mission ``end``, the keeper speeds follow.

    Example:
        >>> mission_stages(start=0.5, step=0.5, keeper_speeds=(0.0, 0.5, 1.0))
        [(0.5, 0.0), (1.0, 0.0), (1.0, 0.5), (1.0, 1.0)]
        >>> mission_stages(start=0.25, end=0.25, keeper_speeds=(0.0, 1.0))
        [(0.25, 0.0), (0.25, 1.0)]
    """
    if not 0.0 <= start <= end <= 1.0 or step <= 0:
        raise ValueError(
            f"Need 0 <= start <= end <= 1 and step > 0, got start={start}, end={end}, step={step}."
        )
    if not keeper_speeds:
        raise ValueError("keeper_speeds needs at least one speed.")
    missions, level = [], float(start)
    while level < end - 1e-9:
        missions.append(round(level, 6))
        level += step
    missions.append(float(end))
    stages = [(m, float(keeper_speeds[0])) for m in missions]
    return stages + [(float(end), float(s)) for s in keeper_speeds[1:]]


class EasyMissions(Transform):
    """Advance the env's mission and keeper speed each time the recent success rate is high.

    At every episode end it records whether the episode scored (``("next", "scored")``). Once the
    last ``window`` episodes of the current stage reach a success rate of ``threshold``, it moves
    to the next stage of ``stages`` and calls the base env's ``set_mission`` and
    ``set_keeper_speed`` (they act at the next reset). The stage and the window are buffers, so
    ``state_dict`` and a resumed run keep them; the stage is pushed to the env before every
    reset, so a freshly built env starts at the restored stage.

    Args:
        stages: ``(mission, keeper_speed)`` pairs, easiest first (see :func:`mission_stages`).
        window: the episodes over which the success rate is measured.
        threshold: the success rate that opens the next stage.
        in_keys: the success flag (default ``["scored"]``).

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from reverie.envs import make_env
        >>> lem = EasyMissions(mission_stages(step=0.5), window=10, threshold=0.6)
        >>> env = TransformedEnv(make_env("soccer_shoot", render=False), lem)
        >>> lem.metrics()["train/mission"]
        0.0
    """

    def __init__(
        self,
        stages: Sequence[tuple[float, float]],
        *,
        window: int = 20,
        threshold: float = 0.5,
        in_keys: Sequence[NestedKey] | None = None,
    ):
        if not stages:
            raise ValueError("EasyMissions needs at least one stage.")
        if window < 1 or not 0.0 < threshold <= 1.0:
            raise ValueError(f"Need window >= 1 and 0 < threshold <= 1, got {window}, {threshold}.")
        in_keys = list(in_keys) if in_keys is not None else ["scored"]
        super().__init__(in_keys=in_keys, out_keys=[])
        self.register_buffer("stages", torch.tensor(stages, dtype=torch.float32).reshape(-1, 2))
        self.threshold = float(threshold)
        self.register_buffer("stage", torch.tensor(0))
        self.register_buffer("history", torch.zeros(int(window)))
        self.register_buffer("count", torch.tensor(0))
        self.register_buffer("advanced_at", torch.zeros(len(stages), dtype=torch.int64))
        self.register_buffer("episodes", torch.tensor(0))

    @property
    def mission(self) -> float:
        """The current mission level (0 easy, 1 arbitrary)."""
        return float(self.stages[int(self.stage), 0])

    @property
    def keeper_speed(self) -> float:
        """The current keeper speed (fraction of the full speed)."""
        return float(self.stages[int(self.stage), 1])

    def success_rate(self) -> float:
        """The success rate over the episodes of the current stage's window (nan if none)."""
        n = min(int(self.count), self.history.numel())
        return float(self.history[:n].mean()) if n else float("nan")

    def record(self, scored: bool) -> bool:
        """Record one finished episode; advance the stage when due. Returns whether it did."""
        size = self.history.numel()
        self.history[int(self.count) % size] = float(scored)
        self.count += 1
        self.episodes += 1
        last = int(self.stage) == self.stages.shape[0] - 1
        if last or int(self.count) < size or self.success_rate() < self.threshold:
            return False
        self.stage += 1
        self.advanced_at[int(self.stage)] = int(self.episodes)
        self.history.zero_()
        self.count.zero_()
        self._push()
        return True

    def _push(self) -> None:
        parent = self.parent
        if parent is None:
            return
        base = parent.base_env
        base.set_mission(self.mission)
        base.set_keeper_speed(self.keeper_speed)

    def _reset_env_preprocess(self, tensordict):
        self._push()
        return super()._reset_env_preprocess(tensordict)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        done = next_tensordict.get("done", None)
        if done is not None and bool(done.any()):
            self.record(bool(next_tensordict.get(self.in_keys[0]).any()))
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Outside an env there is nothing to schedule; the data passes through."""
        return tensordict

    def metrics(self) -> dict[str, float]:
        """The curriculum's state for the run's logs (``train/`` keys)."""
        return {
            "train/mission": self.mission,
            "train/keeper_speed": self.keeper_speed,
            "train/lem_stage": float(int(self.stage)),
            "train/lem_success_rate": self.success_rate(),
        }
