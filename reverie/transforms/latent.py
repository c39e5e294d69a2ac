"""Transforms that put a VAE's latent space into TorchRL envs and buffers (RIG)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from reverie.modules.vae import VAE

__all__ = ["VAEEncode", "LatentGoalSampler"]

GOAL_PIXELS: NestedKey = ("goal", "pixels")
GOAL_LATENT: NestedKey = ("goal", "latent")


def _latent_spec(parent_shape: torch.Size, dim: int, device) -> Unbounded:
    return Unbounded(shape=(*parent_shape, dim), dtype=torch.float32, device=device)


class VAEEncode(Transform):
    """Encode uint8 images to their VAE latent mean (and, when asked, variance).

    The transform holds the live VAE: when training updates it, the next encoded frame shows it,
    with nothing rebuilt. Keys that are absent (a goal image in an env without one) are skipped.
    With ``version_key`` it also writes the VAE's :attr:`~reverie.modules.vae.VAE.version` (int64,
    shape ``(..., 1)``) beside the latents, so a replay buffer can tell which are stale.

    Args:
        vae: the :class:`~reverie.modules.vae.VAE` whose encoder is used.
        in_keys: image keys to encode. Default: ``pixels`` and ``("goal", "pixels")``.
        out_keys: where the means go. Default: ``latent`` and ``("goal", "latent")``.
        var_keys: where the variances go, one per in_key, or None for no variance.
        version_key: where the VAE version that made the latents goes, or None.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from reverie.envs import make_env
        >>> from reverie.modules import VAE
        >>> from reverie.transforms import VAEEncode
        >>> vae = VAE(size=48, latent_dim=4)
        >>> env = TransformedEnv(make_env("dmc", size=48), VAEEncode(vae))
        >>> env.reset()["latent"].shape
        torch.Size([4])
    """

    def __init__(
        self,
        vae: VAE,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        var_keys: Sequence[NestedKey | None] | None = None,
        version_key: NestedKey | None = None,
    ):
        in_keys = list(in_keys) if in_keys is not None else ["pixels", GOAL_PIXELS]
        if out_keys is None:
            defaults = {"pixels": "latent", GOAL_PIXELS: GOAL_LATENT}
            out_keys = [
                defaults.get(k, k[:-1] + ("latent",) if isinstance(k, tuple) else k + "_latent")
                for k in in_keys
            ]
        out_keys = list(out_keys)
        if len(out_keys) != len(in_keys):
            raise ValueError(
                f"VAEEncode needs one out_key per in_key, got {in_keys} -> {out_keys}."
            )
        var_keys = list(var_keys) if var_keys is not None else [None] * len(in_keys)
        if len(var_keys) != len(in_keys):
            raise ValueError(f"VAEEncode needs one var_key (or None) per in_key, got {var_keys}.")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.var_keys = var_keys
        self.version_key = version_key
        self._requested = (in_keys, out_keys, var_keys)
        self.vae = vae

    @torch.no_grad()
    def _encode(self, td: TensorDictBase) -> TensorDictBase:
        for in_key, out_key, var_key in zip(self.in_keys, self.out_keys, self.var_keys):
            pixels = td.get(in_key, None)
            if pixels is None:
                continue
            mean, var = self.vae.encode(pixels)
            td.set(out_key, mean)
            if var_key is not None:
                td.set(var_key, var)
        if self.version_key is not None:
            version = torch.full((*td.batch_size, 1), self.vae.version, dtype=torch.int64)
            td.set(self.version_key, version)
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._encode(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        return self._encode(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Encode the images of ``tensordict`` in place (replay-buffer use)."""
        return self._encode(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Add a float latent entry (and variance) for each encoded image in the spec."""
        dim = self.vae.latent_dim
        # an image the env does not have (a goal image, say) is dropped from the keys
        present = [
            keys for keys in zip(*self._requested) if keys[0] in observation_spec.keys(True, True)
        ]
        if not present:
            raise KeyError(f"VAEEncode: none of {self._requested[0]} is in the observation spec.")
        in_keys, out_keys, var_keys = (list(k) for k in zip(*present))
        self.in_keys, self.out_keys, self.var_keys = in_keys, out_keys, var_keys
        for _, out_key, var_key in present:
            shape = observation_spec.shape
            observation_spec[out_key] = _latent_spec(shape, dim, observation_spec.device)
            if var_key is not None:
                observation_spec[var_key] = _latent_spec(shape, dim, observation_spec.device)
        if self.version_key is not None:
            observation_spec[self.version_key] = Unbounded(
                shape=(*observation_spec.shape, 1),
                dtype=torch.int64,
                device=observation_spec.device,
            )
        return observation_spec


class LatentGoalSampler(Transform):
    """Set the episode's latent goal at reset and carry it through the episode.

    In ``"prior"`` mode (training) the goal is drawn from the VAE prior N(0, I): the imagined
    goal. In ``"image"`` mode (evaluation) it is the encoding of a goal image: the one given with
    :meth:`set_goal_image`, or else the env's own ``("goal", "pixels")`` at reset. In
    ``"replay"`` mode (training) it is the encoding of a frame the agent has seen, drawn by the
    callable given with :meth:`set_goal_pool` (a replay buffer's stored images); while the pool
    is empty the goal comes from the prior. A prior draw of a low-beta VAE can lie far from every
    image's latent; a seen frame's latent cannot.

    Args:
        vae: the live VAE (for its prior and its encoder).
        mode: ``"prior"`` or ``"image"``.
        goal_key: where the goal latent goes.
        goal_pixels_key: where the env puts its goal image, read in ``"image"`` mode.
        generator: a torch generator for reproducible prior goals.

    Example:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from reverie.envs import make_env
        >>> from reverie.modules import VAE
        >>> from reverie.transforms import LatentGoalSampler, VAEEncode
        >>> vae = VAE(size=48, latent_dim=4)
        >>> sampler = LatentGoalSampler(vae)
        >>> env = TransformedEnv(make_env("dmc", size=48), Compose(VAEEncode(vae), sampler))
        >>> td = env.rollout(5)
        >>> (td["goal", "latent"] == td[0]["goal", "latent"]).all()
        tensor(True)
    """

    MODES = ("prior", "image", "replay")

    def __init__(
        self,
        vae: VAE,
        *,
        mode: str = "prior",
        goal_key: NestedKey = GOAL_LATENT,
        goal_pixels_key: NestedKey = GOAL_PIXELS,
        generator: torch.Generator | None = None,
    ):
        super().__init__(in_keys=[], out_keys=[goal_key])
        self.vae = vae
        self.goal_key = goal_key
        self.goal_pixels_key = goal_pixels_key
        self.generator = generator
        self._goal_image: torch.Tensor | None = None
        self._pool: Callable[[int], torch.Tensor | None] | None = None
        self.mode = mode

    @property
    def mode(self) -> str:
        """``"prior"`` (imagined goals), ``"image"`` (goal images) or ``"replay"`` (seen frames)."""
        return self._mode

    @mode.setter
    def mode(self, value: str) -> None:
        if value not in self.MODES:
            raise ValueError(f"LatentGoalSampler mode must be one of {self.MODES}, got {value!r}.")
        self._mode = value

    def set_goal_image(self, pixels: torch.Tensor | None) -> None:
        """Use ``pixels`` (uint8 H x W x 3) as the goal of the next episodes (``"image"`` mode).

        ``None`` falls back to the env's own goal image.
        """
        if pixels is not None:
            size = self.vae.size
            if pixels.dtype != torch.uint8 or tuple(pixels.shape) != (size, size, 3):
                raise ValueError(
                    f"Goal image must be uint8 of shape ({size}, {size}, 3), "
                    f"got {pixels.dtype} {tuple(pixels.shape)}."
                )
            self.mode = "image"
        self._goal_image = pixels

    def set_goal_pool(self, draw: Callable[[int], torch.Tensor | None] | None) -> None:
        """Draw ``"replay"`` goals with ``draw(n)``: ``n`` uint8 images, or ``None`` while empty."""
        self._pool = draw

    @torch.no_grad()
    def _new_goal(self, td_reset: TensorDictBase) -> torch.Tensor:
        batch = td_reset.batch_size
        if self.mode == "replay":
            if self._pool is None:
                raise RuntimeError("'replay' mode needs its pool: call set_goal_pool() first.")
            images = self._pool(max(batch.numel(), 1))
            if images is not None:
                return self.vae.encode(images)[0].reshape(*batch, -1)
        if self.mode in ("prior", "replay"):
            return self.vae.sample_prior(*batch, generator=self.generator)
        pixels = self._goal_image
        if pixels is None:
            pixels = td_reset.get(self.goal_pixels_key, None)
            if pixels is None:
                raise KeyError(
                    f"'image' mode needs a goal image: call set_goal_image() or use an env that "
                    f"writes {self.goal_pixels_key}."
                )
            return self.vae.encode(pixels)[0]
        return self.vae.encode(pixels)[0].expand(*batch, -1).clone()

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        goal = self._new_goal(tensordict_reset)
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        old = tensordict.get(self.goal_key, None) if tensordict is not None else None
        if reset is not None and old is not None and tensordict_reset.batch_dims:
            mask = reset.reshape(*tensordict_reset.batch_size, 1)
            goal = torch.where(mask, goal, old)
        tensordict_reset.set(self.goal_key, goal)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        next_tensordict.set(self.goal_key, tensordict.get(self.goal_key))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write a fresh goal into ``tensordict`` (outside an env)."""
        tensordict.set(self.goal_key, self._new_goal(tensordict))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Add the goal latent to the spec."""
        observation_spec[self.goal_key] = _latent_spec(
            observation_spec.shape, self.vae.latent_dim, observation_spec.device
        )
        return observation_spec
