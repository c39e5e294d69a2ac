"""Goal states and goal images for Reverie's MuJoCo pixel envs (RIG's evaluation goals).

A :class:`GoalTask` says, for one task, how a goal configuration is drawn, which position is the
"achieved goal" and which of the task's own markers to hide. :class:`GoalSampler` does the rest
for any :class:`~reverie.envs._mujoco.PixelEnv`: at each reset of an instance it draws a goal
with the env's seeded random state, renders its image with the env's renderer, and puts the
physics back in the episode's real start state; at each step it reads the achieved goal.

The supported tasks are the keys of :data:`DMC_GOALS` and :data:`JACO_GOALS`; build a task's
goals with :func:`dmc_goal_task` or :func:`jaco_goal_task`.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded

from reverie.envs._mujoco import FastRenderer

__all__ = [
    "DMC_GOALS",
    "JACO_GOALS",
    "GoalSampler",
    "GoalTask",
    "JacoReachGoal",
    "ManipulatorBallGoal",
    "ReacherGoal",
    "dmc_goal_task",
    "jaco_goal_task",
]

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def _ids(model: mujoco.MjModel, kind: mujoco.mjtObj, names: tuple[str, ...]) -> np.ndarray:
    ids = np.array([mujoco.mj_name2id(model, kind, name) for name in names], dtype=np.int64)
    if (ids < 0).any():
        missing = [n for n, i in zip(names, ids) if i < 0]
        raise ValueError(f"The model has no {kind.name[6:].lower()} named {missing}.")
    return ids


def _uniform_joints(
    model: mujoco.MjModel, joints: np.ndarray, random: np.random.RandomState
) -> np.ndarray:
    """Hinge angles drawn uniformly within their limits, or in [-pi, pi) when unlimited."""
    limited = model.jnt_limited[joints].astype(bool)
    low = np.where(limited, model.jnt_range[joints, 0], -np.pi)
    high = np.where(limited, model.jnt_range[joints, 1], np.pi)
    return random.uniform(low, high)


class GoalTask:
    """How one task draws goals, reads the achieved goal, and hides its own target.

    Subclasses name the model elements they use; ids are looked up again when the model
    changes (a composer task may recompile it between episodes).

    Attributes:
        dim: size of the goal space.
    """

    dim: int = 0

    def __init__(self) -> None:
        self._model: mujoco.MjModel | None = None

    def _bind(self, model: mujoco.MjModel) -> None:
        """Look up the ids of the elements the task uses in ``model``."""

    def bind(self, model: mujoco.MjModel) -> None:
        """Make the ids refer to ``model`` (cheap when it is the model already bound)."""
        if model is not self._model:
            self._bind(model)
            self._model = model

    def hide(self, model: mujoco.MjModel) -> None:
        """Make the task's own target invisible, so that the goal image is the only goal shown."""

    def sample(
        self, model: mujoco.MjModel, data: mujoco.MjData, random: np.random.RandomState
    ) -> None:
        """Write a goal configuration into ``data.qpos`` (the caller runs ``mj_forward``)."""
        raise NotImplementedError

    def achieved(self, model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray) -> None:
        """Write the achieved goal of ``data`` (after ``mj_forward`` or a step) into ``out``."""
        raise NotImplementedError


class ReacherGoal(GoalTask):
    """dm_control ``reacher``: a random arm configuration; the goal space is the fingertip (x, y).

    The joints are drawn as the task draws its start state (the shoulder in [-pi, pi), the wrist
    within its limits), so every goal is reachable. The task's target sphere is hidden, and the
    top camera is lowered to frame the arm's reach; the task's reward and its ``to_target``
    state still refer to that (invisible) target.
    """

    dim = 2

    def _bind(self, model: mujoco.MjModel) -> None:
        joints = _ids(model, mujoco.mjtObj.mjOBJ_JOINT, ("shoulder", "wrist"))
        self._joints, self._qpos = joints, model.jnt_qposadr[joints]
        self._finger = int(_ids(model, mujoco.mjtObj.mjOBJ_GEOM, ("finger",))[0])
        self._target = int(_ids(model, mujoco.mjtObj.mjOBJ_GEOM, ("target",))[0])
        self._camera = int(_ids(model, mujoco.mjtObj.mjOBJ_CAMERA, ("fixed",))[0])

    # Height of the top camera in goals mode. The suite's 0.75 m frames the whole arena, where
    # the arm is a 1-pixel line at 48 px and a VAE learns nothing of it; 0.55 m still holds the
    # full reach (0.21 m) and makes the arm about twice as large.
    CAMERA_HEIGHT = 0.55

    def hide(self, model: mujoco.MjModel) -> None:
        """Set the target sphere's alpha to 0 and bring the top camera down to frame the arm."""
        self.bind(model)
        model.geom_rgba[self._target, 3] = 0.0
        model.cam_pos[self._camera, 2] = self.CAMERA_HEIGHT

    def sample(
        self, model: mujoco.MjModel, data: mujoco.MjData, random: np.random.RandomState
    ) -> None:
        """Draw the shoulder and wrist angles."""
        self.bind(model)
        data.qpos[self._qpos] = _uniform_joints(model, self._joints, random)

    def achieved(self, model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray) -> None:
        """The fingertip's (x, y)."""
        self.bind(model)
        out[:] = data.geom_xpos[self._finger, :2]


