"""Robot soccer shooting from a robot's camera, after Asada et al.'s vision-based RL for RoboCup.

A two-wheeled robot on a bounded field has to push an orange ball into a blue goal, seeing only
through a camera that looks forward from its front. An optional goalkeeper guards the goal line.
The scene is a MuJoCo model built from our own MJCF (:func:`scene_xml`):

- the field is ``4 x 3`` m (``x`` in ``[-2, 2]``, ``y`` in ``[-1.5, 1.5]``) with no walls: the
  trial ends when the ball or the robot leaves it (``keep_ball_in=True`` adds unseen walls that
  only the ball meets, and then only the robot's leaving ends it, as in the paper);
- the goal is 1 m wide and 0.4 m high, its mouth on the line ``x = 2``; its back panel is blue,
  its left post (``y > 0``, on the left of a robot facing the goal) light blue and its right
  post dark blue, so that the goal's orientation can be read from the two posts;
- the ball (radius 0.1 m) is a free body that MuJoCo rolls and bounces;
- the robot is kinematic: its two wheel speeds set its planar velocity (differential drive) on
  every physics step, and MuJoCo resolves its contacts with the ball and the keeper;
- the keeper (red box) slides along the goal line in front of the goal (see
  :class:`SoccerShootEnv` for its behaviour).

Every object is drawn in one flat, unlit colour (:data:`~reverie.envs.soccer_blobs.SOCCER_COLORS`).

The ``blobs`` features (:data:`~reverie.envs.soccer_blobs.BLOB_FIELDS`) are computed without
rendering, by casting the camera's pixel rays at the objects' true shapes: since the camera
neither pitches nor rolls, each image column is a vertical plane, which meets the boxes in a
segment and the ball in a circle; a depth test per column orders the objects. The result is the
pixel masks the renderer would draw (pixel centres, no antialiasing), from which the features
come by the same formulas as :class:`~reverie.transforms.vision.ColorBlobs` uses.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numba
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from reverie.envs._mujoco import FastRenderer
from reverie.envs.soccer_blobs import (
    BLOB_FIELDS,
    BLOB_INDEX,
    COLOR_CLASSES,
    SOCCER_COLORS,
    blob_spec,
)

__all__ = [
    "BLOB_FIELDS",
    "PRIMITIVES",
    "REWARD_MODES",
    "STATE_FIELDS",
    "Primitive",
    "SoccerShootEnv",
    "camera_fov",
    "scene_xml",
]

# ------------------------------------------------------------------ geometry (metres, radians)
FIELD_HALF_LENGTH = 2.0
FIELD_HALF_WIDTH = 1.5
GOAL_X = FIELD_HALF_LENGTH
GOAL_HALF_WIDTH = 0.5
GOAL_HEIGHT = 0.4
GOAL_DEPTH = 0.4
POST_HALF = 0.03
PANEL_HALF = 0.02
BALL_RADIUS = 0.1
ROBOT_HALF = (0.15, 0.12, 0.075)
CAMERA_AHEAD = 0.16  # just in front of the robot's face, so that the robot never sees itself
CAMERA_HEIGHT = 0.2
FOVY = 45.0
KEEPER_HALF = (0.1, 0.15, 0.15)
KEEPER_X = GOAL_X - KEEPER_HALF[0] - 0.05
KEEPER_RANGE = GOAL_HALF_WIDTH - KEEPER_HALF[1]
KEEPER_FOV = math.radians(120.0)
WHEEL_SPEED = 0.4  # m/s of a wheel at full speed, forward or backward
TRACK = 0.24  # distance between the wheels
TIMESTEP = 0.01
EASY_BALL_DISTANCE = 0.5  # from the goal line, at mission 0
SPAWN_MARGIN = 0.3

REWARD_MODES = ("shoot", "avoid")
SHOOT_REWARD = 3.0
COLLISION_REWARD = -1.0

#: Layout of the ``state`` vector.
STATE_FIELDS: tuple[str, ...] = (
    "robot_x",
    "robot_y",
    "robot_heading",
    "ball_x",
    "ball_y",
    "keeper_x",
    "keeper_y",
)


class Primitive(NamedTuple):
    """One action primitive: a command for each motor and the wheel speeds it gives (m/s)."""

    left: str
    right: str
    left_speed: float
    right_speed: float


_COMMANDS = (("forward", 1.0), ("stop", 0.0), ("backward", -1.0))
#: The 9 action primitives, index ``3 * left + right`` with forward = 0, stop = 1, backward = 2.
PRIMITIVES: tuple[Primitive, ...] = tuple(
    Primitive(left, right, vl * WHEEL_SPEED, vr * WHEEL_SPEED)
    for left, vl in _COMMANDS
    for right, vr in _COMMANDS
)
_WHEELS = np.array([[p.left_speed, p.right_speed] for p in PRIMITIVES])


def _rgba(name: str) -> str:
    return " ".join(f"{c / 255:.6f}" for c in SOCCER_COLORS[name]) + " 1"


def scene_xml(
    *,
    keeper: bool,
    width: int,
    height: int,
    fovy: float = FOVY,
    camera_height: float = CAMERA_HEIGHT,
    walls: bool = False,
) -> str:
    """The MJCF of the soccer scene.

    Colours are exact in the image: with no lights, MuJoCo draws a surface in
    ``(0.3 + emission) * rgba``, so an emission of 0.7 gives the material's own colour.

    Args:
        keeper: include the goalkeeper.
        width: camera image width (sets the offscreen buffer).
        height: camera image height.
        fovy: the camera's vertical field of view in degrees.
        camera_height: the camera's height above the floor in metres.
        walls: add unseen walls on the field lines that only the ball meets, open at the
            goal's mouth.
    """
    flat = 'emission="0.7" specular="0" shininess="0" reflectance="0"'
    rx, ry, rz = ROBOT_HALF
    kx, ky, kz = KEEPER_HALF
    goal_mid = GOAL_X + GOAL_DEPTH + PANEL_HALF
    post_x = GOAL_X + POST_HALF
    post_y = GOAL_HALF_WIDTH + POST_HALF
    half_h = GOAL_HEIGHT / 2
    keeper_body = f"""
    <body name="keeper" pos="{KEEPER_X} 0 0">
      <joint name="keeper_y" type="slide" axis="0 1 0" range="{-KEEPER_RANGE} {KEEPER_RANGE}"/>
      <geom name="keeper" type="box" size="{kx} {ky} {kz}" pos="0 0 {kz}" material="keeper"
            mass="50" contype="2" conaffinity="2"/>
    </body>"""
    # counts the robot's contacts with the keeper inside mj_step, cheaper than reading contacts
    keeper_sensor = """
  <sensor>
    <contact name="collision" geom1="robot" geom2="keeper" data="found" num="1"/>
  </sensor>"""
    # contype/conaffinity: the ball (bits 0 and 1) meets everything; the robot and the keeper
    # (bit 1) meet the ball and each other but not the floor; the goal and floor (bit 0) only
    # the ball.
    return f"""
