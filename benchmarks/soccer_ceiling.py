"""The ceiling of a soccer state design: the best memoryless policy on its discrete state.

A tabular learner on a discrete state can at best reach the best policy that maps each state
to one primitive. This benchmark looks for that policy three ways, for a state design given by
the env's and ``DiscretizeState``'s options (``--design``, ``--env``, ``--state``), before any
learning:

- ``dagger``: imitation of the true-state scripted controller of ``soccer_oracle.py`` (DAgger):
  roll out, label every visited discrete state with the controller's action, take the majority
  per state, repeat for ``--rounds`` rounds (round 0 rolls out the controller itself, the
  later ones the current majority policy); the round whose own rollouts scored most is kept.
  ``agreement`` is the share of the controller's labels that equal their state's majority:
  low agreement means the state aliases situations that need opposite moves;
- ``handwritten``: a controller written by hand that reads only the discrete state's bins:
  ``--hand geometric`` (the default, :func:`geometric_table`) rebuilds the scene each state's
  bins describe and asks the true-state controller; ``--hand swing`` (:func:`swing_table`,
  the first measurements' controller) swings round the ball by the alignment;
- ``planning``: value iteration on a transition model estimated from the env at the action
  level (a primitive repeated until the state changes), from LEM-style starts (the mission
  drawn from 0 to 1 per trial, so that goals are seen), played by the hand-written policy with
  ``--epsilon`` random actions; ``--plan-min-visits`` keeps pairs tried fewer times out of
  the maximum. On an aliased state this is the fixed point a value learner with endless
  replay approaches (the certainty-equivalent MDP's best policy), so it also tells whether
  a design is near enough to Markov for Q-learning, not only whether it can express a policy.
  ``--plan-gamma`` sets its discount per primitive; ``--memory turn`` or ``action`` appends
  the primitive that brought the robot into its state (:data:`MEMORIES`) to every method's
  state, as ``reverie.transforms.PreviousAction`` does for a learner; ``--memory goal``
  appends the goal's true bearing while it is out of view (:data:`GOAL_SECTORS`), a
  non-visual check of what carrying the goal's place would be worth, and ``--memory ball``
  the ball's direction of motion as the robot enters its state (:data:`BALL_STILL`);
- ``ceiling``: the best of the three (of those run, ``--methods``), per seed.

Each policy is then played from arbitrary starts (mission 1), ``--trials`` trials per seed on
the same starts, each ending at a goal, off the field or at the env's 500-step limit; the
report counts how they end. The true-state controller plays the same starts (``oracle``).
The designs (:data:`DESIGNS`) are a lens and a ball-goal design of
``reverie.algos.tabular.DESIGNS``: ``grid`` (the paper's 319 states), ``wide`` and
``wide_near`` (the tabular recipes' design, :data:`RECIPE_DESIGN`). Its methods are recorded
under their own names, other designs' under method names of their own (``grid_dagger``, ...),
so that one results file holds several.

Usage::

    nice .venv/bin/python benchmarks/soccer_ceiling.py --design grid --seeds 0 1 2
    nice .venv/bin/python benchmarks/soccer_ceiling.py --design wide_near --env keep_ball_in=true
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import shlex
import sys
import time
from collections import Counter
from pathlib import Path

import mujoco
import numpy as np
import soccer_oracle
import torch
from tensordict import TensorDict

from reverie.algos import tabular
from reverie.algos.tabular import BALL_GOAL, make_soccer_env
from reverie.envs.soccer import (
    BALL_RADIUS,
    CAMERA_AHEAD,
    CAMERA_HEIGHT,
    FIELD_HALF_LENGTH,
    FIELD_HALF_WIDTH,
    GOAL_HEIGHT,
    GOAL_X,
    PRIMITIVES,
    camera_fov,
)
from reverie.pipeline import builders
from reverie.pipeline.config import SoccerEnvConfig, choice
from reverie.transforms.vision import ALIGNMENT, ColorBlobs, DiscretizeState

RESULTS = Path(__file__).parent / "results" / "soccer_ceiling.json"
MACHINE = "2-core x86_64 CPU, no GPU"
EYE = torch.eye(len(PRIMITIVES), dtype=torch.bool)
FORWARD, ARC_RIGHT, SPIN_RIGHT, ARC_LEFT, SPIN_LEFT = 0, 1, 2, 3, 6  # PRIMITIVES indices
GAMMA = 0.9  # per primitive, for planning
CYCLE_TAIL = 40  # primitives at a time-out's end that make a cycle when within two states
METHODS = ("dagger", "handwritten", "planning")
#: The wide lens: 150 degrees across at 128 x 96 pixels (so that the far ball still covers a
#: pixel), the camera 0.25 m up, above the ball's top (it looks down on a ball it pushes).
WIDE_LENS = {"fovy": 140.0, "width": 128, "height": 96, "camera_height": 0.25}
#: State designs: the env's keywords and a ball-goal design of ``tabular.DESIGNS`` (its bins).
DESIGNS: dict[str, dict] = {
    "grid": {"env": {}, "state": "grid"},
    "wide": {"env": WIDE_LENS, "state": "wide"},
    "wide_near": {"env": WIDE_LENS, "state": "wide_near"},
}
#: The tabular recipes' design: its methods go into the results under their plain names.
RECIPE_DESIGN = "wide_near"
#: The hand-written controllers (``--hand``).
HANDS = ("geometric", "swing")
#: Memories of the primitive that brought the robot into its state (``--memory``): the
#: primitive's class, per primitive index, appended to the discrete state. ``turn``: straight
#: (both wheels alike, and the start), turning right (left wheel faster), turning left.
_TURN = [0 if p.left_speed == p.right_speed else 1 if p.left_speed > p.right_speed else 2
         for p in PRIMITIVES]  # fmt: skip
MEMORIES = {
    "none": [0] * len(PRIMITIVES),
    "turn": _TURN,
    "action": [a + 1 for a in range(len(PRIMITIVES))],
}


#: ``--memory goal``, a non-visual check: while the goal is out of view, the goal mouth's true
#: bearing from the robot's heading, in sectors of these edges (degrees, on each side beyond
#: the lens's edge at 75); 0 while the goal is in view. It tells what a state that carried
#: the goal's place out of view (an estimator, no longer the camera state) would be worth.
GOAL_SECTORS = (110.0, 145.0)
GOAL_MEMORY = "goal"
#: ``--memory ball``, a non-visual check: how the ball moves as the robot enters its state,
#: 0 below this speed (m/s), else its direction from the robot's heading in 4 quarters: ahead,
#: to the left, behind, to the right. One camera frame cannot show it; the ball is a free body
#: that rolls on after a push, while the robot is kinematic.
BALL_STILL = 0.1
BALL_MEMORY = "ball"


class Memory:
    """What ``--memory`` appends to the discrete state: a class in ``0 .. kinds - 1``.

    It is set when the discrete state changes (as ``reverie.transforms.PreviousAction`` sets
    its class), so a repeated primitive ends where it would without it. For :data:`MEMORIES`
    the class is the primitive's that brought the robot into its state (0 at the start); for
    ``goal`` the goal's true bearing sector while the goal is out of view (:data:`GOAL_SECTORS`).
    """

    def __init__(self, name: str, states: DiscretizeState, base=None):
        self.name, self.base = name, base
        if name == BALL_MEMORY:
            if base is None:
                raise ValueError("--memory ball reads the ball's velocity: it needs the env.")
            joint = mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_JOINT, "ball")
            self.ball_dof = int(base.model.jnt_dofadr[joint])
            self.kinds = 5
        elif name == GOAL_MEMORY:
            self.lost = np.array(
                [states.decode(i)["goal"][0] == "lost" for i in range(states.num_states)]
            )
            self.kinds = 1 + 2 * (len(GOAL_SECTORS) + 1)
        else:
            self.by_action = np.asarray(MEMORIES[name])
            self.kinds = int(self.by_action.max()) + 1

    def kind(self, plain: int, true: np.ndarray, action: int, start: bool) -> int:
        """The class of discrete state ``plain``, reached by ``action`` (none at ``start``)."""
        if self.name == BALL_MEMORY:
            vx, vy = self.base.data.qvel[self.ball_dof : self.ball_dof + 2]
            if math.hypot(vx, vy) < BALL_STILL:
                return 0
            way = math.degrees(math.atan2(vy, vx) - float(true[2]))
            way = (way + 180.0) % 360.0 - 180.0  # 0: the way the robot faces; positive: left
            return 1 + int(((way + 45.0) % 360.0) // 90.0)  # ahead, left, behind, right
        if self.name != GOAL_MEMORY:
            return 0 if start else int(self.by_action[action])
        if not self.lost[plain]:
            return 0
        x, y, heading = (float(v) for v in true[:3])
        bearing = math.degrees(math.atan2(-y, GOAL_X - x) - heading)
        bearing = (bearing + 180.0) % 360.0 - 180.0  # positive: on the left
        sector = int(np.searchsorted(GOAL_SECTORS, abs(bearing)))
        return 1 + sector + (len(GOAL_SECTORS) + 1) * (bearing < 0)


def design_of(name: str, env_sets: list[str], state_sets: list[str]) -> dict:
    """The named design with ``key=value`` overrides (values are JSON, else strings)."""
    if name not in DESIGNS:
        raise SystemExit(f"--design must be one of {sorted(DESIGNS)}, got {name!r}.")
    env = {**vars(SoccerEnvConfig()), "render": False, **DESIGNS[name]["env"]}
    state = dict(tabular.DESIGNS[DESIGNS[name]["state"]])
    for group, sets in (("env", env_sets), ("state", state_sets)):
        for item in sets:
            key, sep, value = item.partition("=")
            if not sep:
                raise SystemExit(f"--{group} takes key=value, got {item!r}.")
            try:
                parsed = json.loads(value)
            except json.JSONDecodeError:
                parsed = value
            (env if group == "env" else state)[key] = parsed
    env["reward_mode"] = choice(env["reward_mode"])
    if state.get("fov") == "env":
        state["fov"] = camera_fov(env["fovy"], env["width"], env["height"])
    return {"env": env, "state": state}


class Player:
    """Plays trials on the rendering-free soccer env, one primitive per decision.

    It steps the env's and ``DiscretizeState``'s numpy paths (as ``RepeatUntilStateChange``
    does), so that a trial of 500 primitives costs milliseconds. A memoryless deterministic
    policy chooses the same primitive until the state changes, so this is the same play as the
    learners' actions.
    """

    def __init__(self, design: dict, seed: int, mission: float = 1.0):
        env_cfg = {**design["env"], "mission": mission}
        self.env = make_soccer_env(
            env_cfg, (BALL_GOAL,), seed=seed, max_repeats=1, design=design["state"]
        )
        self.base = self.env.base_env
        self.steps = [t for t in self.env.transform if hasattr(t, "step_arrays")]
        self.states: DiscretizeState = self.steps[0]
        self.memory = Memory(design.get("memory", "none"), self.states, self.base)
        self.kinds = self.memory.kinds
        self.action = TensorDict({"action": EYE[0]}, [])
        self.num_states = self.states.num_states * self.kinds

    def trial(self, choose, record=None) -> str:
        """Play one trial; ``choose(state_index, true_state)`` gives the primitive.

        ``record(state_index, true_state)``, when given, sees every decision's inputs.
        Returns how the trial ended: ``goal``, ``robot_out``, ``ball_out`` or ``timeout``.
        """
        td = self.env.reset()
        last = {k: v.numpy() for k, v in td.items()}
        seen, kind, a = -1, 0, 0
        while True:
            s, true = int(last[BALL_GOAL]), last["state"]
            if s != seen:  # the memory: set as the robot comes into s
                kind = self.memory.kind(s, true, a, start=seen < 0)
                seen = s
            s = s * self.kinds + kind
            if record is not None:
                record(s, true)
            a = choose(s, true)
            self.action["action"] = EYE[a]
            arrays = self.base.step_arrays(self.action)
            for t in self.steps:
                t.step_arrays(last, arrays)
            last = arrays
            if arrays["done"].any():
                break
        if arrays["scored"].any():
            return "goal"
        if arrays["truncated"].any():
            return "timeout"
        x, y = arrays["state"][:2]
        off = abs(x) > FIELD_HALF_LENGTH or abs(y) > FIELD_HALF_WIDTH
        return "robot_out" if off else "ball_out"


def oracle(_, true) -> int:
    """The true-state controller's primitive."""
    return soccer_oracle.act(true)