class ManipulatorBallGoal(GoalTask):
    """dm_control ``manipulator`` ``bring_ball``: the ball somewhere in the task's target area.

    The goal (x, z) is drawn as ``Bring.initialize_episode`` draws its target (x in [-0.4, 0.4],
    z in [0.1, 0.4]); the goal space is the ball's (x, z). The goal image shows the ball there
    and the arm in the episode's start pose. The task's target-ball marker is hidden; the
    task's reward and ``target_pos`` state still refer to it.
    """

    dim = 2
    # manipulator.Bring.initialize_episode's target area.
    X_RANGE = (-0.4, 0.4)
    Z_RANGE = (0.1, 0.4)

    def _bind(self, model: mujoco.MjModel) -> None:
        # The slide joints have ref = the body's position, so their qpos is the world x and z.
        joints = _ids(model, mujoco.mjtObj.mjOBJ_JOINT, ("ball_x", "ball_z"))
        self._qpos = model.jnt_qposadr[joints]
        self._ball = int(_ids(model, mujoco.mjtObj.mjOBJ_BODY, ("ball",))[0])
        self._target = int(_ids(model, mujoco.mjtObj.mjOBJ_GEOM, ("target_ball",))[0])

    def hide(self, model: mujoco.MjModel) -> None:
        """Set the target-ball marker's alpha to 0."""
        self.bind(model)
        model.geom_rgba[self._target, 3] = 0.0

    def sample(
        self, model: mujoco.MjModel, data: mujoco.MjData, random: np.random.RandomState
    ) -> None:
        """Draw the ball's x and z; the arm keeps its start pose."""
        self.bind(model)
        x = random.uniform(*self.X_RANGE)
        z = random.uniform(*self.Z_RANGE)
        data.qpos[self._qpos] = x, z

    def achieved(self, model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray) -> None:
        """The ball's (x, z)."""
        self.bind(model)
        out[0] = data.xpos[self._ball, 0]
        out[1] = data.xpos[self._ball, 2]


class JacoReachGoal(GoalTask):
    """Jaco ``reach_site_vision``: a random arm configuration; the goal space is the pinch site.

    The six arm joints are drawn uniformly within their limits (in [-pi, pi) for the unlimited
    ones) and the fingers keep their start values. A draw is kept when the pinch site lies in
    the box where the task places its target (x, y in [-0.2, 0.2], z in [0.02, 0.4] m, so the
    hand is above the table and in the camera's view) and the arm touches neither the table nor
    itself; about 1 draw in 50 is kept, which takes well under a millisecond. The task's target
    site is hidden; the task's reward and ``target_pos`` state still refer to it.

    Args:
        max_tries: draws before giving up with a ``RuntimeError``.
    """

    dim = 3
    # dm_control.manipulation.reach._SITE_WORKSPACE.target_bbox.
    LOWER = np.array([-0.2, -0.2, 0.02])
    UPPER = np.array([0.2, 0.2, 0.4])
    ARM_JOINTS = tuple(f"jaco_arm/joint_{i}" for i in range(1, 7))
    PINCH_SITE = "jaco_arm/jaco_hand/pinchsite"
    TARGET_SITE = "target_site"

    def __init__(self, max_tries: int = 10_000) -> None:
        super().__init__()
        self.max_tries = max_tries

    def _bind(self, model: mujoco.MjModel) -> None:
        joints = _ids(model, mujoco.mjtObj.mjOBJ_JOINT, self.ARM_JOINTS)
        self._joints, self._qpos = joints, model.jnt_qposadr[joints]
        self._pinch = int(_ids(model, mujoco.mjtObj.mjOBJ_SITE, (self.PINCH_SITE,))[0])
        self._target = int(_ids(model, mujoco.mjtObj.mjOBJ_SITE, (self.TARGET_SITE,))[0])

    def hide(self, model: mujoco.MjModel) -> None:
        """Set the target site's alpha to 0."""
        self.bind(model)
        model.site_rgba[self._target, 3] = 0.0

    def sample(
        self, model: mujoco.MjModel, data: mujoco.MjData, random: np.random.RandomState
    ) -> None:
        """Draw arm joints until the pinch site is in the target box and nothing collides."""
        self.bind(model)
        for _ in range(self.max_tries):
            data.qpos[self._qpos] = _uniform_joints(model, self._joints, random)
            mujoco.mj_kinematics(model, data)
            pinch = data.site_xpos[self._pinch]
            if (pinch < self.LOWER).any() or (pinch > self.UPPER).any():
                continue
            mujoco.mj_collision(model, data)
            if data.ncon == 0:
                return
        raise RuntimeError(f"No collision-free Jaco goal found in {self.max_tries} draws.")

    def achieved(self, model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray) -> None:
        """The pinch site's (x, y, z)."""
        self.bind(model)
        out[:] = data.site_xpos[self._pinch]


