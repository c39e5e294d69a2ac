"""Transforms that write a reward the agent makes for itself."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import Transform

__all__ = [
    "latent_distance",
    "LatentDistanceReward",
    "AIL_REWARDS",
    "discriminator_reward",
    "DiscriminatorReward",
]

METRICS = ("euclidean", "mahalanobis")


def latent_distance(
    z: torch.Tensor, goal: torch.Tensor, var: torch.Tensor | None = None, metric: str = "euclidean"
) -> torch.Tensor:
    """The distance ``||z - goal||`` over the last dimension, kept as a trailing dim of 1.

    Args:
        z: latents (..., d).
        goal: goal latents (..., d).
        var: the encoder's variance of ``z`` (..., d), for ``metric="mahalanobis"``.
        metric: ``"euclidean"`` or ``"mahalanobis"`` (``sqrt(sum((z - goal)^2 / var))``).
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}.")
    diff2 = (z - goal).pow(2)
    if metric == "mahalanobis":
        if var is None:
            raise ValueError("The mahalanobis metric needs the encoder's variance (var_key).")
        diff2 = diff2 / var.clamp_min(1e-6)
    return diff2.sum(-1, keepdim=True).sqrt()


class _NextStateReward(Transform):
    """Base of rewards computed from the next state.

    In an env it writes ``reward_key`` at each step; outside one (a replay sample, an imagined
    rollout) it writes under ``"next"`` when the tensordict has one, else at its root.
    Subclasses define ``_reward(td)``.
    """

    reward_key: NestedKey

    def _reward(self, td: TensorDictBase) -> torch.Tensor:
        raise NotImplementedError

    def transform_reward_spec(self, reward_spec):
        """Keep the env's reward spec; the reward written takes its dtype.

        TorchRL's ``DMControlWrapper`` declares float64 rewards and ours float32; either way
        ``check_env_specs`` holds.
        """
        if self.reward_key in reward_spec.keys(True):
            self._reward_dtype = reward_spec[self.reward_key].dtype
        return reward_spec

    def _env_dtype(self) -> torch.dtype | None:
        dtype = getattr(self, "_reward_dtype", None)
        if dtype is None and self.parent is not None:
            spec = self.parent.full_reward_spec
            if self.reward_key in spec.keys(True):
                dtype = self._reward_dtype = spec[self.reward_key].dtype
        return dtype

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        reward, dtype = self._reward(next_tensordict), self._env_dtype()
        next_tensordict.set(self.reward_key, reward if dtype is None else reward.to(dtype))
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the reward into ``tensordict`` (under ``"next"`` when it has one)."""
        target = tensordict.get("next") if "next" in tensordict.keys() else tensordict
        target.set(self.reward_key, self._reward(target))
        return tensordict


class LatentDistanceReward(_NextStateReward):
    """Replace the env's reward with ``-||z - z_g||``, RIG's latent-distance reward.

    Place it after :class:`~reverie.transforms.latent.VAEEncode` and
    :class:`~reverie.transforms.latent.LatentGoalSampler`. The env's own reward is overwritten.

    Args:
        latent_key: the latent of the next observation.
        goal_key: the goal latent.
        var_key: the encoder variance of the next observation (for ``"mahalanobis"``).
        metric: ``"euclidean"`` or ``"mahalanobis"``.
        reward_key: where the reward goes.

    Example:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from reverie.envs import make_env
        >>> from reverie.modules import VAE
        >>> from reverie.transforms import LatentDistanceReward, LatentGoalSampler, VAEEncode
        >>> vae = VAE(size=48, latent_dim=4)
        >>> env = TransformedEnv(
        ...     make_env("dmc", size=48),
        ...     Compose(VAEEncode(vae), LatentGoalSampler(vae), LatentDistanceReward()),
        ... )
        >>> td = env.rollout(3)
        >>> bool((td["next", "reward"] <= 0).all())
        True
    """

    def __init__(
        self,
        *,
        latent_key: NestedKey = "latent",
        goal_key: NestedKey = ("goal", "latent"),
        var_key: NestedKey | None = None,
        metric: str = "euclidean",
        reward_key: NestedKey = "reward",
    ):
        if metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {metric!r}.")
        if metric == "mahalanobis" and var_key is None:
            raise ValueError("metric='mahalanobis' needs var_key (VAEEncode's var_keys).")
        in_keys = [latent_key, goal_key] + ([var_key] if var_key is not None else [])
        super().__init__(in_keys=in_keys, out_keys=[reward_key])
        self.latent_key, self.goal_key, self.var_key = latent_key, goal_key, var_key
        self.metric, self.reward_key = metric, reward_key

    def _reward(self, td: TensorDictBase) -> torch.Tensor:
        var = td.get(self.var_key) if self.var_key is not None else None
        dist = latent_distance(td.get(self.latent_key), td.get(self.goal_key), var, self.metric)
        return -dist


AIL_REWARDS = ("airl", "gail", "logd")


def discriminator_reward(logit: torch.Tensor, formula: str = "airl") -> torch.Tensor:
    """The imitation reward from a discriminator logit, computed stably from the logit.

    Args:
        logit: ``logit(D)``, where ``D`` is the probability of "expert".
        formula: ``"airl"``: ``ln D - ln(1 - D)`` (= the logit); ``"gail"``: ``-ln(1 - D)``;
            ``"logd"``: ``ln D``.
    """
    if formula == "airl":
        return logit
    if formula == "gail":
        return torch.nn.functional.softplus(logit)
    if formula == "logd":
        return -torch.nn.functional.softplus(-logit)
    raise ValueError(f"formula must be one of {AIL_REWARDS}, got {formula!r}.")


class DiscriminatorReward(_NextStateReward):
    """Write the reward a discriminator gives the reached state, by AIRL's, GAIL's or ln D formula.

    The transform holds the live discriminator, so its rewards follow training. In an env it
    rewards each step's next state; on a tensordict outside an env (an imagined rollout, a
    replay sample) it reads ``("next", key)`` entries when there is a ``"next"``, else the root.

    Args:
        discriminator: a TensorDictModule writing the logit of D (see
            :func:`reverie.modules.discriminator.make_discriminator`).
        formula: ``"airl"`` (default), ``"gail"`` or ``"logd"``.
        logit_key: where the discriminator writes its logit.
        reward_key: where the reward goes.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from reverie.envs import make_env
        >>> from reverie.modules import make_discriminator
        >>> from reverie.transforms import DiscriminatorReward
        >>> disc = make_discriminator(["state"], 22, hidden=32)
        >>> env = TransformedEnv(make_env("crafter", size=32, seed=0), DiscriminatorReward(disc))
        >>> td = env.rollout(3)  # td["next", "reward"] is ln D - ln(1 - D)
        >>> td["next", "reward"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        discriminator,
        *,
        formula: str = "airl",
        logit_key: NestedKey = "discriminator_logit",
        reward_key: NestedKey = "reward",
    ):
        if formula not in AIL_REWARDS:
            raise ValueError(f"formula must be one of {AIL_REWARDS}, got {formula!r}.")
        super().__init__(in_keys=list(discriminator.in_keys), out_keys=[reward_key])
        self.discriminator = discriminator
        self.formula, self.logit_key, self.reward_key = formula, logit_key, reward_key

    @torch.no_grad()
    def _reward(self, td: TensorDictBase) -> torch.Tensor:
        inputs = td.select(*self.discriminator.in_keys).clone(False)
        logit = self.discriminator(inputs).get(self.logit_key)
        return discriminator_reward(logit, self.formula)