def table_chooser(table: np.ndarray):
    """A memoryless policy: the primitive ``table[state]``."""
    return lambda s, _: int(table[s])


def play(design: dict, choose, *, seed: int, trials: int) -> dict:
    """``trials`` trials from arbitrary starts: success (%) and how they ended.

    ``cycles`` counts the time-outs whose last ``CYCLE_TAIL`` primitives stayed within two
    discrete states: a pair of states whose actions lead to each other (or one that never
    changes).
    """
    player = Player(design, seed)
    ends, cycles = Counter(), 0
    for _ in range(trials):
        seen: list[int] = []
        end = player.trial(choose, lambda s, _, seen=seen: seen.append(s))
        ends[end] += 1
        cycles += end == "timeout" and len(set(seen[-CYCLE_TAIL:])) <= 2
    player.env.close()
    return {"success": 100.0 * ends["goal"] / trials, "ends": dict(ends), "cycles": cycles}


# ------------------------------------------------------------------ DAgger
def dagger(design: dict, *, seed: int, rounds: int, trials: int, default: np.ndarray) -> dict:
    """Imitate the true-state controller on the discrete state (see the module docstring)."""
    player = Player(design, seed=1000 * seed + 1)
    n = player.num_states
    counts = np.zeros((n, len(PRIMITIVES)))

    def label(s, true):
        counts[s, soccer_oracle.act(true)] += 1

    history, best, policy = [], (-1.0, None), None
    for _ in range(rounds + 1):
        choose = oracle if policy is None else table_chooser(policy)
        ends = Counter(player.trial(choose, label) for _ in range(trials))
        if policy is not None:
            success = 100.0 * ends["goal"] / trials
            history.append(success)
            if success > best[0]:
                best = (success, policy)
        seen = counts.sum(1) > 0
        policy = np.where(seen, counts.argmax(1), default)
        agreement = counts.max(1).sum() / counts.sum()
    player.env.close()
    return {
        "table": best[1],
        "round_success": history,
        "agreement": float(agreement),
        "states_visited": int(seen.sum()),
        "labels": int(counts.sum()),
    }


