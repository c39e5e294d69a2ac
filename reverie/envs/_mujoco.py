"""Shared pieces of Reverie's MuJoCo pixel envs: a fast renderer and a lean batched ``EnvBase``.

:class:`FastRenderer` renders a MuJoCo camera into numpy with a persistent OpenGL context, scene
and MuJoCo render context that it owns. It gives the same image as dm_control's
``physics.render`` with the same model settings, without its per-call cost (a new camera and
scene for every image), and leaves dm_control's own contexts as it found them.

:class:`PixelEnv` holds what :class:`~reverie.envs.dmc.DMCEnv` and
:class:`~reverie.envs.jaco.JacoEnv` share: the specs, the loop over ``num_envs`` physics
instances, frame skip, and partial resets through ``"_reset"``.
"""

from __future__ import annotations

import contextlib
import importlib
import os

import mujoco
import numpy as np
import torch
from mujoco.rendering.classic import gl_context
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["FastRenderer", "PixelEnv", "camera_id", "set_fast_render"]


def set_fast_render(model: mujoco.MjModel) -> None:
    """Turn off shadows and multisampling on ``model``, which renders 4-8x faster.

    The settings are read when a render context is made, so call this before building one.

    Args:
        model: the compiled model (``physics.model.ptr`` for a dm_control physics).
    """
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0


def camera_id(model: mujoco.MjModel, camera: int | str) -> int:
    """Return the index of ``camera`` in ``model``, checking that it exists.

    Args:
        model: the compiled model.
        camera: a camera index (``-1`` is the free camera) or a camera name.

    Raises:
        ValueError: when the camera is not in the model; the message lists the model's cameras.
    """
    if isinstance(camera, str):
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    else:
        cam = int(camera)
    if not -1 <= cam < model.ncam or (isinstance(camera, str) and cam == -1):
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        raise ValueError(
            f"Unknown camera {camera!r}. The model has cameras -1 (free) and "
            f"{list(range(model.ncam))} named {names}."
        )
    return cam


_GL_BACKENDS = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}


def _gl_context_class() -> type:
    """The OpenGL context class that ``MUJOCO_GL`` names, read now rather than at import.

    TorchRL imports mujoco, which fixes its own choice of backend on import; when torchrl is
    imported before reverie has set ``MUJOCO_GL=egl``, that choice is GLFW, which fails on a
    headless machine.
    """
    backend = os.environ.get("MUJOCO_GL", "").lower().strip()
    if backend in _GL_BACKENDS:
        return importlib.import_module(_GL_BACKENDS[backend]).GLContext
    return gl_context.GLContext