# (domain, task) -> goal task; a task of None stands for every task of the domain.
DMC_GOALS: dict[tuple[str, str | None], type[GoalTask]] = {
    ("reacher", None): ReacherGoal,
    ("manipulator", "bring_ball"): ManipulatorBallGoal,
}

JACO_GOALS: dict[str, type[GoalTask]] = {"reach_site_vision": JacoReachGoal}


def dmc_goal_task(domain: str, task: str) -> GoalTask:
    """The goals of a dm_control suite task.

    Args:
        domain: suite domain.
        task: task of that domain.

    Raises:
        ValueError: when the task has no goals; the message lists the supported ones.
    """
    cls = DMC_GOALS.get((domain, None)) or DMC_GOALS.get((domain, task))
    if cls is None:
        supported = ", ".join(f"{d} {t or '(any task)'}" for d, t in DMC_GOALS)
        raise ValueError(
            f"goals=True is not supported for dm_control domain {domain!r}, task {task!r}. "
            f"Supported: {supported}."
        )
    return cls()


def jaco_goal_task(task: str) -> GoalTask:
    """The goals of a Jaco task.

    Args:
        task: a :data:`~reverie.envs.jaco.TASKS` name.

    Raises:
        ValueError: when the task has no goals; the message lists the supported ones.
    """
    if task not in JACO_GOALS:
        raise ValueError(
            f"goals=True is not supported for Jaco task {task!r}. "
            f"Supported: {', '.join(JACO_GOALS)}."
        )
    return JACO_GOALS[task]()


class GoalSampler:
    """Per-instance goals of a pixel env: goal images, goal states and achieved goals.

    The env calls :meth:`reset` for each instance it resets (inside its renderer's
    :meth:`~reverie.envs._mujoco.FastRenderer.current`), :meth:`update` whenever it reads an
    instance's state, and adds :meth:`entries` to every output. The goal of an instance stays
    the same until that instance is reset.

    Sampling draws from the env's own random state, so the goals follow the seed; it leaves
    the physics exactly as the reset left it (the integration state is restored and
    ``mj_forward`` recomputes the rest).

    Args:
        task: the task's goals.
        num: number of instances.
        height: goal image height.
        width: goal image width.

    Attributes:
        pixels: uint8 (num, height, width, 3), the goal images.
        state: float32 (num, dim), the goal states.
        achieved: float32 (num, dim), the last achieved goal of each instance.
        qpos: float64 (num, nq), the full goal configuration of each instance, for checks
            (``None`` before the first reset).
    """

    def __init__(self, task: GoalTask, num: int, height: int, width: int) -> None:
        self.task = task
        self.pixels = np.zeros((num, height, width, 3), np.uint8)
        self.state = np.zeros((num, task.dim), np.float32)
        self.achieved = np.zeros((num, task.dim), np.float32)
        self.qpos: np.ndarray | None = None
        self._saved: np.ndarray | None = None

    def specs(self, batch: tuple[int, ...] | torch.Size) -> dict[str, TensorSpec]:
        """The observation specs of the entries, for batch size ``batch``."""
        batch = tuple(batch)
        height, width = self.pixels.shape[1:3]
        dim = self.task.dim
        return {
            "goal": Composite(
                pixels=Bounded(0, 255, shape=(*batch, height, width, 3), dtype=torch.uint8),
                state=Unbounded(shape=(*batch, dim), dtype=torch.float32),
                shape=batch,
            ),
            "achieved_goal": Unbounded(shape=(*batch, dim), dtype=torch.float32),
        }

    def reset(
        self,
        i: int,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        random: np.random.RandomState,
        renderer: FastRenderer,
    ) -> None:
        """Draw instance ``i``'s goal, render it, and restore the start state of ``data``."""
        task = self.task
        task.hide(model)
        size = mujoco.mj_stateSize(model, _STATE)
        if self._saved is None or self._saved.size != size:
            self._saved = np.empty(size, np.float64)
        if self.qpos is None or self.qpos.shape[1] != model.nq:
            self.qpos = np.zeros((len(self.state), model.nq))
        mujoco.mj_getState(model, data, self._saved, _STATE)
        try:
            task.sample(model, data, random)
            mujoco.mj_forward(model, data)
            task.achieved(model, data, self.state[i])
            self.qpos[i] = data.qpos
            renderer.render(model, data, self.pixels[i])
        finally:
            mujoco.mj_setState(model, data, self._saved, _STATE)
            mujoco.mj_forward(model, data)

    def update(self, i: int, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Read instance ``i``'s achieved goal from ``data``."""
        self.task.achieved(model, data, self.achieved[i])

    def entries(self) -> dict[tuple[str, ...] | str, np.ndarray]:
        """Copies of the goal entries, with a leading instance dimension, for one output."""
        return {
            ("goal", "pixels"): self.pixels.copy(),
            ("goal", "state"): self.state.copy(),
            "achieved_goal": self.achieved.copy(),
        }