# ------------------------------------------------------------------ hand-written
HAND_GAIN = 3.0  # desired ball bearing per unit of misalignment (chosen on starts of seed 20000)
#: Where the geometric controller places a goal out of view: at this bearing (degrees) beyond
#: the side where it was last seen, this far (m). Set once, by reasoning, not tuned.
HIDDEN_GOAL = (110.0, 2.0)


def _centres(bounds: np.ndarray, spread: float) -> np.ndarray:
    """A value for each bin of ``bounds``: the middle, and ``spread`` beyond the outer ones."""
    b = np.asarray(bounds, dtype=float)
    return np.concatenate([[b[0] - spread], (b[1:] + b[:-1]) / 2, [b[-1] + spread]])


def _middles(bounds, low: float, high: float) -> np.ndarray:
    """The middle of each bin of ``bounds``, the outer bins closed at ``low`` and ``high``."""
    edges = np.concatenate([[low], np.asarray(bounds, float), [high]])
    return (edges[1:] + edges[:-1]) / 2


def camera_act(ball, goal, side: float, camera_height: float) -> int:
    """The true-state controller's primitive for a scene seen by the camera.

    Args:
        ball: ``(bearing, apparent height)`` of the ball in radians, the bearing positive to
            the right (as the image's ``x``).
        goal: the same for the goal, or ``None`` out of view.
        side: +1 or -1, the side of the ball (right, left) where the goal was last seen; a
            goal out of view is placed at :data:`HIDDEN_GOAL` on that side.
        camera_height: the camera's height (m), for the goal's distance from its height.

    The distances follow from the apparent heights (the ball's diameter, the goal's height
    seen from ``camera_height``); with the robot's pose relative to the ball and the goal's
    mouth rebuilt from them, the scripted controller of ``soccer_oracle.py`` chooses, which
    depends only on those relative positions.
    """
    bearing, height = ball
    r = BALL_RADIUS / math.tan(max(height, 1e-3) / 2)
    ball_at = np.array([r * math.cos(bearing), -r * math.sin(bearing)])  # x ahead, y left
    if goal is not None:
        # the goal spans camera_height below the lens to GOAL_HEIGHT - camera_height above:
        # tan(apparent height) = GOAL_HEIGHT r / (r^2 - h (GOAL_HEIGHT - h)), solved for r
        t = math.tan(min(max(goal[1], 1e-3), math.pi / 2 - 1e-3))
        h = camera_height * (GOAL_HEIGHT - camera_height)
        r = (GOAL_HEIGHT + math.sqrt(GOAL_HEIGHT**2 + 4 * t * t * h)) / (2 * t)
        goal_bearing = goal[0]
    else:
        goal_bearing, r = side * math.radians(HIDDEN_GOAL[0]), HIDDEN_GOAL[1]
    mouth = np.array([math.cos(goal_bearing), -math.sin(goal_bearing)]) * (
        r + soccer_oracle.AIM[0] - GOAL_X
    )
    shift = soccer_oracle.AIM - mouth  # the controller aims at AIM: move the scene onto it
    robot, ball_at = np.array([-CAMERA_AHEAD, 0.0]) + shift, ball_at + shift
    return soccer_oracle.act(np.array([*robot, 0.0, *ball_at]))