<mujoco model="soccer_shoot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}"/>
  <statistic extent="3" center="0 0 0"/>
  <visual>
    <headlight active="0" ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="0.005" zfar="30"/>
    <quality shadowsize="0" offsamples="0" numslices="64" numstacks="32"/>
    <global offwidth="{width}" offheight="{height}"/>
  </visual>
  <asset>
    <material name="floor" rgba="0.157 0.431 0.157 1" {flat}/>
    <material name="robot" rgba="0.85 0.85 0.85 1" {flat}/>
    <material name="ball" rgba="{_rgba("ball")}" {flat}/>
    <material name="goal" rgba="{_rgba("goal")}" {flat}/>
    <material name="left_post" rgba="{_rgba("left_post")}" {flat}/>
    <material name="right_post" rgba="{_rgba("right_post")}" {flat}/>
    <material name="keeper" rgba="{_rgba("keeper")}" {flat}/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="3 2 0.1" material="floor"/>
    <geom name="goal" type="box" pos="{goal_mid} 0 {half_h}"
          size="{PANEL_HALF} {GOAL_HALF_WIDTH + 2 * POST_HALF} {half_h}" material="goal"/>
    <geom name="left_post" type="box" pos="{post_x} {post_y} {half_h}"
          size="{POST_HALF} {POST_HALF} {half_h}" material="left_post"/>
    <geom name="right_post" type="box" pos="{post_x} {-post_y} {half_h}"
          size="{POST_HALF} {POST_HALF} {half_h}" material="right_post"/>
    <body name="robot">
      <joint name="robot_x" type="slide" axis="1 0 0"/>
      <joint name="robot_y" type="slide" axis="0 1 0"/>
      <joint name="robot_yaw" type="hinge" axis="0 0 1"/>
      <geom name="robot" type="box" size="{rx} {ry} {rz}" pos="0 0 {rz}" material="robot"
            mass="20" contype="2" conaffinity="2"/>
      <camera name="eye" pos="{CAMERA_AHEAD} 0 {camera_height}" xyaxes="0 -1 0 0 0 1"
              fovy="{fovy}"/>
    </body>
    <body name="ball" pos="0 0 {BALL_RADIUS}">
      <joint name="ball" type="free" damping="0.005"/>
      <geom name="ball" type="sphere" size="{BALL_RADIUS}" material="ball" mass="0.4"
            contype="3" conaffinity="3" friction="0.8 0.005 0.001"/>
    </body>{keeper_body if keeper else ""}{_walls() if walls else ""}
  </worldbody>{keeper_sensor if keeper else ""}
