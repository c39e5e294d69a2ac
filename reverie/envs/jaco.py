"""dm_control.manipulation's Jaco arm tasks from pixels, as a lean TorchRL env."""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from dm_control import (
    composer,
    manipulation,  # noqa: F401  (registers the tasks)
    mjcf,
)
from dm_control.manipulation.shared import registry

from reverie.envs._mujoco import FastRenderer, PixelEnv
from reverie.envs.goals import GoalSampler, jaco_goal_task

__all__ = ["CAMERAS", "JacoEnv", "TASKS"]

# Vision tasks whose true state has a fixed layout: the arm, and one target site or one prop.
TASKS: tuple[str, ...] = (
    "reach_site_vision",
    "reach_duplo_vision",
    "lift_brick_vision",
    "lift_large_box_vision",
)

#: Cameras Reverie adds to the arena, by name, beside the task's own ``front_close`` (which
#: looks down 43 degrees from 0.6 m in front). The reach workspace is the box
#: (-0.2, -0.2, 0.02)-(0.2, 0.2, 0.4) m, the arm's base at y = 0.4. ``steep`` looks down 63
#: degrees from nearer and higher, ``overhead`` nearly straight down; both keep the workspace in
#: view. ``benchmarks/jaco_cameras.py`` compares what each camera's images tell of the hand.
CAMERAS: dict[str, dict[str, tuple[float, ...] | float]] = {
    "steep": {"pos": (0.0, -0.45, 0.95), "xyaxes": (1.0, 0.0, 0.0, 0.0, 0.9, 0.45), "fovy": 45.0},
    "overhead": {
        "pos": (0.0, -0.15, 1.05),
        "xyaxes": (1.0, 0.0, 0.0, 0.0, 1.0, 0.25),
        "fovy": 45.0,
    },
}


def _check_camera(model, task: str, camera: int | str) -> None:
    """Raise ``ValueError`` unless ``camera`` names, or indexes, one of ``model``'s cameras."""
    names = [model.id2name(i, "camera") for i in range(model.ncam)]
    if isinstance(camera, str) and camera not in names:
        raise ValueError(
            f"Unknown camera {camera!r} for {task}. Allowed: the model's "
            f"{', '.join(names)}, or Reverie's {', '.join(CAMERAS)}."
        )
    if not isinstance(camera, str) and not 0 <= int(camera) < model.ncam:
        raise ValueError(
            f"Camera index {camera} is out of range for {task}: its model has {model.ncam} "
            f"cameras (0 to {model.ncam - 1}), or name one: {', '.join(names)}."
        )


def _add_camera(task: composer.Task, camera: int | str) -> None:
    """Add :data:`CAMERAS`' ``camera`` to the task's arena, unless the model has it already."""
    if not isinstance(camera, str) or camera not in CAMERAS:
        return
    model = task.root_entity.mjcf_model
    if model.find("camera", camera) is None:
        model.worldbody.add("camera", name=camera, **CAMERAS[camera])


def _randomises_mjcf(task: composer.Task) -> bool:
    """Whether the task or one of its entities changes the MJCF model at each episode.

    Composer recompiles the model before every episode by default, which costs about 45 ms
    (some 8 rendered steps); only tasks that need it (a Duplo brick draws its stud size) pay it.
    """
    if type(task).initialize_episode_mjcf is not composer.Task.initialize_episode_mjcf:
        return True
    return any(
        type(e).initialize_episode_mjcf is not composer.Entity.initialize_episode_mjcf
        for e in task.root_entity.iter_entities()
    )


class _Layout:
    """Where the state's pieces live in one compiled physics (recomputed after a recompile)."""

    def __init__(self, physics: mjcf.Physics, task: composer.Task):
        model = physics.model.ptr
        joints = physics.bind(list(task.arm.joints) + list(task.hand.joints)).element_id
        self.qpos = model.jnt_qposadr[joints]
        self.dof = model.jnt_dofadr[joints]
        self.tcp = int(physics.bind(task.hand.tool_center_point).element_id)
        free = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        self.props = model.jnt_bodyid[free]
        self.target = None
        if not len(self.props):
            site = task.root_entity.mjcf_model.find("site", "target_site")
            self.target = int(physics.bind(site).element_id)
        self.model, self.data = model, physics.data.ptr
        self.dim = 2 * len(joints) + 3 + (3 if self.target is not None else 7 * len(self.props))

    def slices(self) -> dict[str, slice]:
        n = len(self.qpos)
        out = {"joints_pos": slice(0, n), "joints_vel": slice(n, 2 * n)}
        out["tcp_pos"] = slice(2 * n, 2 * n + 3)
        start = 2 * n + 3
        out["target_pos"] = slice(start, start + 3)
        if self.target is None:
            out["target_quat"] = slice(start + 3, start + 7)
        return out

    def write(self, out: np.ndarray) -> None:
        data = self.data
        parts = [data.qpos[self.qpos], data.qvel[self.dof], data.site_xpos[self.tcp]]
        if self.target is not None:
            parts.append(data.site_xpos[self.target])
        else:
            for body in self.props:
                parts += [data.xpos[body], data.xquat[body]]
        np.concatenate(parts, out=out, casting="unsafe")


