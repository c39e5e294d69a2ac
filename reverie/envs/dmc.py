"""The DeepMind Control Suite from pixels, as a lean TorchRL env."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import torch
from dm_control import suite

from reverie.envs._mujoco import FastRenderer, PixelEnv
from reverie.envs.goals import GoalSampler, dmc_goal_task

__all__ = ["DMCEnv"]


def _check_task(domain: str, task: str) -> None:
    if domain not in suite.TASKS_BY_DOMAIN:
        allowed = ", ".join(sorted(suite.TASKS_BY_DOMAIN))
        raise ValueError(f"Unknown dm_control domain {domain!r}. Allowed domains: {allowed}.")
    tasks = suite.TASKS_BY_DOMAIN[domain]
    if task not in tasks:
        raise ValueError(
            f"Unknown task {task!r} for domain {domain!r}. Allowed tasks: {', '.join(tasks)}."
        )


class DMCEnv(PixelEnv):
    """A dm_control suite task from pixels, with the suite's observation kept as ``state``.

    Each step returns ``pixels`` (uint8, (size, size, 3)) rendered from ``camera`` and ``state``
    (float32), the suite's observation dict flattened in its own order (for reacher:
    position, to_target, velocity); :attr:`state_slices` says which slice is which. The
    ``action`` is continuous, bounded by the task's action spec. A time limit sets
    ``truncated``; an end with discount 0 sets ``terminated``.

    With ``goals=True`` every reset also draws a goal (see :mod:`reverie.envs.goals`) and the
    env adds ``("goal", "pixels")`` (uint8 (size, size, 3), the goal rendered like ``pixels``),
    ``("goal", "state")`` and ``achieved_goal`` (float32, the true goal and the current
    position in the same space) to every output. The goal stays fixed through an episode and
    the task's own target marker is hidden from the images. Supported: ``reacher`` (any task;
    a random arm configuration, goal space the fingertip (x, y)) and ``manipulator``
    ``bring_ball`` (the ball at a random point of the task's target area, with the arm in the
    episode's start pose; goal space the ball's (x, z)).

    It talks to dm_control directly and renders with a persistent :class:`FastRenderer`, so it
    adds almost nothing to the cost of the physics and the rendering. With ``num_envs=N`` it
    steps N instances in a loop (batch size ``[N]``), and resets the ones a ``"_reset"`` mask
    asks for.

    Args:
        domain: suite domain, e.g. ``reacher``, ``point_mass``, ``cheetah``, ``manipulator``.
        task: task of that domain, e.g. ``easy`` for reacher.
        size: image height and width in pixels.
        camera: camera index or name in the domain's model (``-1`` is the free camera).
        frame_skip: how many suite steps each action is repeated for; rewards are summed and
            one image is rendered, after the last of them.
        fast_render: turn off shadows and multisampling (4-8x faster to render).
        seed: seed of the task's random generator (instance ``i`` gets ``seed + i``); ``None``
            draws from the OS.
        num_envs: ``None`` for an unbatched env, ``N`` for ``N`` instances and batch size ``[N]``.
        time_limit: episode length in seconds of simulated time (the suite's default when
            ``None``; 20 s, i.e. 1000 steps, for most tasks).
        task_kwargs: other keyword arguments for the suite task.
        environment_kwargs: other keyword arguments for dm_control's ``control.Environment``
            (a ``time_limit`` here is passed on to the task, where the suite expects it).
        goals: draw a goal state and goal image at each reset (for RIG); raises ``ValueError``
            for a task without goals.
        device: where the output tensors live.

    Example:
        >>> env = DMCEnv(domain="reacher", task="easy", size=64, seed=0)
        >>> td = env.rollout(10)
        >>> td["next", "pixels"].shape, td["next", "state"].shape
        (torch.Size([10, 64, 64, 3]), torch.Size([10, 6]))
        >>> batched = DMCEnv(domain="cheetah", task="run", size=48, num_envs=4, seed=0)
        >>> batched.rollout(5).batch_size
        torch.Size([4, 5])
    """

    def __init__(
        self,
        *,
        domain: str = "reacher",
        task: str = "easy",
        size: int = 64,
        camera: int | str = 0,
        frame_skip: int = 1,
        fast_render: bool = True,
        seed: int | None = None,
        num_envs: int | None = None,
        time_limit: float | None = None,
        task_kwargs: dict[str, Any] | None = None,
        environment_kwargs: dict[str, Any] | None = None,
        goals: bool = False,
        device: str | torch.device = "cpu",
    ) -> None:
        _check_task(domain, task)
        goal_task = dmc_goal_task(domain, task) if goals else None
        super().__init__(num_envs=num_envs, frame_skip=frame_skip, device=device)
        self.domain, self.task, self.size, self.camera = domain, task, size, camera
        env_kwargs = dict(environment_kwargs or {})
        task_kwargs = dict(task_kwargs or {})
        # The suite takes the time limit as a task argument, and refuses it among
        # environment_kwargs; accept it in either place.
        if "time_limit" in env_kwargs:
            task_kwargs["time_limit"] = env_kwargs.pop("time_limit")
        if time_limit is not None:
            task_kwargs["time_limit"] = time_limit
        self._envs = []
        for i in range(self._n):
            kwargs = dict(task_kwargs)
            kwargs["random"] = None if seed is None else seed + i
            self._envs.append(
                suite.load(domain, task, task_kwargs=kwargs, environment_kwargs=env_kwargs)
            )
        self._obs: list[dict[str, np.ndarray] | None] = [None] * self._n
        first = self._envs[0]
        self.state_slices: dict[str, slice] = {}
        start = 0
        for key, spec in first.observation_spec().items():
            width = int(np.prod(spec.shape))
            self.state_slices[key] = slice(start, start + width)
            start += width
        action = first.action_spec()
        low = np.broadcast_to(action.minimum, action.shape)
        high = np.broadcast_to(action.maximum, action.shape)
        for env in self._envs:
            if fast_render:
                # Also on instances the renderer is not built from, so every model agrees.
                env.physics.model.vis.quality.shadowsize = 0
                env.physics.model.vis.quality.offsamples = 0
        renderer = FastRenderer(first.physics.model.ptr, size, size, camera, fast=fast_render)
        self._build(
            height=size,
            width=size,
            state_dim=start,
            action_low=low,
            action_high=high,
            renderer=renderer,
            goal_sampler=None if goal_task is None else GoalSampler(goal_task, self._n, size, size),
        )
        # The same state as after env.set_seed(seed), whatever construction drew.
        if seed is not None:
            self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        for i, env in enumerate(self._envs):
            env.task.random.seed(None if seed is None else seed + i)

    def _reset_instance(self, i: int) -> None:
        self._obs[i] = self._envs[i].reset().observation
        if self.goal_sampler is not None:
            env = self._envs[i]
            model, data = env.physics.model.ptr, env.physics.data.ptr
            self.goal_sampler.reset(i, model, data, env.task.random, self._renderer)

    def _step_instance(self, i: int, action: np.ndarray) -> tuple[float, bool, bool]:
        ts = self._envs[i].step(action)
        self._obs[i] = ts.observation
        if not ts.last():
            return ts.reward or 0.0, False, False
        # dm_env ends a time limit with discount 1 and a true termination with discount 0.
        terminated = ts.discount == 0.0
        return ts.reward or 0.0, terminated, not terminated

    def _state_instance(self, i: int, out: np.ndarray) -> None:
        np.concatenate([np.ravel(v) for v in self._obs[i].values()], out=out, casting="unsafe")

    def _physics_instance(self, i: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
        physics = self._envs[i].physics
        return physics.model.ptr, physics.data.ptr

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Close the renderer and the suite environments."""
        super().close(raise_if_closed=raise_if_closed)
        for env in self._envs:
            env.close()
        self._envs = []
