"""Goal relabeling for goal-conditioned replay (RIG, HER)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import ReplayBuffer
from torchrl.envs import Transform

from reverie._shim import buffer_state, storage_column
from reverie.modules.vae import VAE
from reverie.transforms.rewards import latent_distance

__all__ = ["GoalRelabel", "RELABEL_SOURCES", "StateGoalSpace"]

RELABEL_SOURCES = ("rollout", "future", "prior", "buffer")


class GoalRelabel(Transform):
    """Relabel each sampled transition's goal, then recompute its latents and reward.

    Each transition's goal comes from one of four sources, drawn with ``fractions``:

    - ``rollout``: the goal the episode was collected with;
    - ``future``: the next-observation image of a later (or the same) step of the same
      trajectory, as in HER;
    - ``prior``: a fresh sample of the VAE prior N(0, I), RIG's imagined goal;
    - ``buffer``: the image of a uniformly random stored transition.

    Latents are always recomputed from the stored uint8 pixels through the live VAE, so none is
    stale after fine-tuning; the reward becomes ``-||z_next - z_goal||``. Append it to a
    ``TensorDictReplayBuffer`` (it reads the ``index`` that buffer writes) and :meth:`attach` the
    buffer.

    Args:
        vae: the live VAE.
        fractions: probabilities of ``rollout, future, prior, buffer``; RIG's reference
            implementation uses 0.1 / 0.4 / 0.5 / 0 (the default).
        metric: ``"euclidean"`` or ``"mahalanobis"`` (with the encoder's variance).
        reward: ``"latent"`` (``-||z' - z_g||``) or ``"pixel_mse"`` (``-mean((x' - x_g)^2)``,
            with prior and rollout goals decoded to images), the paper's pixel ablation.
        max_future: how far ahead (in stored transitions) a future goal is searched.
        pixels_key: the image key (``("next", pixels_key)`` for the next observation).
        latent_key: where observation latents go.
        goal_key: the goal latent key (at the root and under ``next``).
        traj_key: the trajectory id the collector writes.
        generator: a torch generator for reproducible draws.

    Example:
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=64)
        >>> relabel = GoalRelabel(vae)
        >>> rb.append_transform(relabel)
        >>> relabel.attach(rb)
        >>> rb.extend(rollout)
        >>> batch = rb.sample()  # goals relabeled, rewards recomputed
    """

    def __init__(
        self,
        vae: VAE,
        *,
        fractions: Sequence[float] = (0.1, 0.4, 0.5, 0.0),
        metric: str = "euclidean",
        reward: str = "latent",
        max_future: int = 1000,
        pixels_key: NestedKey = "pixels",
        latent_key: NestedKey = "latent",
        goal_key: NestedKey = ("goal", "latent"),
        traj_key: NestedKey = ("collector", "traj_ids"),
        generator: torch.Generator | None = None,
    ):
        fractions = [float(f) for f in fractions]
        if len(fractions) != 4 or min(fractions) < 0 or abs(sum(fractions) - 1.0) > 1e-6:
            raise ValueError(
                f"fractions must be 4 non-negative numbers for {RELABEL_SOURCES} summing to 1, "
                f"got {fractions}."
            )
        if reward not in ("latent", "pixel_mse"):
            raise ValueError(f"reward must be 'latent' or 'pixel_mse', got {reward!r}.")
        super().__init__(in_keys=[pixels_key, ("next", pixels_key)], out_keys=[goal_key])
        self.reward = reward
        self.vae = vae
        self.register_buffer("fractions", torch.tensor(fractions))
        self.metric, self.max_future = metric, int(max_future)
        self.pixels_key, self.latent_key = pixels_key, latent_key
        self.goal_key, self.traj_key = goal_key, traj_key
        self.generator = generator
        self._buffer: ReplayBuffer | None = None

    def attach(self, buffer: ReplayBuffer) -> GoalRelabel:
        """Give the transform the buffer whose storage it draws future and random goals from."""
        self._buffer = buffer
        return self

    def _storage(self):
        if self._buffer is None:
            raise RuntimeError("GoalRelabel needs its buffer: call relabel.attach(buffer).")
        return self._buffer.storage

    def _rand(self, n: int) -> torch.Tensor:
        return torch.rand(n, generator=self.generator)

    def _future_index(self, index: torch.Tensor) -> torch.Tensor:
        storage = self._storage()
        n = len(storage)
        horizon = min(self.max_future, n)
        steps = torch.arange(horizon)
        window = (index.unsqueeze(-1) + steps) % n
        traj = storage_column(self._buffer, self.traj_key)[window]
        same = (traj == traj[:, :1]).long().cumprod(-1)
        # never run past the write cursor into older data of a wrapped buffer
        cursor = buffer_state(self._buffer)["cursor"] % n if n else 0
        ahead = (cursor - index) % n
        ahead = torch.where(ahead == 0, torch.full_like(ahead, n), ahead)
        count = torch.minimum(same.sum(-1), ahead).clamp_min(1)
        offset = (self._rand(len(index)) * count).long()
        return (index + offset) % n

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel the goals of a sampled batch (1-D) and recompute latents and rewards."""
        if tensordict.batch_dims != 1:
            raise ValueError(f"GoalRelabel expects a 1-D batch, got {tensordict.batch_size}.")
        index = tensordict.get("index", None)
        n = tensordict.shape[0]
        source = torch.multinomial(self.fractions, n, replacement=True, generator=self.generator)
        needs_storage = bool((source == 1).any() or (source == 3).any())
        if needs_storage and index is None:
            raise KeyError("GoalRelabel needs 'index' in the batch: use a TensorDictReplayBuffer.")

        z, z_var = self.vae.encode(tensordict.get(self.pixels_key))
        z_next, z_next_var = self.vae.encode(tensordict.get(("next", self.pixels_key)))
        goal = tensordict.get(self.goal_key).clone()
        goal_images = None
        prior = source == 2
        if prior.any():
            goal[prior] = self.vae.sample_prior(int(prior.sum()), generator=self.generator)
        if self.reward == "pixel_mse":
            # goals without an image of their own (prior, rollout) are decoded to one
            goal_images = self.vae.decode(goal)
        for src in (1, 3):
            mask = source == src
            if not mask.any():
                continue
            idx = index.reshape(-1)[mask]
            if src == 1:
                idx = self._future_index(idx)
                pix = self._storage()[idx].get(("next", self.pixels_key))
            else:
                size = len(self._storage())
                idx = (self._rand(int(mask.sum())) * size).long()
                pix = self._storage()[idx].get(self.pixels_key)
            goal[mask] = self.vae.encode(pix)[0]
            if goal_images is not None:
                goal_images[mask] = pix.float() / 255.0

        tensordict.set(self.latent_key, z)
        tensordict.set(("next", self.latent_key), z_next)
        tensordict.set(self.goal_key, goal)
        tensordict.set(("next", self.goal_key), goal)
        if self.reward == "pixel_mse":
            x_next = tensordict.get(("next", self.pixels_key)).float() / 255.0
            reward = -(x_next - goal_images).pow(2).flatten(-3).mean(-1, keepdim=True)
        else:
            var = z_next_var if self.metric == "mahalanobis" else None
            reward = -latent_distance(z_next, goal, var, self.metric)
        tensordict.set(("next", "reward"), reward)
        tensordict.set("relabel_source", source)
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("GoalRelabel is a replay-buffer transform, not an env transform.")


class StateGoalSpace:
    """The true goal space for oracle baselines: ``encode`` is the identity on achieved goals.

    It stands where :class:`GoalRelabel` expects a VAE, so the oracle relabels true states the
    way RIG relabels latents. It has no prior: use fractions with a zero ``prior`` share.

    Args:
        dim: size of the goal vector.
    """

    def __init__(self, dim: int):
        self.latent_dim = dim

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``x`` itself (as float) and a unit variance."""
        x = x.float()
        return x, torch.ones_like(x)

    def sample_prior(self, *shape: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Not defined for true states."""
        raise ValueError("StateGoalSpace has no prior: give GoalRelabel a zero 'prior' fraction.")