class JacoEnv(PixelEnv):
    """A Jaco arm task of ``dm_control.manipulation`` from pixels, with the true state.

    ``pixels`` (uint8, (size, size, 3)) is the task's ``front_close`` camera (or ``camera``:
    another of the model's, or one of :data:`CAMERAS`, which Reverie adds), rendered by a
    persistent :class:`FastRenderer` at any size (84 is the task's native one) instead of by
    composer's camera observable. ``state`` (float32) is the arm and finger joint positions (9)
    and velocities (9), the pinch site position (3), then the target site position (3) for
    ``reach_site_vision`` or the prop's position and quaternion (7) for the tasks with a prop;
    :attr:`state_slices` names the slices. Composer's own observables are turned off, since
    nothing reads them. ``action`` is the 9 joint velocity and finger commands, bounded.

    The episode ends on the time limit (10 s, 250 steps, as in ``manipulation.load``) with
    ``truncated``; a physics divergence ends it with discount 0, i.e. ``terminated``.

    With ``goals=True`` (``reach_site_vision`` only) every reset also draws a random arm
    configuration with its pinch site in the task's target area (see
    :class:`~reverie.envs.goals.JacoReachGoal`), and the env adds ``("goal", "pixels")`` (uint8,
    the goal rendered like ``pixels``), ``("goal", "state")`` and ``achieved_goal`` (float32
    (3,), the goal's and the current pinch site position) to every output. The goal stays
    fixed through an episode and the task's target site is hidden from the images.

    Args:
        task: one of :data:`TASKS`.
        size: image height and width in pixels.
        camera: camera index or name in the task's model, or a name in :data:`CAMERAS`.
        frame_skip: how many control steps each action is repeated for; rewards are summed and
            one image is rendered, after the last of them.
        fast_render: turn off shadows and multisampling (4-8x faster to render).
        seed: seed of the task's random state (instance ``i`` gets ``seed + i``); ``None``
            draws from the OS.
        num_envs: ``None`` for an unbatched env, ``N`` for ``N`` instances and batch size ``[N]``.
        time_limit: episode length in seconds of simulated time (control step 0.04 s).
        goals: draw a goal state and goal image at each reset (for RIG); raises ``ValueError``
            for a task without goals.
        device: where the output tensors live.

    Example:
        >>> env = JacoEnv(task="reach_site_vision", size=64, seed=0)
        >>> td = env.rollout(5)
        >>> td["next", "pixels"].shape, td["next", "state"].shape
        (torch.Size([5, 64, 64, 3]), torch.Size([5, 24]))
        >>> env.state_slices["target_pos"]
        slice(21, 24, None)
    """

    def __init__(
        self,
        *,
        task: str = "reach_site_vision",
        size: int = 84,
        camera: int | str = "front_close",
        frame_skip: int = 1,
        fast_render: bool = True,
        seed: int | None = None,
        num_envs: int | None = None,
        time_limit: float = 10.0,
        goals: bool = False,
        device: str | torch.device = "cpu",
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"Unknown Jaco task {task!r}. Allowed tasks: {', '.join(TASKS)}.")
        if not time_limit > 0:
            raise ValueError(f"time_limit must be > 0 seconds, got {time_limit!r}.")
        goal_task = jaco_goal_task(task) if goals else None
        super().__init__(num_envs=num_envs, frame_skip=frame_skip, device=device)
        self.task, self.size, self.camera = task, size, camera
        self._tasks: list[composer.Task] = []
        self._envs: list[composer.Environment] = []
        for i in range(self._n):
            task_obj = registry.get_constructor(task)()
            _add_camera(task_obj, camera)
            for observable in task_obj.observables.values():
                observable.enabled = False
            if fast_render:
                # On the MJCF model, so that every recompiled physics keeps it.
                quality = task_obj.root_entity.mjcf_model.visual.quality
                quality.shadowsize, quality.offsamples = 0, 0
            env = composer.Environment(
                task_obj,
                time_limit=time_limit,
                random_state=None if seed is None else seed + i,
                recompile_mjcf_every_episode=_randomises_mjcf(task_obj),
                raise_exception_on_physics_error=False,
            )
            self._tasks.append(task_obj)
            self._envs.append(env)
            if i == 0:  # before building the other envs
                _check_camera(env.physics.model, task, camera)
        self._layouts = [_Layout(env.physics, t) for env, t in zip(self._envs, self._tasks)]
        self.state_slices: dict[str, slice] = self._layouts[0].slices()
        action = self._envs[0].action_spec()
        # A recompiled model has the same meshes and textures, so the render context stays valid.
        renderer = FastRenderer(
            self._envs[0].physics.model.ptr, size, size, camera, fast=fast_render
        )
        self._build(
            height=size,
            width=size,
            state_dim=self._layouts[0].dim,
            action_low=np.broadcast_to(action.minimum, action.shape),
            action_high=np.broadcast_to(action.maximum, action.shape),
            renderer=renderer,
            goal_sampler=None if goal_task is None else GoalSampler(goal_task, self._n, size, size),
        )
        # The same state as after env.set_seed(seed), whatever construction drew.
        if seed is not None:
            self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        for i, env in enumerate(self._envs):
            env.random_state.seed(None if seed is None else seed + i)

    def _reset_instance(self, i: int) -> None:
        env = self._envs[i]
        env.reset()
        if self._layouts[i].data is not env.physics.data.ptr:
            self._layouts[i] = _Layout(env.physics, self._tasks[i])
        if self.goal_sampler is not None:
            model, data = self._physics_instance(i)
            self.goal_sampler.reset(i, model, data, env.random_state, self._renderer)

    def _step_instance(self, i: int, action: np.ndarray) -> tuple[float, bool, bool]:
        ts = self._envs[i].step(action)
        if not ts.last():
            return float(ts.reward or 0.0), False, False
        terminated = ts.discount == 0.0
        return float(ts.reward or 0.0), terminated, not terminated

    def _state_instance(self, i: int, out: np.ndarray) -> None:
        self._layouts[i].write(out)

    def _physics_instance(self, i: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
        layout = self._layouts[i]
        return layout.model, layout.data

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Close the renderer and the composer environments."""
        super().close(raise_if_closed=raise_if_closed)
        for env in self._envs:
            env.close()
        self._envs = []