def geometric_table(states: DiscretizeState, env: dict) -> np.ndarray:
    """A controller on the discrete state's bins only: the scene of each state, then push.

    Each state's primitive is the true-state controller's for the scene that its bins' middles
    describe (:func:`camera_act`). Bearings and apparent heights are taken at the middle of
    their bins in degrees (the outer bearing bins closed at the lens's edge, the outer heights
    at 0.6 times the lowest boundary and 1.5 times the highest); with the alignment in view,
    the goal's bearing is the ball's plus the alignment's middle, else its own bin's. The ball
    out of view: turn on the spot towards where it was last seen.
    """
    fov_x, fov_y = camera_fov(env.get("fovy", 45.0), env["width"], env["height"])
    half_x, half_y = math.tan(math.radians(fov_x) / 2), math.tan(math.radians(fov_y) / 2)

    def bearings(name):  # image x -> degrees
        b = np.degrees(np.arctan(states.bounds("position", name) * half_x))
        return _middles(b, -fov_x / 2, fov_x / 2)

    def heights(name):  # height fraction -> degrees
        b = np.degrees(2 * np.arctan(states.bounds("size", name) * half_y))
        return _middles(b, 0.6 * b[0], 1.5 * b[-1])

    ball_at, ball_size = bearings("ball"), heights("ball")
    goal_at, goal_size = bearings("goal"), heights("goal")
    aligned = states.bounds("alignment").astype(float)
    if states.fov is None:  # half the difference of x, as degrees about the centre
        aligned = np.degrees(np.arctan(2 * aligned * half_x))
    aligned = _middles(aligned, 1.5 * aligned[0], 1.5 * aligned[-1])
    camera_height = env.get("camera_height", CAMERA_HEIGHT)

    def act(names: dict, bins: dict) -> int:
        ball = ball_at[bins["ball"][0]]
        goal, side = None, 1.0
        if bins["goal"] is not None:
            bearing = goal_at[bins["goal"][0]]
            if ALIGNMENT in states.objects and bins[ALIGNMENT] is not None:
                bearing = ball + aligned[bins[ALIGNMENT][0]]
            goal = (math.radians(bearing), math.radians(goal_size[bins["goal"][1]]))
        elif ALIGNMENT in states.objects and bins[ALIGNMENT] is None:
            side = 1.0 if names[ALIGNMENT][-1] == "right" else -1.0
        seen = (math.radians(ball), math.radians(ball_size[bins["ball"][1]]))
        return camera_act(seen, goal, side, camera_height)

    return _policy_table(states, act)


def _policy_table(states: DiscretizeState, act) -> np.ndarray:
    """One primitive per state of ``states``.

    Where the ball is in view, ``act(names, bins)`` chooses it; elsewhere the robot turns on the
    spot towards the side where the ball was last seen.
    """
    table = np.zeros(states.num_states, np.int64)
    for s in range(states.num_states):
        names, bins = states.decode(s), states.digits(s)
        if bins["ball"] is None:
            table[s] = SPIN_LEFT if names["ball"][-1] == "left" else SPIN_RIGHT
        else:
            table[s] = act(names, bins)
    return table


def swing_table(states: DiscretizeState, gain: float = HAND_GAIN) -> np.ndarray:
    """A controller on the discrete state's bins only: swing round the ball onto the line, push.

    - ball out of view: turn on the spot towards the side where it was last seen;
    - ball in view: the misalignment is the goal's bearing minus the ball's (the alignment's
      bin, or the difference of the two objects' position bins without one); the robot wants
      the ball at ``gain`` times it in the image, up to just past the outer ball bin, so that
      driving on carries it round the ball towards the ball-goal line (goal right of the ball:
      pass the ball on its left). With the goal out of view, the side where the alignment was
      last seen sets the way round, at full offset. It drives straight when the ball is within
      half a bin of where it is wanted, turns on the spot when more than three bins off, and
      turns while driving in between. Aligned and centred, it pushes.
    """
    ball_x = states.bounds("position", "ball")
    ball_at = _centres(ball_x, 0.25)  # image x
    goal_at = _centres(states.bounds("position", "goal"), 0.25)
    aligned = states.bounds("alignment")
    aligned_at = _centres(aligned, float(aligned[-1]) * 0.5)
    reach = float(ball_x[-1]) + 0.2
    if states.fov is not None:  # the alignment's degrees as image x
        half = math.tan(math.radians(states.fov[0]) / 2)
        aligned_at = np.tan(np.radians(np.clip(aligned_at, -89.0, 89.0))) / half
    width = float(ball_x[1] - ball_x[0]) if len(ball_x) > 1 else 0.3

    def act(names: dict, bins: dict) -> int:
        ball = ball_at[bins["ball"][0]]
        if ALIGNMENT in states.objects:
            if bins[ALIGNMENT] is not None:
                offset = aligned_at[bins[ALIGNMENT][0]]
            else:
                offset = (1.0 if names[ALIGNMENT][-1] == "right" else -1.0) * reach
        elif bins["goal"] is not None:
            offset = goal_at[bins["goal"][0]] - ball
        else:
            offset = 0.0
        error = ball - float(np.clip(gain * offset, -reach, reach))
        if abs(error) <= width / 2:
            return FORWARD
        if abs(error) > 3 * width:
            return SPIN_RIGHT if error > 0 else SPIN_LEFT
        return ARC_RIGHT if error > 0 else ARC_LEFT

    return _policy_table(states, act)


# ------------------------------------------------------------------ pixels against geometry
def agreement(design: dict, *, steps: int, seed: int) -> dict:
    """The share of steps whose state from pixels (``ColorBlobs``) equals the rendering-free one.

    One rendering env gives both: its geometric ``blobs`` and ``ColorBlobs`` on its pixels,
    each through the design's ``DiscretizeState``, under uniformly random primitives, from
    mission-0.5 starts (ball and goal often in view), 200-step trials.
    """
    env_cfg = {**design["env"], "render": True, "mission": 0.5, "time_limit": 200}
    env = builders.make_env(
        env_cfg,
        seed=seed,
        transforms=[
            ColorBlobs(out_keys=["pixel_blobs"]),
            DiscretizeState(**design["state"]),
            DiscretizeState(in_keys=["pixel_blobs"], out_keys=["pixel_state"], **design["state"]),
        ],
    )
    rng = np.random.default_rng(seed)
    td, same = env.reset(), 0
    for _ in range(steps):
        td["action"] = EYE[int(rng.integers(len(PRIMITIVES)))]
        out, td = env.step_and_maybe_reset(td)
        same += int(out["next", BALL_GOAL] == out["next", "pixel_state"])
    env.close()
    return {"steps": steps, "agreement": same / steps}


# ------------------------------------------------------------------ planning
def planning(
    design: dict,
    behaviour: np.ndarray,
    *,
    seed: int,
    actions: int,
    epsilon: float,
    min_visits: int = 1,
    gamma: float = GAMMA,
) -> dict:
    """Value iteration on a model estimated from LEM-style starts (see the module docstring).

    The model is at the action level: a primitive repeated until the state changes
    (``RepeatUntilStateChange``), its reward 1 on a goal, discounted by ``GAMMA`` per
    primitive; a trial's end is absorbing. A pair tried fewer than ``min_visits`` times is no
    candidate for the maximum where its state has a pair tried that often: one lucky outcome
    of a random action otherwise wins the maximum over an aliased state's estimates.
    """
    env = make_soccer_env(
        design["env"], (BALL_GOAL,), seed=2000 * seed + 7, max_repeats=30, design=design["state"]
    )
    memory = Memory(design.get("memory", "none"), env.transform[0], env.base_env)
    kinds = memory.kinds
    n, k = env.transform[0].num_states * kinds, len(PRIMITIVES)
    rng = np.random.default_rng(seed)
    visits = np.zeros((n, k))
    reward = np.zeros((n, k))
    moves: dict[tuple[int, int], Counter] = {}
    discount: dict[tuple[int, int, int], list[float]] = {}
    missions = np.linspace(0.0, 1.0, 11)
    taken = 0
    while taken < actions:
        env.base_env.set_mission(float(rng.choice(missions)))
        td = env.reset()
        kind = memory.kind(int(td[BALL_GOAL]), td["state"].numpy(), 0, start=True)
        while taken < actions:
            s = int(td[BALL_GOAL]) * kinds + kind
            a = int(rng.integers(k)) if rng.random() < epsilon else int(behaviour[s])
            td["action"] = EYE[a]
            nxt = env.step(td)["next"]
            taken += 1
            kind = memory.kind(int(nxt[BALL_GOAL]), nxt["state"].numpy(), a, start=False)
            s2, end = int(nxt[BALL_GOAL]) * kinds + kind, bool(nxt["terminated"].any())
            visits[s, a] += 1
            reward[s, a] += float(nxt["scored"].any())
            key = -1 if end else s2  # -1: the absorbing end
            moves.setdefault((s, a), Counter())[key] += 1
            discount.setdefault((s, a, key), []).append(gamma ** int(nxt["repeats"]))
            if bool(nxt["done"].any()):
                break
            td = nxt
    env.close()
    # P[s, a, s'] * gamma^repeats, as sparse rows: (pair, next state, weight)
    pair_of = {sa: i for i, sa in enumerate(moves)}
    entries = [
        (pair_of[sa], s2, c / visits[sa] * float(np.mean(discount[(*sa, s2)])))
        for sa, to in moves.items()
        for s2, c in to.items()
        if s2 >= 0
    ]
    rows_at, next_at, weight = (np.array(v) for v in zip(*entries))
    pair_s = np.array([sa[0] for sa in moves])
    pair_a = np.array([sa[1] for sa in moves])
    mean_reward = reward / np.maximum(visits, 1)
    # a state's candidates: its pairs tried min_visits times, or all its pairs if none was
    trusted = visits >= min_visits
    trusted |= ~trusted.any(1, keepdims=True)
    keep = trusted[pair_s, pair_a]
    value = np.zeros(n)
    q = np.full((n, k), -np.inf)
    sweeps = 0
    while sweeps < 20000:
        sweeps += 1
        backup = np.bincount(rows_at, weights=weight * value[next_at], minlength=len(moves))
        q[pair_s[keep], pair_a[keep]] = (mean_reward[pair_s, pair_a] + backup)[keep]
        new = np.where(np.isfinite(q).any(1), q.max(1), 0.0)
        # converged where no value moves by more than a millionth of itself (far states'
        # values are tiny at a discount per primitive, so an absolute tolerance stops early)
        if np.all(np.abs(new - value) <= 1e-6 * np.abs(new) + 1e-30):
            value = new
            break
        value = new
    known = np.isfinite(q).any(1)
    table = np.where(known, q.argmax(1), behaviour)
    return {
        "table": table,
        "actions": actions,
        "goals_seen": int(reward.sum()),
        "pairs": len(moves),
        "states_known": int(known.sum()),
        "min_visits": min_visits,
        "gamma": gamma,
        "sweeps": sweeps,
    }


def main() -> None:
    """Measure the ceiling of a design for each seed and write (merge into) the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--design", default="grid", help=f"one of {sorted(DESIGNS)}")
    parser.add_argument("--name", help="method-name prefix in the results (default: design)")
    parser.add_argument("--env", nargs="*", default=[], help="env key=value overrides")
    parser.add_argument("--state", nargs="*", default=[], help="DiscretizeState key=value")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--trials", type=int, default=200, help="evaluation trials per seed")
    parser.add_argument("--rounds", type=int, default=6, help="DAgger rounds after round 0")
    parser.add_argument("--dagger-trials", type=int, default=200, help="rollouts per round")
    parser.add_argument("--plan-actions", type=int, default=30000, help="model's actions")
    parser.add_argument("--epsilon", type=float, default=0.5, help="random share, planning")
    parser.add_argument(
        "--plan-min-visits", type=int, default=1, help="tries a pair needs to be planned on"
    )
    parser.add_argument(
        "--methods", nargs="+", choices=METHODS, default=list(METHODS), help="searches to run"
    )
    parser.add_argument("--hand", choices=HANDS, default="geometric", help="hand-written")
    parser.add_argument("--agreement", type=int, default=0, help="pixel-path steps (0: none)")
    parser.add_argument(
        "--plan-gamma", type=float, default=GAMMA, help="planning's discount per primitive"
    )
    parser.add_argument(
        "--memory", choices=sorted((*MEMORIES, GOAL_MEMORY, BALL_MEMORY)), default="none",
        help="appended to the state: the last primitive's class, or the goal's true bearing",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    design = {**design_of(args.design, args.env, args.state), "memory": args.memory}
    prefix = args.name or args.design
    t0 = time.perf_counter()
    per_seed = []
    for seed in args.seeds:
        t = time.perf_counter()
        eval_seed = 10_000 + seed
        player = Player(design, 0)
        states = player.states
        if args.hand == "geometric":
            hand = geometric_table(states, design["env"])
        else:
            hand = swing_table(states)
        hand = np.repeat(hand, player.kinds)  # the same primitive whatever the memory
        found = {"handwritten": {"table": hand}}
        if "dagger" in args.methods:
            found["dagger"] = dagger(
                design, seed=seed, rounds=args.rounds, trials=args.dagger_trials, default=hand
            )
        if "planning" in args.methods:
            found["planning"] = planning(
                design,
                hand,
                seed=seed,
                actions=args.plan_actions,
                epsilon=args.epsilon,
                min_visits=args.plan_min_visits,
                gamma=args.plan_gamma,
            )
        found = {m: found[m] for m in args.methods}
        row = {"seed": seed, "states": player.num_states}
        row["oracle"] = play(design, oracle, seed=eval_seed, trials=args.trials)
        for method, info in found.items():
            table = info.pop("table")
            row[method] = {**info, **play(design, table_chooser(table), seed=eval_seed,
                                          trials=args.trials)}  # fmt: skip
        best = max(args.methods, key=lambda m: row[m]["success"])
        row["ceiling"] = {"success": row[best]["success"], "by": best}
        row["seconds"] = time.perf_counter() - t
        per_seed.append(row)
        print(
            f"{prefix} seed {seed}: "
            + ", ".join(f"{m} {row[m]['success']:.1f}%" for m in ("oracle", *found, "ceiling"))
            + f"; agreement {row.get('dagger', {}).get('agreement', float('nan')):.2f}"
            + f" ({row['seconds']:.0f} s)",
            flush=True,
        )
    names = {m: m if prefix == RECIPE_DESIGN else f"{prefix}_{m}" for m in
             (*args.methods, "ceiling", "oracle")}  # fmt: skip
    out = json.loads(args.out.read_text()) if args.out.exists() else {}
    out.update(
        command=" ".join(["python", *map(shlex.quote, sys.argv)]),
        date=time.strftime("%Y-%m-%d"),
        machine=f"{MACHINE} ({platform.machine()})",
    )
    if args.agreement:
        out.setdefault("agreement", {})[prefix] = agreement(design, steps=args.agreement, seed=0)
        print(f"{prefix}: pixels agree with the geometry on {out['agreement'][prefix]}")
    out.setdefault("budget", {})[prefix] = {
        "command": out["command"],
        "seeds": args.seeds,
        "trials_per_seed": args.trials,
        "dagger_rounds": args.rounds,
        "dagger_trials_per_round": args.dagger_trials,
        "planning_actions": args.plan_actions,
        "planning_epsilon": args.epsilon,
        "planning_min_visits": args.plan_min_visits,
        "planning_gamma": args.plan_gamma,
        "memory": args.memory,
        "methods": args.methods,
        "hand": args.hand,
        "seconds": time.perf_counter() - t0,
    }
    summary = out.setdefault("summary", {})
    for m, name in names.items():
        summary[name] = {"success": [r[m]["success"] for r in per_seed]}
        if m == "dagger":
            summary[name]["agreement"] = [r[m]["agreement"] for r in per_seed]
    design_json = {k: v for k, v in design.items()}
    out.setdefault("designs", {})[prefix] = json.loads(json.dumps(design_json, default=list))
    out.setdefault("runs", {})[prefix] = per_seed
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2, default=float))


if __name__ == "__main__":
    main()
