"""Goal relabeling for goal-conditioned replay (RIG, HER)."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from enum import IntEnum

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import ReplayBuffer
from torchrl.envs import Transform

from reverie._shim import buffer_state, storage_column
from reverie.modules.vae import VAE
from reverie.transforms.rewards import latent_distance

__all__ = ["GoalRelabel", "RELABEL_SOURCES", "RelabelSource", "StateGoalSpace"]


class RelabelSource(IntEnum):
    """Where a relabelled goal comes from: the values :class:`GoalRelabel` writes.

    ``fractions`` are given in this order, and ``relabel_source`` holds these values.
    """

    rollout = 0  # the goal the episode was collected with
    future = 1  # a later next observation of the same trajectory (HER)
    prior = 2  # a sample of the VAE prior (RIG's imagined goal)
    buffer = 3  # a uniformly random stored transition


#: the sources' names, in the order of ``fractions``
RELABEL_SOURCES = tuple(source.name for source in RelabelSource)


def _under(prefix: tuple[str, ...], key: NestedKey) -> NestedKey:
    if not prefix:
        return key
    return (*prefix, *key) if isinstance(key, tuple) else (*prefix, key)


class GoalRelabel(Transform):
    """Relabel each sampled transition's goal, then recompute its latents and reward.

    Each transition's goal comes from one of four sources, drawn with ``fractions``:

    - ``rollout``: the goal the episode was collected with;
    - ``future``: the next-observation image of a later (or the same) step of the same
      trajectory, as in HER;
    - ``prior``: a fresh sample of the VAE prior N(0, I), RIG's imagined goal;
    - ``buffer``: the image of a uniformly random stored transition.

    No stale latent reaches the reward or the loss. Without ``cache`` every latent is recomputed
    from the stored uint8 pixels through the live VAE at each sample. With ``cache`` the latents
    stored beside the pixels (``VAEEncode(..., version_key=...)`` writes them at collection) are
    used as they are when their version is the VAE's current
    :attr:`~reverie.modules.vae.VAE.version`; stale rows are re-encoded when sampled and written
    back to the storage, and :meth:`refresh` re-encodes every stale row at once (after a
    fine-tuning round). The reward becomes ``-||z_next - z_goal||``. Append it to a
    ``TensorDictReplayBuffer`` (it reads the ``index`` that buffer writes) and :meth:`attach` the
    buffer.

    Args:
        vae: the live VAE.
        fractions: probabilities of ``rollout, future, prior, buffer``; RIG's reference
            implementation uses 0.1 / 0.4 / 0.5 / 0 (the default).
        metric: ``"euclidean"`` or ``"mahalanobis"`` (with the encoder's variance).
        reward: ``"latent"`` (``-||z' - z_g||``) or ``"pixel_mse"`` (``-mean((x' - x_g)^2)``,
            with prior and rollout goals decoded to images and stored goals kept as they
            were seen), the paper's pixel ablation. A rollout goal is decoded once per VAE
            version: an episode's rows share it.
        max_future: how far ahead (in stored transitions) a future goal is searched.
        pixels_key: the image key (``("next", pixels_key)`` for the next observation).
        latent_key: where observation latents go.
        goal_key: the goal latent key (at the root and under ``next``).
        traj_key: the trajectory id the collector writes.
        cache: use (and keep fresh) the latents stored in the buffer instead of re-encoding.
        version_key: the stored VAE version of each row's latents (``cache`` only).
        var_key: the stored encoder variance (``cache`` with ``"mahalanobis"`` only).
        generator: a torch generator for reproducible draws.
        reward_scale: a factor on the recomputed reward (rlkit's ``reward_scale``). TD3's critic
            must grow to about ``reward / (1 - gamma)``; latent distances of 1 to 4 per step put
            that at -100 to -400, which a critic trained at lr 1e-3 reaches slowly.

    Example:
        >>> import torch
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from reverie.envs import make_env
        >>> from reverie.modules import VAE
        >>> from reverie.transforms import GoalRelabel, LatentGoalSampler, VAEEncode
        >>> vae = VAE(size=48, latent_dim=4)
        >>> encode = VAEEncode(vae, version_key="latent_version")
        >>> env = TransformedEnv(make_env("dmc", size=48), Compose(encode, LatentGoalSampler(vae)))
        >>> rollout = env.rollout(5)
        >>> rollout["collector", "traj_ids"] = torch.zeros(5, dtype=torch.long)  # as a collector
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=4)
        >>> relabel = GoalRelabel(vae, cache=True).attach(rb)
        >>> rb = rb.append_transform(relabel)
        >>> _ = rb.extend(rollout)
        >>> batch = rb.sample()  # goals relabeled, rewards recomputed
        >>> batch["next", "reward"].shape
        torch.Size([4, 1])
        >>> relabel.encoded  # the stored latents were fresh: no image went through the encoder
        0
        >>> vae.bump()  # a VAE update (``vae.track(optimizer)`` bumps it at every step)
        1
        >>> relabel.refresh()  # re-encode what the update made stale: 5 rows, and their next
        10
    """

    #: rollout goals' decodings kept for the pixel_mse reward before the memo starts again
    DECODED_GOALS = 4096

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
        cache: bool = False,
        version_key: NestedKey = "latent_version",
        var_key: NestedKey | None = None,
        generator: torch.Generator | None = None,
        reward_scale: float = 1.0,
    ):
        fractions = [float(f) for f in fractions]
        if len(fractions) != 4 or min(fractions) < 0 or abs(sum(fractions) - 1.0) > 1e-6:
            raise ValueError(
                f"fractions must be 4 non-negative numbers for {RELABEL_SOURCES} summing to 1, "
                f"got {fractions}."
            )
        if not reward_scale > 0:
            raise ValueError(f"reward_scale must be > 0, got {reward_scale}.")
        if reward not in ("latent", "pixel_mse"):
            raise ValueError(f"reward must be 'latent' or 'pixel_mse', got {reward!r}.")
        if cache and metric == "mahalanobis" and var_key is None:
            raise ValueError("GoalRelabel(cache=True, metric='mahalanobis') needs var_key.")
        super().__init__(in_keys=[pixels_key, ("next", pixels_key)], out_keys=[goal_key])
        self.reward, self.reward_scale = reward, float(reward_scale)
        self.vae = vae
        self.register_buffer("fractions", torch.tensor(fractions))
        self.metric, self.max_future = metric, int(max_future)
        self.pixels_key, self.latent_key = pixels_key, latent_key
        self.goal_key, self.traj_key = goal_key, traj_key
        self.cache, self.version_key = bool(cache), version_key
        self.var_key = var_key if metric == "mahalanobis" else None
        self.generator = generator
        self.encoded = 0  # images passed through the encoder, for throughput accounting
        self.decoded = 0  # goal latents decoded to images (pixel_mse only)
        self._decoded: dict[bytes, torch.Tensor] = {}  # rollout goal -> its decoding
        self._decoded_version: int | None = None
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

    def _encode(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self.encoded += pixels.shape[0]
        return self.vae.encode(pixels)

    def _write_back(self, index: torch.Tensor, prefix, mean, var) -> None:
        storage_column(self._buffer, _under(prefix, self.latent_key))[index] = mean
        if self.var_key is not None:
            storage_column(self._buffer, _under(prefix, self.var_key))[index] = var
        version = torch.full((len(index), 1), self.vae.version, dtype=torch.int64)
        storage_column(self._buffer, _under(prefix, self.version_key))[index] = version

    @property
    def batch_keys(self) -> list[NestedKey]:
        """The entries :meth:`forward` reads from a sampled batch, besides its ``index``.

        With ``cache`` (and the latent reward) these are latents, versions and goals, not the
        images: a sampler may leave those in storage, and stale rows' images are read from
        there.
        """
        keys = [self.goal_key]
        for prefix in ((), ("next",)):
            if self.cache:
                keys += [_under(prefix, self.latent_key), _under(prefix, self.version_key)]
                if self.var_key is not None:
                    keys.append(_under(prefix, self.var_key))
            else:
                keys.append(_under(prefix, self.pixels_key))
        if self.reward == "pixel_mse":
            keys.append(("next", self.pixels_key))
        return list(dict.fromkeys(keys))

    def _batch_latents(self, td: TensorDictBase, index, prefix) -> tuple[torch.Tensor, ...]:
        """The batch's latents (and variances) under ``prefix``, none of them stale."""
        key = _under(prefix, self.pixels_key)
        if not self.cache:
            return self._encode(td.get(key))
        z = td.get(_under(prefix, self.latent_key)).clone()
        var = td.get(_under(prefix, self.var_key)).clone() if self.var_key else None
        stale = td.get(_under(prefix, self.version_key)).reshape(-1) != self.vae.version
        if stale.any():
            rows = index.reshape(-1)[stale]
            pixels = td.get(key, None)
            # a batch sampled without its images reads the stale rows' images from storage
            pixels = storage_column(self._buffer, key)[rows] if pixels is None else pixels[stale]
            mean, new_var = self._encode(pixels)
            z[stale] = mean
            if var is not None:
                var[stale] = new_var
            self._write_back(rows, prefix, mean, new_var)
        return z, var

    def _stored_latents(self, index: torch.Tensor, prefix) -> torch.Tensor:
        """The latent means of stored rows ``index`` under ``prefix``, none of them stale."""
        if not self.cache:
            pixels = storage_column(self._buffer, _under(prefix, self.pixels_key))[index]
            return self._encode(pixels)[0]
        z = storage_column(self._buffer, _under(prefix, self.latent_key))[index].clone()
        version = storage_column(self._buffer, _under(prefix, self.version_key))[index]
        stale = version.reshape(-1) != self.vae.version
        if stale.any():
            rows = index[stale]
            pixels = storage_column(self._buffer, _under(prefix, self.pixels_key))[rows]
            mean, var = self._encode(pixels)
            z[stale] = mean
            self._write_back(rows, prefix, mean, var)
        return z

    def _rollout_images(self, goals: torch.Tensor) -> torch.Tensor:
        """Decodings of rollout goals, each decoded once per VAE version (pixel_mse only).

        An episode keeps one goal, so a batch's rollout goals repeat across updates: they are
        remembered by their exact value until the VAE changes, up to ``DECODED_GOALS`` of them.
        """
        if self._decoded_version != self.vae.version or len(self._decoded) > self.DECODED_GOALS:
            self._decoded, self._decoded_version = {}, self.vae.version
        unique, inverse = torch.unique(goals, dim=0, return_inverse=True)
        keys = [row.numpy().tobytes() for row in unique]
        missing = [i for i, k in enumerate(keys) if k not in self._decoded]
        if missing:
            images = self.vae.decode(unique[missing])
            self.decoded += len(missing)
            self._decoded.update({keys[i]: img for i, img in zip(missing, images)})
        return torch.stack([self._decoded[k] for k in keys])[inverse]

    @torch.no_grad()
    def refresh(self, chunk: int = 2048) -> int:
        """Bring every stored row's latents up to the VAE's version; return the rows refreshed.

        Call it after a VAE fine-tuning round: batches sampled afterwards need no encoder pass.
        Observations are re-encoded in chunks. A next observation is the observation of the
        following row whenever that row continues the same trajectory, so its fresh latent is
        copied from there; only the last step of each trajectory is encoded again. Without
        ``cache`` there is nothing stored to refresh and it returns 0.
        """
        if not self.cache:
            return 0
        col = functools.partial(storage_column, self._buffer)
        done = 0
        for prefix in ((), ("next",)):
            version = col(_under(prefix, self.version_key))
            stale = (version.reshape(-1) != self.vae.version).nonzero().squeeze(-1)
            done += len(stale)
            if prefix and len(stale):
                n = len(self._storage())
                cursor = buffer_state(self._buffer)["cursor"] % n
                after = (stale + 1) % n
                traj = col(self.traj_key).reshape(n, -1)[:, 0]
                fresh = col(self.version_key).reshape(-1)[after] == self.vae.version
                same = (traj[after] == traj[stale]) & (after != cursor) & fresh
                if same.any():
                    rows, src = stale[same], after[same]
                    var = col(self.var_key)[src] if self.var_key else None
                    self._write_back(rows, prefix, col(self.latent_key)[src], var)
                stale = stale[~same]
            for rows in stale.split(chunk) if len(stale) else ():
                pixels = col(_under(prefix, self.pixels_key))[rows]
                mean, var = self._encode(pixels)
                self._write_back(rows, prefix, mean, var)
        return done

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel the goals of a sampled batch (1-D) and recompute latents and rewards."""
        if tensordict.batch_dims != 1:
            raise ValueError(f"GoalRelabel expects a 1-D batch, got {tensordict.batch_size}.")
        index = tensordict.get("index", None)
        n = tensordict.shape[0]
        source = torch.multinomial(self.fractions, n, replacement=True, generator=self.generator)
        stored = (RelabelSource.future, RelabelSource.buffer)
        needs_storage = any(bool((source == src).any()) for src in stored)
        if (needs_storage or self.cache) and index is None:
            raise KeyError("GoalRelabel needs 'index' in the batch: use a TensorDictReplayBuffer.")

        z, _ = self._batch_latents(tensordict, index, ())
        z_next, z_next_var = self._batch_latents(tensordict, index, ("next",))
        goal = tensordict.get(self.goal_key).clone()
        goal_images = x_next = None
        prior = source == RelabelSource.prior
        if prior.any():
            goal[prior] = self.vae.sample_prior(int(prior.sum()), generator=self.generator)
        if self.reward == "pixel_mse":
            # the images as the decoder gives them back (through the VAE's blur, if any)
            x_next = self.vae.target(tensordict.get(("next", self.pixels_key)))
            goal_images = torch.empty_like(x_next)
            # only goals without an image of their own (prior, rollout) are decoded to one
            if prior.any():
                goal_images[prior] = self.vae.decode(goal[prior])
                self.decoded += int(prior.sum())
            rollout = source == RelabelSource.rollout
            if rollout.any():
                goal_images[rollout] = self._rollout_images(goal[rollout])
        for src in stored:
            mask = source == src
            if not mask.any():
                continue
            idx = index.reshape(-1)[mask]
            if src == RelabelSource.future:
                idx, prefix = self._future_index(idx), ("next",)
            else:
                idx, prefix = (self._rand(int(mask.sum())) * len(self._storage())).long(), ()
            goal[mask] = self._stored_latents(idx, prefix)
            if goal_images is not None:
                pix = storage_column(self._buffer, _under(prefix, self.pixels_key))[idx]
                goal_images[mask] = self.vae.target(pix)

        tensordict.set(self.latent_key, z)
        tensordict.set(("next", self.latent_key), z_next)
        tensordict.set(self.goal_key, goal)
        tensordict.set(("next", self.goal_key), goal)
        if self.reward == "pixel_mse":
            reward = -(x_next - goal_images).pow(2).flatten(-3).mean(-1, keepdim=True)
        else:
            var = z_next_var if self.metric == "mahalanobis" else None
            reward = -latent_distance(z_next, goal, var, self.metric)
        tensordict.set(("next", "reward"), reward * self.reward_scale)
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