class FastRenderer:
    """Renders one camera of a MuJoCo model into uint8 (H, W, 3) numpy images.

    It owns its OpenGL context (the backend chosen by ``MUJOCO_GL``), so it renders on the
    calling thread. One renderer can draw any physics instance built from the same model file:
    :meth:`render` takes the model and data to draw, and the render context only holds the
    model's meshes and textures, which are the same for every instance.

    Args:
        model: the compiled model; with ``fast=True`` its shadows and multisampling are turned off.
        height: image height in pixels.
        width: image width in pixels.
        camera: camera index or name (``-1`` is the free camera).
        fast: turn off shadows and multisampling (see :func:`set_fast_render`).

    Example:
        >>> from dm_control import suite
        >>> env = suite.load("reacher", "easy")
        >>> renderer = FastRenderer(env.physics.model.ptr, 64, 64, camera=0)
        >>> image = np.empty((64, 64, 3), np.uint8)
        >>> with renderer.current():
        ...     renderer.render(env.physics.model.ptr, env.physics.data.ptr, image)
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        height: int,
        width: int,
        camera: int | str = 0,
        fast: bool = True,
    ) -> None:
        self._gl = None
        self._con = None
        if fast:
            set_fast_render(model)
        # Grow the offscreen buffer rather than refuse sizes the XML did not plan for.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.height, self.width = height, width
        # mujoco.Renderer's default; a scene that fills up drops geoms silently.
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._option = mujoco.MjvOption()
        # dm_control's default, so that images match physics.render.
        self._option.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = False
        self._camera = mujoco.MjvCamera()
        cam = camera_id(model, camera)
        self._camera.fixedcamid = cam
        if cam == -1:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            mujoco.mjv_defaultFreeCamera(model, self._camera)
        else:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._buffer = np.empty((height, width, 3), np.uint8)
        self._gl = _gl_context_class()(width, height)
        with self._gl.as_current():
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)

    def current(self) -> contextlib.AbstractContextManager:
        """Make this renderer's OpenGL context current for a series of :meth:`render` calls.

        On exit the context that was current before is current again. dm_control keeps track of
        which of its own contexts it made current on each thread and skips making one current
        when it believes it still is; a context left current behind its back would make it
        render into, and free objects of, this renderer's context.
        """
        return self._gl.as_current()

    def render(self, model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray) -> None:
        """Render the camera view of ``data`` into ``out`` (uint8, (H, W, 3), top row first).

        Call it inside :meth:`current`.

        Args:
            model: the model of the instance to draw (same file as the renderer's model).
            data: the instance's data.
            out: where to write the image.
        """
        mujoco.mjv_updateScene(
            model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL.value,
            self._scene,
        )
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._buffer, None, self._rect, self._con)
        # OpenGL's first row is the bottom of the image.
        out[...] = self._buffer[::-1]

    def close(self) -> None:
        """Free the render context and the OpenGL context. Safe to call twice."""
        if self._con is not None and self._gl is not None:
            try:
                with self._gl.as_current():
                    self._con.free()
            except Exception:  # the display may already be gone at interpreter exit
                pass
        self._con = None
        if self._gl is not None:
            try:
                self._gl.free()
            except Exception:
                pass
        self._gl = None

    def __del__(self) -> None:
        self.close()


class _Last:
    __slots__ = ("pixels", "state")

    def __init__(self) -> None:
        self.pixels: np.ndarray | None = None
        self.state: np.ndarray | None = None


class PixelEnv(EnvBase):
    """A lean TorchRL env over ``num_envs`` MuJoCo instances, with pixels and true state.

    Subclasses build their instances and then call :meth:`_build`. They provide four per-instance
    hooks: ``_reset_instance(i)``, ``_step_instance(i, action) -> (reward, terminated,
    truncated)`` (one step of the underlying env), ``_state_instance(i, out)`` (write the float
    state into ``out``) and ``_physics_instance(i) -> (MjModel, MjData)`` (what to render).
    Everything a step returns is built straight from numpy, and the specs are never touched
    after construction.

    Args:
        num_envs: ``None`` for an unbatched env, ``N`` for batch size ``[N]``.
        frame_skip: how many underlying steps each action is repeated for; rewards are summed,
            and the image is rendered once, after the last of them.
        device: where the output tensors live.
    """

    # Frame skip is done in _step, so TorchRL must not add a FrameSkipTransform.
    _has_frame_skip = True

    def __init__(self, *, num_envs: int | None, frame_skip: int, device: str | torch.device):
        if num_envs is not None and num_envs < 1:
            raise ValueError(f"num_envs must be None or >= 1, got {num_envs}.")
        if frame_skip < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip}.")
        super().__init__(device=device, batch_size=() if num_envs is None else (num_envs,))
        self.num_envs = num_envs
        self.frame_skip = frame_skip
        self._n = 1 if num_envs is None else num_envs
        self._renderer: FastRenderer | None = None
        # The last observation of every instance, kept for partial resets and steps. A plain
        # object, because setting an attribute on an nn.Module at every step is slow.
        self._last = _Last()
        self._cpu = self.device is None or self.device.type == "cpu"

    def _build(
        self,
        *,
        height: int,
        width: int,
        state_dim: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        renderer: FastRenderer,
        goal_sampler=None,
    ) -> None:
        """Set the specs and the renderer; called by subclasses once their instances exist.

        ``goal_sampler`` (a :class:`reverie.envs.goals.GoalSampler`, or None) adds the goal
        entries to the specs and to every output; subclasses still call its ``reset``.
        """
        batch = self.batch_size
        self._renderer = renderer
        self._shape = (self._n, height, width, 3)
        self._state_dim = state_dim
        low = torch.as_tensor(np.asarray(action_low, np.float32))
        high = torch.as_tensor(np.asarray(action_high, np.float32))
        self.observation_spec = Composite(
            pixels=Bounded(0, 255, shape=(*batch, height, width, 3), dtype=torch.uint8),
            state=Unbounded(shape=(*batch, state_dim), dtype=torch.float32),
            shape=batch,
        )
        self.action_spec = Bounded(
            low.expand(*batch, *low.shape).clone(),
            high.expand(*batch, *high.shape).clone(),
            shape=(*batch, *low.shape),
            dtype=torch.float32,
        )
        self.reward_spec = Unbounded(shape=(*batch, 1), dtype=torch.float32)
        flag = Categorical(2, shape=(*batch, 1), dtype=torch.bool)
        self.full_done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=batch
        )
        #: The goals of every instance (a ``GoalSampler``), or ``None`` without ``goals``.
        self.goal_sampler = goal_sampler
        if goal_sampler is not None:
            self.observation_spec = self.observation_spec.clone().update(goal_sampler.specs(batch))
        self.is_closed = False

    # --- per-instance hooks, implemented by subclasses -------------------------------------
    def _reset_instance(self, i: int) -> None:
        raise NotImplementedError

    def _step_instance(self, i: int, action: np.ndarray) -> tuple[float, bool, bool]:
        raise NotImplementedError

    def _state_instance(self, i: int, out: np.ndarray) -> None:
        raise NotImplementedError

    def _physics_instance(self, i: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
        raise NotImplementedError

    # --- EnvBase ---------------------------------------------------------------------------
    def _mask(self, tensordict: TensorDictBase | None, key: str) -> np.ndarray | None:
        if tensordict is None:
            return None
        mask = tensordict.get(key, None)
        if mask is None:
            return None
        mask = mask.reshape(-1).cpu().numpy()
        return None if mask.all() else mask

    def _check_open(self) -> FastRenderer:
        if self._renderer is None:
            name = type(self).__name__
            raise RuntimeError(f"{name} is closed (a collector's shutdown closes its env).")
        return self._renderer

    def _render(self, i: int, pixels: np.ndarray) -> None:
        model, data = self._physics_instance(i)
        self._renderer.render(model, data, pixels[i])

    def _update_goal(self, i: int) -> None:
        if self.goal_sampler is not None:
            self.goal_sampler.update(i, *self._physics_instance(i))

    def _output(self, pixels, state, extra: dict[str, np.ndarray]) -> TensorDictBase:
        if self.goal_sampler is not None:
            extra = {**extra, **self.goal_sampler.entries()}
        batched = self.num_envs is not None
        source = {
            "pixels": torch.from_numpy(pixels if batched else pixels[0]),
            "state": torch.from_numpy(state if batched else state[0]),
        }
        for key, value in extra.items():
            source[key] = torch.from_numpy(value if batched else value[0])
        if not self._cpu:
            source = {k: v.to(self.device) for k, v in source.items()}
        return TensorDict(source, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        last = self._last
        mask = None if last.pixels is None else self._mask(tensordict, "_reset")
        if mask is None:
            pixels = np.empty(self._shape, np.uint8)
            state = np.empty((self._n, self._state_dim), np.float32)
        else:
            # Instances that are not reset keep their current observation.
            pixels, state = last.pixels.copy(), last.state.copy()
        with self._check_open().current():
            for i in range(self._n):
                if mask is not None and not mask[i]:
                    continue
                self._reset_instance(i)
                self._state_instance(i, state[i])
                self._update_goal(i)
                self._render(i, pixels)
        last.pixels, last.state = pixels, state
        flags = np.zeros((self._n, 1), bool)
        return self._output(
            pixels, state, {"done": flags, "terminated": flags.copy(), "truncated": flags.copy()}
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        action = action.detach().cpu().numpy().reshape(self._n, -1)
        mask = self._mask(tensordict, "_step")
        n = self._n
        pixels = np.empty(self._shape, np.uint8)
        state = np.empty((n, self._state_dim), np.float32)
        reward = np.zeros((n, 1), np.float32)
        terminated = np.zeros((n, 1), bool)
        truncated = np.zeros((n, 1), bool)
        last = self._last
        with self._check_open().current():
            for i in range(n):
                if mask is not None and not mask[i]:
                    pixels[i], state[i] = last.pixels[i], last.state[i]
                    continue
                total = 0.0
                for _ in range(self.frame_skip):
                    r, term, trunc = self._step_instance(i, action[i])
                    total += r
                    if term or trunc:
                        break
                reward[i, 0] = total
                terminated[i, 0] = term
                truncated[i, 0] = trunc
                self._state_instance(i, state[i])
                self._update_goal(i)
                self._render(i, pixels)
        last.pixels, last.state = pixels, state
        return self._output(
            pixels,
            state,
            {
                "reward": reward,
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Free the renderer; subclasses also close their instances."""
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        super().close(raise_if_closed=raise_if_closed)