</mujoco>
"""


# _view writes the blob vector by position; they must be the layout's
assert (BLOB_INDEX["goal_orientation"], BLOB_INDEX["goal_shape"]) == (10, 16), BLOB_INDEX


def _walls() -> str:
    """The MJCF of boxes just outside the field lines, open at the goal's mouth.

    The ball (contype 1) bounces off them, the robot and the keeper (bit 1 only) pass through.
    They are in geom group 3, which the renderer leaves out, so that the camera never sees
    them, as the rendering-free view does not.
    """
    t, h = 0.05, 0.15  # half thickness and half height
    lx, ly = FIELD_HALF_LENGTH, FIELD_HALF_WIDTH
    side = (ly - GOAL_HALF_WIDTH - 2 * POST_HALF) / 2  # half length of a goal-line piece
    boxes = [
        (0.0, ly + t, lx + 2 * t, t),
        (0.0, -ly - t, lx + 2 * t, t),
        (-lx - t, 0.0, t, ly),
        (lx + t, ly - side, t, side),
        (lx + t, -ly + side, t, side),
    ]
    return "".join(
        f"""
    <geom name="wall{i}" type="box" pos="{x} {y} {h}" size="{sx} {sy} {h}" group="3"
          rgba="0 0 0 0" contype="1" conaffinity="1"/>"""
        for i, (x, y, sx, sy) in enumerate(boxes)
    )


@numba.njit(cache=True)
def _slab(low, high, direction):  # pragma: no cover - compiled
    """Depths at which a ray of horizontal ``direction`` is between ``low`` and ``high``."""
    if direction == 0:
        return (-np.inf, np.inf) if low <= 0 <= high else (np.inf, np.inf)
    a, b = low / direction, high / direction
    return min(a, b), max(a, b)


@numba.njit(cache=True)
def _view(camera, heading, ball, boxes, slopes, f, label, blobs):  # pragma: no cover - compiled
    """Cast the camera's pixel rays at the scene; write the label image and the blob features.

    The camera looks horizontally, so image column ``j`` is one vertical plane of rays
    ``C + s * (D_j, e_i)``, ``s`` being the depth along the optical axis, ``D_j`` the column's
    horizontal direction and ``e_i`` (``slopes``) the row's. An upright box meets the plane in
    a segment ``[s_in, s_out]`` of depths, and as the camera is above the bottom ``z0`` and
    below the top ``z1`` of every box, it sees the box in the rows whose slope lies in
    ``[(z0 - z_c) / s_in, (z1 - z_c) / s_in]``. The ball is tested ray by ray. The objects'
    footprints never overlap, so in each column the object whose footprint the plane enters
    first hides the others.

    Args:
        camera: ``(3,)`` camera position.
        heading: robot (and camera) heading.
        ball: ``(3,)`` ball centre.
        boxes: ``(n, 2, 3)`` lower and upper corners of the boxes of classes 2, 3, ...
        slopes: ``(H,)`` upward slope of each row per unit depth.
        f: focal length in pixels.
        label: ``(H, W)`` int8 output: 0 for nothing, 1 for the ball, 2 + b for box ``b``.
        blobs: ``(len(BLOB_FIELDS),)`` float32 output, as ``blob_features`` computes them.
    """
    height, width = label.shape
    cos, sin = math.cos(heading), math.sin(heading)
    cx, cy, cz = camera[0], camera[1], camera[2]
    bx, by, bz = ball[0] - cx, ball[1] - cy, ball[2] - cz
    c_ball = bx * bx + by * by + bz * bz - BALL_RADIUS * BALL_RADIUS
    n_box = boxes.shape[0]
    classes = 6
    count = np.zeros(classes)
    row_sum = np.zeros(classes)
    col_sum = np.zeros(classes)
    row_lo = np.full(classes, height)
    row_hi = np.full(classes, -1)
    col_lo = np.full(classes, width)
    col_hi = np.full(classes, -1)
    top = np.empty(n_box)
    bottom = np.empty(n_box)
    depth = np.empty(n_box)
    centre = height / 2 - 0.5
    for j in range(width):
        a = (j + 0.5 - width / 2) / f
        dx, dy = cos + a * sin, sin - a * cos
        norm2 = 1.0 + a * a
        along = dx * bx + dy * by
        foot = along * along - norm2 * (bx * bx + by * by - BALL_RADIUS * BALL_RADIUS)
        ball_depth = (along - math.sqrt(foot)) / norm2 if foot >= 0 else np.inf
        for b in range(n_box):
            lo_x, hi_x = _slab(boxes[b, 0, 0] - cx, boxes[b, 1, 0] - cx, dx)
            lo_y, hi_y = _slab(boxes[b, 0, 1] - cy, boxes[b, 1, 1] - cy, dy)
            s_in, s_out = max(lo_x, lo_y), min(hi_x, hi_y)
            if s_in > s_out or s_out <= 0:
                depth[b] = np.inf
                continue
            s_in = max(s_in, 1e-3)
            depth[b] = s_in
            top[b] = math.ceil(centre - (boxes[b, 1, 2] - cz) / s_in * f)
            bottom[b] = math.floor(centre - (boxes[b, 0, 2] - cz) / s_in * f)
        for i in range(height):
            e = slopes[i]
            best, k = np.inf, 0
            if ball_depth < np.inf:
                q = along + e * bz
                if q > 0 and q * q >= (norm2 + e * e) * c_ball:
                    best, k = ball_depth, 1
            for b in range(n_box):
                if depth[b] < best and top[b] <= i <= bottom[b]:
                    best, k = depth[b], 2 + b
            label[i, j] = k
            if k:
                count[k] += 1
                row_sum[k] += i
                col_sum[k] += j
                row_lo[k] = min(row_lo[k], i)
                row_hi[k] = max(row_hi[k], i)
                col_lo[k] = min(col_lo[k], j)
                col_hi[k] = max(col_hi[k], j)
    # per object: the ball (class 1), the goal (classes 2-4), the keeper (class 5)
    blobs[:] = 0.0
    for first, last, at in ((1, 2, 0), (2, 5, 5), (5, 6, 11)):
        n = count[first:last].sum()
        if n < 1:
            continue
        blobs[at] = 1.0
        blobs[at + 1] = ((col_sum[first:last].sum() / n + 0.5) / width) * 2 - 1
        blobs[at + 2] = ((row_sum[first:last].sum() / n + 0.5) / height) * 2 - 1
        blobs[at + 3] = (row_hi[first:last].max() - row_lo[first:last].min() + 1) / height
        blobs[at + 4] = (col_hi[first:last].max() - col_lo[first:last].min() + 1) / width
    left = row_hi[3] - row_lo[3] + 1 if count[3] > 0 else 0
    right = row_hi[4] - row_lo[4] + 1 if count[4] > 0 else 0
    if left + right > 0 and blobs[5] > 0:
        blobs[10] = (right - left) / (right + left)
        if left > 0 and right > 0:  # goal_shape: only with the whole goal's outline in view
            blobs[16] = blobs[10]


class SoccerShootEnv(EnvBase):
    """Shoot a ball into a goal from a robot's camera: Asada et al.'s soccer task as a TorchRL env.

    The action is one-hot over the 9 :data:`PRIMITIVES` (forward / stop / backward for each of
    the two motors). A step lasts ``frame_skip`` physics steps of 0.01 s. Each step yields:

    - ``pixels``: uint8 ``(height, width, 3)``, the robot's camera (only with ``render=True``);
    - ``blobs``: float32, the colour-blob features of the camera view, laid out as
      :data:`~reverie.envs.soccer_blobs.BLOB_FIELDS`, always present and computed from the
      scene's geometry (see the module docstring): the rendering-free learner's input, and the
      reference that :class:`~reverie.transforms.vision.ColorBlobs` reproduces from pixels;
    - ``state``: float32 ``(7,)`` true positions, :data:`STATE_FIELDS` (keeper zeros without a
      keeper), for oracles and evaluation only;
    - ``scored``: bool ``(1,)``, the ball crossed the goal line between the posts this step;
    - ``collision``: bool ``(1,)``, the robot touched the keeper this step;
    - ``reward``: ``"shoot"``: 3.0 on a goal, else 0; ``"avoid"``: -1.0 on a collision with
      the keeper, else 0;
    - ``terminated`` on a goal or when the ball or the robot leaves the field (with
      ``keep_ball_in``, on a goal or when the robot leaves it); ``truncated``
      after ``time_limit`` steps. A collision does not end the trial.

    **Start positions.** ``mission`` sets their difficulty (Learning from Easy Missions). At 0,
    the ball lies 0.5 m in front of the goal's centre and the robot right behind it, facing the
    goal. At 1, ball and robot are anywhere on the field (0.3 m from its edges) and the robot
    faces any way. In between, each position is that fraction of the way from its easy place
    to a uniformly drawn one, and so is the heading (the robot's easy place is behind the ball
    on the line from the goal's centre, facing the ball).

    **Keeper.** It slides along the goal line, between the posts. At every step, while it sees
    the robot (robot in front of the goal line, within 60 degrees of straight ahead), it chases
    it with probability 0.5: it moves towards the robot's ``y``; otherwise (not chasing, or not
    seeing the robot) it moves one way, the other way or not at all, each with probability 1/3.
    It moves at ``keeper_speed`` times the robot's full speed (0.4 m/s); 0 keeps it still. It
    starts at a uniformly drawn place on its line.

    Args:
        width: image width in pixels.
        height: image height in pixels.
        render: render ``pixels``; ``False`` gives the rendering-free env (no ``pixels`` key).
        keeper: add the goalkeeper.
        keeper_speed: the keeper's speed, a fraction in [0, 1] of the robot's full speed.
        mission: start-position difficulty in [0, 1].
        reward_mode: ``"shoot"`` or ``"avoid"``.
        time_limit: steps before the trial is truncated.
        frame_skip: physics steps (0.01 s) per env step.
        fovy: the camera's vertical field of view in degrees, in ``(0, 170]`` (45 by default;
            the horizontal one follows from the image's aspect, see :attr:`fov`).
        camera_height: the camera's height in metres, in ``(0, 0.3)``: 0.2 by default, level
            with the top of the ball, so that a ball the robot pushes fills the image's lower
            half up to the horizon; above 0.2 it looks down on it. Below 0.3 it stays below
            the tops of the goal and the keeper, which the rendering-free view assumes.
        keep_ball_in: the paper's trials: unseen walls on the field lines keep the ball on
            the field (open at the goal's mouth), and a trial ends at a goal or when the robot
            crosses the field line (or at ``time_limit``), so that a missed shot can be
            retried.
        size: a square image of this side; overrides ``width`` and ``height`` when given.
        seed: seed of the start positions and of the keeper; ``None`` draws one.
        device: where the output tensors live.

    Example:
        >>> env = SoccerShootEnv(mission=0.0, seed=0)
        >>> forward = env.action_spec.encode(torch.tensor(0))  # both motors forward
        >>> td = env.rollout(100, lambda td: td.set("action", forward))
        >>> td["next", "reward"].sum().item(), td["next", "terminated"][-1].item()
        (3.0, True)
    """

    # frame skip happens in _step; TorchRL must not add its own FrameSkipTransform
    _has_frame_skip = True

    def __init__(
        self,
        *,
        width: int = 64,
        height: int = 48,
        render: bool = True,
        keeper: bool = False,
        keeper_speed: float = 1.0,
        mission: float = 1.0,
        reward_mode: str = "shoot",
        time_limit: int = 500,
        frame_skip: int = 5,
        fovy: float = FOVY,
        camera_height: float = CAMERA_HEIGHT,
        keep_ball_in: bool = False,
        size: int | None = None,
        seed: int | None = None,
        device: torch.device | str = "cpu",
    ):
        if size is not None:
            width = height = size
        for name, value in (("width", width), ("height", height)):
            if int(value) != value or value < 8:
                raise ValueError(f"{name} must be an integer >= 8, got {value!r}.")
        if reward_mode not in REWARD_MODES:
            raise ValueError(f"reward_mode must be one of {REWARD_MODES}, got {reward_mode!r}.")
        if int(time_limit) != time_limit or time_limit < 1:
            raise ValueError(f"time_limit must be an integer >= 1, got {time_limit!r}.")
        if int(frame_skip) != frame_skip or frame_skip < 1:
            raise ValueError(f"frame_skip must be an integer >= 1, got {frame_skip!r}.")
        _check_fraction("mission", mission)
        _check_fraction("keeper_speed", keeper_speed)
        try:
            wide = 0.0 < float(fovy) <= 170.0  # also refuses NaN
        except (TypeError, ValueError):
            wide = False
        if not wide:
            raise ValueError(f"fovy must be a number of degrees in (0, 170], got {fovy!r}.")
        try:
            level = 0.0 < float(camera_height) < KEEPER_HALF[2] * 2
        except (TypeError, ValueError):
            level = False
        if not level:
            raise ValueError(
                f"camera_height must be a number of metres in (0, 0.3), got {camera_height!r}."
            )
        super().__init__(device=device, batch_size=torch.Size([]))
        self.width, self.height = int(width), int(height)
        self.renders, self.keeper = bool(render), bool(keeper)
        self.reward_mode, self.time_limit = reward_mode, int(time_limit)
        self.frame_skip, self.fovy = int(frame_skip), float(fovy)
        self.camera_height, self.keep_ball_in = float(camera_height), bool(keep_ball_in)
        # what reset uses next; set_mission and set_keeper_speed change them
        self._next_mission, self._next_keeper_speed = float(mission), float(keeper_speed)
        self.mission, self.keeper_speed = float(mission), float(keeper_speed)

        self._model = mujoco.MjModel.from_xml_string(
            scene_xml(
                keeper=self.keeper,
                width=self.width,
                height=self.height,
                fovy=self.fovy,
                camera_height=self.camera_height,
                walls=self.keep_ball_in,
            )
        )
        self._data = mujoco.MjData(self._model)
        m = self._model
        self._ball_qpos = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "ball")]
        self._keeper_qpos = self._keeper_qvel = -1
        if self.keeper:
            joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "keeper_y")
            self._keeper_qpos, self._keeper_qvel = m.jnt_qposadr[joint], m.jnt_dofadr[joint]
        boxes = [self._box(name) for name in COLOR_CLASSES[1:] if name != "keeper"]
        if self.keeper:
            boxes.append(self._box("keeper"))
        # boxes of classes 2, 3, ... of COLOR_CLASSES; the keeper's row follows its slide
        self._boxes = np.array(boxes)
        f = (self.height / 2) / math.tan(math.radians(self.fovy) / 2)
        self._focal = f
        self._slopes = (self.height / 2 - np.arange(self.height) - 0.5) / f
        self._labels = np.zeros((self.height, self.width), np.int8)
        self._renderer = FastRenderer(m, self.height, self.width, camera="eye") if render else None
        self._steps = 0
        self._cpu = self.device is None or self.device.type == "cpu"
        self._make_specs()
        self._set_seed(seed)

    # ----------------------------------------------------------------- public, for curricula
    def set_mission(self, level: float) -> None:
        """Set the start-position difficulty in [0, 1], used from the next reset on."""
        _check_fraction("mission", level)
        self._next_mission = float(level)

    def set_keeper_speed(self, fraction: float) -> None:
        """Set the keeper's speed (fraction of the robot's full speed), from the next reset on."""
        _check_fraction("keeper_speed", fraction)
        self._next_keeper_speed = float(fraction)

    def place(
        self,
        *,
        robot: tuple[float, float, float] | None = None,
        ball: tuple[float, float] | None = None,
        keeper_y: float | None = None,
    ) -> TensorDictBase:
        """Move objects by hand (scripted tests and demos), at rest; call it after a reset.

        Args:
            robot: ``(x, y, heading)``.
            ball: ``(x, y)``, on the floor.
            keeper_y: the keeper's place on its line (clipped to it).

        Returns:
            The observation of the new scene, as :meth:`reset` gives it; step from it.
        """
        d = self._data
        if robot is not None:
            d.qpos[:3] = robot
        if ball is not None:
            d.qpos[self._ball_qpos : self._ball_qpos + 3] = (*ball, BALL_RADIUS)
            d.qpos[self._ball_qpos + 3 : self._ball_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
        if keeper_y is not None:
            if not self.keeper:
                raise ValueError("This env has no keeper (keeper=False).")
            d.qpos[self._keeper_qpos] = np.clip(keeper_y, -KEEPER_RANGE, KEEPER_RANGE)
        d.qvel[:] = 0.0
        mujoco.mj_forward(self._model, d)
        return self._output(False, False, False, False, None)

    @property
    def fov(self) -> tuple[float, float]:
        """The camera's ``(horizontal, vertical)`` field of view in degrees."""
        return camera_fov(self.fovy, self.width, self.height)

    @property
    def labels(self) -> np.ndarray:
        """What each pixel of the latest view shows, found without rendering, ``(H, W)`` int8.

        0 is nothing, then ``1 + k`` for class ``k`` of
        :data:`~reverie.envs.soccer_blobs.COLOR_CLASSES` (ball, goal panel, left post, right
        post, keeper). The ``blobs`` entry is computed from it.
        """
        return self._labels.copy()

    @property
    def model(self) -> mujoco.MjModel:
        """The MuJoCo model (for tests and viewers)."""
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data of the scene."""
        return self._data

    # ----------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        device = self.device
        flag = Categorical(2, shape=(1,), dtype=torch.bool, device=device)
        observation = {
            "blobs": blob_spec((), device),
            "state": Unbounded(shape=(len(STATE_FIELDS),), dtype=torch.float32, device=device),
            "scored": flag.clone(),
            "collision": flag.clone(),
        }
        if self.renders:
            observation["pixels"] = Bounded(
                0, 255, shape=(self.height, self.width, 3), dtype=torch.uint8, device=device
            )
        self.observation_spec = Composite(observation, shape=(), device=device)
        self.action_spec = OneHot(len(PRIMITIVES), dtype=torch.bool, device=device)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=device)
        self.full_done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), device=device
        )

    def _box(self, name: str) -> np.ndarray:
        """World-frame ``[low, high]`` corners of an upright box geom (at the initial pose)."""
        m = self._model
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        mujoco.mj_kinematics(m, self._data)
        centre, half = self._data.geom_xpos[g].copy(), m.geom_size[g].copy()
        return np.stack([centre - half, centre + half])

    # ----------------------------------------------------------------- EnvBase
    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.mission, self.keeper_speed = self._next_mission, self._next_keeper_speed
        d = self._data
        mujoco.mj_resetData(self._model, d)
        ball, robot, heading, keeper_y = self._start()
        d.qpos[:3] = (*robot, heading)
        d.qpos[self._ball_qpos : self._ball_qpos + 3] = (*ball, BALL_RADIUS)
        d.qpos[self._ball_qpos + 3 : self._ball_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
        if self.keeper:
            d.qpos[self._keeper_qpos] = keeper_y
        mujoco.mj_forward(self._model, d)
        self._steps = 0
        return self._output(False, False, False, False, None)

    def _start(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Draw start positions for the current mission (see the class docstring)."""
        rng, m = self._rng, self.mission
        keeper_y = float(rng.uniform(-KEEPER_RANGE, KEEPER_RANGE)) if self.keeper else 0.0
        lo = np.array([-FIELD_HALF_LENGTH + SPAWN_MARGIN, -FIELD_HALF_WIDTH + SPAWN_MARGIN])
        hi = np.array([GOAL_X - SPAWN_MARGIN, FIELD_HALF_WIDTH - SPAWN_MARGIN])
        behind = BALL_RADIUS + ROBOT_HALF[0] + 0.1
        easy_ball = np.array([GOAL_X - EASY_BALL_DISTANCE, 0.0])
        for _ in range(100):  # rejection sampling; the draws stay seeded
            ball = easy_ball + m * (rng.uniform(lo, hi) - easy_ball)
            away = ball - np.array([GOAL_X, 0.0])
            away /= np.linalg.norm(away)
            easy_robot = ball + behind * away
            robot = easy_robot + m * (rng.uniform(lo, hi) - easy_robot)
            to_ball = ball - robot
            easy_heading = math.atan2(to_ball[1], to_ball[0])
            turn = _wrap(rng.uniform(-math.pi, math.pi) - easy_heading)
            heading = _wrap(easy_heading + m * turn)
            if np.linalg.norm(robot - ball) < BALL_RADIUS + 0.2 + 0.05:
                continue
            if self.keeper and robot[0] > KEEPER_X - 0.45 and abs(robot[1] - keeper_y) < 0.45:
                continue
            break
        return ball, robot, heading, keeper_y

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.pack_arrays(self.step_arrays(tensordict))

    def step_arrays(self, tensordict: TensorDictBase) -> dict[str, np.ndarray]:
        """One step, as :meth:`_step` takes it, with its outputs as numpy arrays, not tensors.

        :class:`~reverie.transforms.primitives.RepeatUntilStateChange` repeats primitives
        through this, and :meth:`pack_arrays` turns the last output into the step's
        tensordict; ``_step`` is the two in a row.

        Args:
            tensordict: holds the one-hot ``action``.
        """
        action = tensordict.get("action")
        if action.dtype == torch.bool:
            action = action.view(torch.uint8)  # argmax has no bool kernel
        left, right = _WHEELS[int(action.argmax(-1))]
        forward, turn = (left + right) / 2, (right - left) / TRACK
        m, d = self._model, self._data
        keeper_velocity = self._keeper_velocity() if self.keeper else 0.0
        scored = out = collision = False
        qpos, qvel, sensor = d.qpos, d.qvel, d.sensordata
        ball_x, keeper_q, keeper_v = self._ball_qpos, self._keeper_qpos, self._keeper_qvel
        ball_in = self.keep_ball_in
        for _ in range(self.frame_skip):
            heading = qpos[2]
            qvel[0] = forward * math.cos(heading)
            qvel[1] = forward * math.sin(heading)
            qvel[2] = turn
            if self.keeper:
                # stop at the ends of the line rather than push into the joint's limits
                y = qpos[keeper_q]
                high, low = (KEEPER_RANGE - y) / TIMESTEP, (-KEEPER_RANGE - y) / TIMESTEP
                qvel[keeper_v] = min(max(keeper_velocity, low), high)
            mujoco.mj_step(m, d)
            # mj_step's sensors saw the contacts at the start of this physics step
            collision = collision or (self.keeper and sensor[0] > 0)
            scored, out = _judge(qpos[0], qpos[1], qpos[ball_x], qpos[ball_x + 1], ball_in)
            if scored or out:
                break
        # the image shows the state after the step: frames of bodies and camera
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        self._steps += 1
        terminated = scored or out
        truncated = not terminated and self._steps >= self.time_limit
        if self.reward_mode == "shoot":
            reward = SHOOT_REWARD if scored else 0.0
        else:
            reward = COLLISION_REWARD if collision else 0.0
        return self._arrays(scored, collision, terminated, truncated, reward)

    def _keeper_velocity(self) -> float:
        d, rng = self._data, self._rng
        speed = self.keeper_speed * WHEEL_SPEED
        dx, dy = d.qpos[0] - KEEPER_X, d.qpos[1] - d.qpos[self._keeper_qpos]
        sees = dx < 0 and abs(math.atan2(dy, -dx)) <= KEEPER_FOV / 2
        chase, direction = rng.random() < 0.5, float(rng.integers(-1, 2))
        if sees and chase:
            dt = TIMESTEP * self.frame_skip
            return math.copysign(min(speed, abs(dy) / dt), dy)
        return direction * speed

    def _output(self, scored, collision, terminated, truncated, reward) -> TensorDictBase:
        return self.pack_arrays(self._arrays(scored, collision, terminated, truncated, reward))

    def _arrays(self, scored, collision, terminated, truncated, reward) -> dict[str, np.ndarray]:
        """The observation of the current scene and the step's flags, as numpy arrays."""
        q = self._data.qpos
        ball = q[self._ball_qpos : self._ball_qpos + 3]
        keeper_y = q[self._keeper_qpos] if self.keeper else 0.0
        keeper = (KEEPER_X, keeper_y) if self.keeper else (0.0, 0.0)
        state = np.array([q[0], q[1], _wrap(q[2]), ball[0], ball[1], *keeper], np.float32)
        if self.keeper:
            self._boxes[-1, 0, 1] = keeper_y - KEEPER_HALF[1]
            self._boxes[-1, 1, 1] = keeper_y + KEEPER_HALF[1]
        heading = q[2]
        camera = np.array(
            [
                q[0] + CAMERA_AHEAD * math.cos(heading),
                q[1] + CAMERA_AHEAD * math.sin(heading),
                self.camera_height,
            ]
        )
        blobs = np.empty(len(BLOB_FIELDS), np.float32)
        _view(camera, heading, ball, self._boxes, self._slopes, self._focal, self._labels, blobs)
        out = {
            "blobs": blobs,
            "state": state,
            "scored": np.array([scored]),
            "collision": np.array([collision]),
            "terminated": np.array([terminated]),
            "truncated": np.array([truncated]),
            "done": np.array([terminated or truncated]),
        }
        if reward is not None:
            out["reward"] = np.array([reward], np.float32)
        if self._renderer is not None:
            pixels = np.empty((self.height, self.width, 3), np.uint8)
            with self._renderer.current():
                self._renderer.render(self._model, self._data, pixels)
            out["pixels"] = pixels
        return out

    def pack_arrays(self, arrays: dict[str, np.ndarray]) -> TensorDictBase:
        """The tensordict of a step's numpy outputs (:meth:`step_arrays`), on the env's device.

        The tensors share memory with the arrays.
        """
        out = {key: torch.from_numpy(value) for key, value in arrays.items()}
        if self._cpu:
            return TensorDict(out, batch_size=(), device=self.device)
        return TensorDict(out, batch_size=()).to(self.device)

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Free the renderer."""
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        super().close(raise_if_closed=raise_if_closed)


def camera_fov(fovy: float, width: int, height: int) -> tuple[float, float]:
    """The ``(horizontal, vertical)`` field of view in degrees of a ``width x height`` camera.

    MuJoCo's cameras take the vertical one (``fovy``); square pixels give the horizontal one.
    """
    half = math.tan(math.radians(fovy) / 2) * width / height
    return math.degrees(2 * math.atan(half)), float(fovy)


def _judge(
    robot_x: float, robot_y: float, ball_x: float, ball_y: float, ball_in: bool = False
) -> tuple[bool, bool]:
    """Judge the positions: ``(scored, out)``.

    ``scored``: the ball is past the goal line between the posts; ``out``: the ball (when not
    scored, and unless walls keep it in: ``ball_in``) or the robot is off the field.
    """
    scored = ball_x > GOAL_X and abs(ball_y) < GOAL_HALF_WIDTH
    off = abs(ball_x) > FIELD_HALF_LENGTH or abs(ball_y) > FIELD_HALF_WIDTH
    ball_out = not (scored or ball_in) and off
    robot_out = abs(robot_x) > FIELD_HALF_LENGTH or abs(robot_y) > FIELD_HALF_WIDTH
    return scored, ball_out or robot_out


def _check_fraction(name: str, value: float) -> None:
    try:
        ok = 0.0 <= float(value) <= 1.0  # also refuses NaN
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}.")


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi
