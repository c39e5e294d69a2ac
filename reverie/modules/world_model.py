"""A DreamerV3-style world model for uint8 pixels and one-hot actions, and its actor and critic.

The recurrent state-space model (RSSM) keeps a deterministic state ``h`` (a layer-normalised
GRU) and a stochastic state ``z`` made of ``stoch`` categoricals of ``classes`` classes each,
sampled with straight-through gradients and a 1% uniform mix (DreamerV3's ``unimix``).

Data follow TorchRL's transition layout: row ``t`` of a sequence holds the action ``a_t`` and,
under ``"next"``, the frame, reward and termination it led to. The model advances
``h_{t+1} = f(h_t, z_t, a_t)``, then infers the posterior ``z_{t+1}`` from ``h_{t+1}`` and the
next frame. A row flagged ``is_init`` starts from the learned initial state; a sequence that
starts mid-episode starts from zeros. Only ``("next", "pixels")`` is read, so a replay buffer
needs to store each frame once.

:class:`WorldModel` writes what torchrl's ``DreamerV3ModelLoss`` reads, so that loss trains it
unchanged. Everything else the imagination needs (the prior step, the heads) is a method here,
working on plain tensors: the sequential loops are where the time goes, and TensorDict
bookkeeping inside them costs more than the small matrix products themselves.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torch.nn import functional as F
from torchrl.modules import ProbabilisticActor
from torchrl.modules.models.model_based import SymExpTwoHot

from reverie.modules.encoders import one_hot_actor

__all__ = [
    "WorldModelSize",
    "WORLD_MODEL_SIZES",
    "world_model_size",
    "ConvEncoder",
    "ConvDecoder",
    "RSSM",
    "RunningStandardize",
    "WorldModel",
    "Features",
    "make_dreamer_actor",
    "make_dreamer_critic",
    "WorldModelPolicy",
    "RecurrentWorldModelPolicy",
    "rssm_state_primer",
]


@dataclass(frozen=True)
class WorldModelSize:
    """The widths of every part of the world model, actor and critic.

    Attributes:
        depth: channels of the first conv stage (the four stages have 1, 2, 4, 8 times it).
        deter: size of the GRU state ``h``.
        stoch: number of categoricals in ``z``.
        classes: classes per categorical.
        hidden: width of the MLPs.
        layers: hidden layers of each MLP head.
    """

    depth: int
    deter: int
    stoch: int
    classes: int
    hidden: int
    layers: int


# Named sizes. "cpu" is the default: an update at batch 16x64 takes about a second on a small
# CPU. "small" matches the sizes TORCHRL-NOTES times torchrl's blocks at; "medium" is the
# thesis's choice, for a GPU.
WORLD_MODEL_SIZES: dict[str, WorldModelSize] = {
    "tiny": WorldModelSize(depth=8, deter=64, stoch=8, classes=8, hidden=64, layers=1),
    "cpu": WorldModelSize(depth=16, deter=256, stoch=16, classes=16, hidden=256, layers=2),
    "small": WorldModelSize(depth=32, deter=512, stoch=32, classes=32, hidden=512, layers=2),
    "medium": WorldModelSize(depth=48, deter=1024, stoch=32, classes=32, hidden=640, layers=3),
}


def world_model_size(name: str) -> WorldModelSize:
    """The :class:`WorldModelSize` registered as ``name`` in :data:`WORLD_MODEL_SIZES`."""
    if name not in WORLD_MODEL_SIZES:
        raise ValueError(
            f"Unknown world model size {name!r}; allowed: {', '.join(WORLD_MODEL_SIZES)}."
        )
    return WORLD_MODEL_SIZES[name]


def _mlp(in_features: int, out_features: int, hidden: int, layers: int) -> nn.Sequential:
    parts: list[nn.Module] = []
    for i in range(layers):
        parts += [nn.Linear(in_features if i == 0 else hidden, hidden, bias=False)]
        parts += [nn.LayerNorm(hidden), nn.SiLU()]
    parts.append(nn.Linear(hidden if layers else in_features, out_features))
    return nn.Sequential(*parts)


def _zero_last(net: nn.Sequential) -> nn.Sequential:
    # DreamerV3 starts reward and value heads at zero, so early predictions are 0, not noise.
    nn.init.zeros_(net[-1].weight)
    nn.init.zeros_(net[-1].bias)
    return net


def _scale_last(net: nn.Sequential, scale: float) -> nn.Sequential:
    # DreamerV3 scales the actor's output layer by 0.01: the first policy is near uniform, so
    # no action is favoured before anything is learned
    with torch.no_grad():
        net[-1].weight.mul_(scale)
        nn.init.zeros_(net[-1].bias)
    return net


class RunningStandardize(nn.Module):
    """Standardise each feature by running estimates of its mean and variance.

    The heads read the model state ``[h, z]`` through it. Early world-model training gives
    every row a large common component (the mean frame, the mean reward), and the part that
    tells rows apart is a few percent of it: a two-hot head fitted on the raw state learns the
    replay's mean reward through that common direction and then stays flat, predicting the
    same value on rewarding and on empty rows for hundreds of updates. Centred, unit-variance
    inputs leave the difference between rows as the signal (benchmarks/dreamer_heads.py).

    The estimates move (an EMA over batches) only in training mode with gradients enabled:
    world-model and behaviour updates, never acting or imagining under ``no_grad``. The first
    batch sets them outright. They are buffers, so checkpoints carry them.

    Args:
        features: size of the last dim.
        decay: EMA decay of the estimates per batch.
        eps: added to the variance.

    Example:
        >>> norm = RunningStandardize(3)
        >>> out = norm(torch.tensor([[1.0, 10.0, 0.0], [3.0, 30.0, 0.0]]))
        >>> out.mean(0).abs().max() < 1e-6
        tensor(True)
    """

    def __init__(self, features: int, *, decay: float = 0.99, eps: float = 1e-4):
        super().__init__()
        if not 0 <= decay < 1:
            raise ValueError(f"decay must be in [0, 1), got {decay}.")
        self.decay, self.eps = decay, eps
        self.register_buffer("mean", torch.zeros(features))
        self.register_buffer("var", torch.ones(features))
        self.register_buffer("seen", torch.zeros((), dtype=torch.bool))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Standardise ``x`` (..., features), first updating the estimates when training."""
        if self.training and torch.is_grad_enabled():
            with torch.no_grad():
                flat = x.detach().reshape(-1, x.shape[-1])
                mean, var = flat.mean(0), flat.var(0, unbiased=False)
                weight = 1 - self.decay if bool(self.seen) else 1.0
                self.mean.lerp_(mean, weight)
                self.var.lerp_(var, weight)
                self.seen.fill_(True)
        return (x - self.mean) * torch.rsqrt(self.var + self.eps)


def _head(
    in_features: int, out_features: int, hidden: int, layers: int, standardize: bool = True
) -> nn.Sequential:
    """An MLP head that reads the model state through :class:`RunningStandardize` (or raw)."""
    norm = RunningStandardize(in_features) if standardize else nn.Identity()
    return nn.Sequential(norm, *_mlp(in_features, out_features, hidden, layers))


class ConvEncoder(nn.Module):
    """Four stride-2 convolutions from uint8 ``(..., H, W, 3)`` pixels to a flat embedding.

    Args:
        depth: channels of the first stage.
        size: image height and width; a multiple of 16.
        kernel: convolution kernel size (4, or an odd size such as 5).

    Example:
        >>> ConvEncoder(depth=8)(torch.zeros(2, 5, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 5, 1024])
    """

    def __init__(self, *, depth: int, size: int = 64, kernel: int = 4):
        super().__init__()
        if size % 16:
            raise ValueError(
                f"ConvEncoder needs an image size that is a multiple of 16, got {size}."
            )
        if kernel < 3:
            raise ValueError(f"kernel must be >= 3, got {kernel}.")
        layers: list[nn.Module] = []
        channels = 3
        pad = (kernel - 1) // 2
        for i in range(4):
            layers += [nn.Conv2d(channels, depth * 2**i, kernel, 2, pad, bias=False)]
            layers += [nn.GroupNorm(1, depth * 2**i), nn.SiLU()]
            channels = depth * 2**i
        self.net = nn.Sequential(*layers)
        self.out_features = channels * (size // 16) ** 2

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Embed ``pixels``; any leading batch dims."""
        batch = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:]).permute(0, 3, 1, 2).float()
        x = self.net(x / 255.0 - 0.5)
        return x.reshape(*batch, -1)


class ConvDecoder(nn.Module):
    """The mirror of :class:`ConvEncoder`: model features to an image ``(..., H, W, 3)`` in [0, 1].

    Args:
        in_features: size of the model features ``[h, z]``.
        depth: channels of the encoder's first stage.
        size: image height and width.
        kernel: transposed-convolution kernel size.
    """

    def __init__(self, in_features: int, *, depth: int, size: int = 64, kernel: int = 4):
        super().__init__()
        pad, extra = (kernel - 1) // 2, kernel % 2
        self.start = (depth * 8, size // 16, size // 16)
        self.linear = nn.Linear(in_features, depth * 8 * (size // 16) ** 2)
        layers: list[nn.Module] = []
        for i in (3, 2, 1):
            layers += [
                nn.ConvTranspose2d(
                    depth * 2**i, depth * 2 ** (i - 1), kernel, 2, pad, extra, bias=False
                )
            ]
            layers += [nn.GroupNorm(1, depth * 2 ** (i - 1)), nn.SiLU()]
        layers.append(nn.ConvTranspose2d(depth, 3, kernel, 2, pad, extra))
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Decode ``features`` of shape (..., in_features)."""
        batch = features.shape[:-1]
        x = self.linear(features.reshape(-1, features.shape[-1])).reshape(-1, *self.start)
        x = self.net(x) + 0.5
        return x.permute(0, 2, 3, 1).reshape(*batch, *x.shape[-2:], 3)


class RSSM(nn.Module):
    """The recurrent state-space model: a layer-normalised GRU and categorical latents.

    Args:
        embed: size of the encoder's embedding.
        num_actions: size of the one-hot action.
        deter: size of ``h``.
        stoch: number of categoricals in ``z``.
        classes: classes per categorical.
        hidden: width of the input, prior and posterior layers.
        unimix: the uniform mixture of the latent categoricals.
    """

    def __init__(
        self,
        *,
        embed: int,
        num_actions: int,
        deter: int,
        stoch: int,
        classes: int,
        hidden: int,
        unimix: float = 0.01,
    ):
        super().__init__()
        self.deter, self.stoch, self.classes, self.unimix = deter, stoch, classes, unimix
        self.img_in = nn.Sequential(
            nn.Linear(stoch * classes + num_actions, hidden, bias=False),
            nn.LayerNorm(hidden),
            nn.SiLU(),
        )
        self.gru = nn.Linear(hidden + deter, 3 * deter, bias=False)
        self.gru_norm = nn.LayerNorm(3 * deter)
        self.prior_net = nn.Sequential(
            nn.Linear(deter, hidden, bias=False),
            nn.LayerNorm(hidden),
            nn.SiLU(),
            nn.Linear(hidden, stoch * classes),
        )
        # the posterior's first layer is split so the embedding half runs once per sequence
        self.post_deter = nn.Linear(deter, hidden, bias=False)
        self.post_embed = nn.Linear(embed, hidden, bias=False)
        self.post_out = nn.Sequential(
            nn.LayerNorm(hidden), nn.SiLU(), nn.Linear(hidden, stoch * classes)
        )
        self.initial_deter = nn.Parameter(torch.zeros(deter))

    @property
    def feature_size(self) -> int:
        """Size of the model state ``[h, z]``."""
        return self.deter + self.stoch * self.classes

    def initial(self, batch: tuple[int, ...] | torch.Size) -> tuple[torch.Tensor, torch.Tensor]:
        """The learned initial state ``(h, z)`` of an episode, for a batch."""
        h = torch.tanh(self.initial_deter).expand(*batch, self.deter)
        logits = self.prior_net(h)
        return h, self.sample(logits, deterministic=True)

    def cell(self, h: torch.Tensor, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One step of the deterministic path, ``h' = f(h, z, a)``."""
        x = self.img_in(torch.cat([z, action], -1))
        reset, cand, update = self.gru_norm(self.gru(torch.cat([x, h], -1))).chunk(3, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * h

    def sample(self, logits: torch.Tensor, *, deterministic: bool = False) -> torch.Tensor:
        """Flat one-hot ``z`` from logits ``(..., stoch * classes)``, straight-through."""
        shape = logits.shape
        probs = F.softmax(logits.reshape(*shape[:-1], self.stoch, self.classes), -1)
        probs = (1.0 - self.unimix) * probs + self.unimix / self.classes
        if deterministic:
            index = probs.argmax(-1)
        else:  # inverse-CDF draw: cheaper than multinomial for many small categoricals
            u = torch.rand(*probs.shape[:-1], 1, dtype=probs.dtype, device=probs.device)
            index = (probs.detach().cumsum(-1) < u).sum(-1).clamp_max(self.classes - 1)
        onehot = F.one_hot(index, self.classes).to(probs.dtype)
        return (onehot + probs - probs.detach()).reshape(shape)

    def prior(self, h: torch.Tensor) -> torch.Tensor:
        """Prior logits ``(..., stoch * classes)`` of ``z`` given ``h``."""
        return self.prior_net(h)

    def observe(
        self, embed: torch.Tensor, action: torch.Tensor, is_init: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Filter a batch of sequences.

        Args:
            embed: ``(B, T, E)`` embeddings of the next frames.
            action: ``(B, T, A)`` actions.
            is_init: ``(B, T)`` bool, the rows that start an episode.

        Returns:
            ``h``, ``z`` (the posterior states after each action), the prior and the
            posterior logits, all ``(B, T, ...)``.
        """
        batch, steps = action.shape[:2]
        h = action.new_zeros(batch, self.deter)
        z = action.new_zeros(batch, self.stoch * self.classes)
        h0, z0 = self.initial((batch,))
        post_in = self.post_embed(embed)
        hs, zs, posts = [], [], []
        for t in range(steps):
            first = is_init[:, t].unsqueeze(-1)
            h, z = torch.where(first, h0, h), torch.where(first, z0, z)
            h = self.cell(h, z, action[:, t])
            post = self.post_out(self.post_deter(h) + post_in[:, t])
            z = self.sample(post)
            hs.append(h)
            zs.append(z)
            posts.append(post)
        h, z, post = torch.stack(hs, 1), torch.stack(zs, 1), torch.stack(posts, 1)
        return h, z, self.prior(h), post

    def imagine_step(self, h: torch.Tensor, z: torch.Tensor, action: torch.Tensor):
        """Advance the model one imagined step with the prior: returns ``(h', z')``."""
        h = self.cell(h, z, action)
        return h, self.sample(self.prior(h))


class WorldModel(TensorDictModuleBase):
    """Encoder, RSSM, decoder, reward and continue heads, as one TensorDict module.

    Reads ``action``, ``is_init`` and ``("next", "pixels")`` of a ``(B, T)`` batch of sequences
    and writes, under ``"next"``: ``deter`` and ``stoch`` (the posterior model states),
    ``prior_logits`` and ``posterior_logits`` (``(B, T, stoch, classes)``), ``reco_pixels``,
    ``reward_logits`` (255 two-hot bins), ``reward`` and ``continue_pred`` (a logit). These are
    the keys torchrl's ``DreamerV3ModelLoss`` reads, with ``reco_symlog=False``.

    Args:
        num_actions: size of the one-hot action.
        size: a :class:`WorldModelSize` (or the name of one).
        image_size: image height and width.
        reward_bins: bins of the two-hot reward head.
        unimix: uniform mixture of the latent categoricals.
        kernel: kernel size of the encoder and decoder.
        standardize_heads: the reward and continue heads read the model state through a
            :class:`RunningStandardize`; ``False`` feeds it raw, as DreamerV3 does.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from reverie.modules import WorldModel
        >>> wm = WorldModel(num_actions=17, size="tiny", image_size=32)
        >>> td = TensorDict({"action": torch.zeros(2, 4, 17), "is_init": torch.zeros(2, 4, 1,
        ...     dtype=torch.bool), "next": {"pixels": torch.zeros(2, 4, 32, 32, 3,
        ...     dtype=torch.uint8)}}, [2, 4])
        >>> wm(td)["next", "deter"].shape
        torch.Size([2, 4, 64])
    """

    def __init__(
        self,
        *,
        num_actions: int,
        size: WorldModelSize | str = "cpu",
        image_size: int = 64,
        reward_bins: int = 255,
        unimix: float = 0.01,
        kernel: int = 4,
        standardize_heads: bool = True,
    ):
        super().__init__()
        size = world_model_size(size) if isinstance(size, str) else size
        self.size, self.num_actions = size, num_actions
        self.encoder = ConvEncoder(depth=size.depth, size=image_size, kernel=kernel)
        self.rssm = RSSM(
            embed=self.encoder.out_features,
            num_actions=num_actions,
            deter=size.deter,
            stoch=size.stoch,
            classes=size.classes,
            hidden=size.hidden,
            unimix=unimix,
        )
        feat = self.rssm.feature_size
        self.decoder = ConvDecoder(feat, depth=size.depth, size=image_size, kernel=kernel)
        # (H, W, 3) frames permuted to NCHW already have channels-last strides; convolutions in
        # that layout skip a copy each way and ran faster on this CPU
        self.encoder.net.to(memory_format=torch.channels_last)
        self.decoder.net.to(memory_format=torch.channels_last)
        std = standardize_heads
        self.reward_head = _zero_last(_head(feat, reward_bins, size.hidden, size.layers, std))
        self.continue_head = _head(feat, 1, size.hidden, size.layers, std)
        self.two_hot = SymExpTwoHot(reward_bins)
        self.in_keys = ["action", "is_init", ("next", "pixels")]
        self.out_keys = [
            ("next", k)
            for k in (
                "deter",
                "stoch",
                "prior_logits",
                "posterior_logits",
                "reco_pixels",
                "reward_logits",
                "reward",
                "continue_pred",
            )
        ]

    def config(self) -> dict:
        """The sizes, for checkpoints and logs."""
        return {"num_actions": self.num_actions, **asdict(self.size)}

    def features(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The model state ``[h, z]``."""
        return torch.cat([h, z], -1)

    def reward(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The decoded predicted reward ``(..., 1)`` of model states."""
        return self.two_hot(self.reward_head(self.features(h, z)))

    def continues(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The predicted probability ``(..., 1)`` that the episode goes on."""
        return torch.sigmoid(self.continue_head(self.features(h, z)))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Filter the sequences and predict frames, rewards and continuation."""
        pixels = tensordict.get(("next", "pixels"))
        action = tensordict.get("action").float()
        is_init = tensordict.get("is_init").reshape(tensordict.shape).bool()
        h, z, prior, post = self.rssm.observe(self.encoder(pixels), action, is_init)
        feat = self.features(h, z)
        grid = (*tensordict.shape, self.size.stoch, self.size.classes)
        reward_logits = self.reward_head(feat)
        nxt = tensordict.get("next")
        nxt.set("deter", h)
        nxt.set("stoch", z)
        nxt.set("prior_logits", prior.reshape(grid))
        nxt.set("posterior_logits", post.reshape(grid))
        nxt.set("reco_pixels", self.decoder(feat))
        nxt.set("reward_logits", reward_logits)
        nxt.set("reward", self.two_hot(reward_logits))
        nxt.set("continue_pred", self.continue_head(feat))
        return tensordict


class Features(nn.Module):
    """Concatenate the model state ``[h, z]``, standardise it and run an MLP on it.

    The actor's and critic's trunk; see :class:`RunningStandardize` for why the state is
    standardised first.
    """

    def __init__(
        self, in_features: int, out_features: int, hidden: int, layers: int, standardize=True
    ):
        super().__init__()
        self.net = _head(in_features, out_features, hidden, layers, standardize)

    def forward(self, deter: torch.Tensor, stoch: torch.Tensor) -> torch.Tensor:
        """Apply the MLP to ``[deter, stoch]``."""
        return self.net(torch.cat([deter, stoch], -1))


class _UnimixLogits(nn.Module):
    def __init__(self, net: nn.Module, unimix: float):
        super().__init__()
        self.net, self.unimix = net, unimix

    def forward(self, deter: torch.Tensor, stoch: torch.Tensor) -> torch.Tensor:
        probs = F.softmax(self.net(deter, stoch), -1)
        return torch.log((1.0 - self.unimix) * probs + self.unimix / probs.shape[-1])


def make_dreamer_actor(
    action_spec,
    size: WorldModelSize | str = "cpu",
    *,
    unimix: float = 0.01,
    outscale: float = 0.01,
    standardize: bool = True,
    deter_key: NestedKey = "deter",
    stoch_key: NestedKey = "stoch",
) -> ProbabilisticActor:
    """The policy over one-hot actions given model states, as a torchrl ``ProbabilisticActor``.

    Its logits carry DreamerV3's 1% uniform mixture; deterministic exploration takes the mode.
    The output layer starts at ``outscale`` times PyTorch's default init, as DreamerV3's does,
    so that the untrained policy is near uniform.

    Args:
        action_spec: the env's one-hot action spec.
        size: the model size.
        unimix: uniform mixture of the action distribution.
        outscale: scale of the output layer's initial weights (its bias starts at zero).
        standardize: read the model state through a :class:`RunningStandardize`.
        deter_key: where ``h`` is read.
        stoch_key: where ``z`` is read.
    """
    size = world_model_size(size) if isinstance(size, str) else size
    feat = size.deter + size.stoch * size.classes
    trunk = Features(feat, action_spec.shape[-1], size.hidden, size.layers, standardize)
    _scale_last(trunk.net, outscale)
    net = _UnimixLogits(trunk, unimix)
    logits = TensorDictModule(net, in_keys=[deter_key, stoch_key], out_keys=["logits"])
    return one_hot_actor(logits, action_spec)


def make_dreamer_critic(
    size: WorldModelSize | str = "cpu",
    *,
    bins: int = 255,
    standardize: bool = True,
    deter_key: NestedKey = "deter",
    stoch_key: NestedKey = "stoch",
    out_key: NestedKey = "value_logits",
) -> TensorDictModule:
    """The critic: two-hot logits over ``bins`` symexp-spaced returns, starting at zero.

    Args:
        size: the model size.
        bins: two-hot bins.
        standardize: read the model state through a :class:`RunningStandardize`.
        deter_key: where ``h`` is read.
        stoch_key: where ``z`` is read.
        out_key: where the logits go.
    """
    size = world_model_size(size) if isinstance(size, str) else size
    feat = size.deter + size.stoch * size.classes
    net = Features(feat, bins, size.hidden, size.layers, standardize)
    _zero_last(net.net)
    return TensorDictModule(net, in_keys=[deter_key, stoch_key], out_keys=[out_key])


class WorldModelPolicy(TensorDictModuleBase):
    """Act in a real env: filter each frame through the RSSM, then sample the actor.

    The model state lives in the module, one row per env of the batch, and restarts from the
    learned initial state wherever ``is_init`` is set (add torchrl's ``InitTracker`` to the
    env). It writes ``deter`` and ``stoch`` beside ``action``, for whoever wants to look.
    Frames on another device than the model (CPU envs, a GPU model) are moved there, and the
    outputs moved back.

    Args:
        world_model: the live :class:`WorldModel`; training updates are seen at once.
        actor: the actor from :func:`make_dreamer_actor`.
    """

    def __init__(self, world_model: WorldModel, actor: ProbabilisticActor):
        super().__init__()
        self.world_model, self.actor = world_model, actor
        self.in_keys = ["pixels", "is_init"]
        self.out_keys = ["action", "deter", "stoch"]
        self._state: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def reset_state(self) -> None:
        """Forget the model state; the next call starts every env afresh."""
        self._state = None

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``action`` (and the model state) for the frames in ``tensordict``."""
        moved = _on_model_device(self, tensordict)
        if moved is not None:
            return moved
        wm, batch = self.world_model, tensordict.shape
        if self._state is None or self._state[0].shape[:-1] != batch:
            h0, z0 = wm.rssm.initial(batch)
            self._state = (h0, z0, torch.zeros(*batch, wm.num_actions, device=h0.device))
        tensordict = _filter_and_act(self, tensordict, *self._state)
        action = tensordict.get("action").float()
        self._state = (tensordict.get("deter"), tensordict.get("stoch"), action)
        return tensordict


def _on_model_device(policy, tensordict: TensorDictBase) -> TensorDictBase | None:
    """Run ``policy`` where its world model lives and bring its outputs home; ``None`` if there.

    Envs step on the CPU, and the model may live on a GPU.
    """
    home = tensordict.device
    if home == policy.world_model.rssm.initial_deter.device:
        return None
    out = policy(tensordict.to(policy.world_model.rssm.initial_deter.device))
    return tensordict.update(out.select(*policy.out_keys).to(home))


def _filter_and_act(policy, tensordict: TensorDictBase, h, z, action) -> TensorDictBase:
    """Filter the frames of ``tensordict`` from the state ``(h, z)`` after ``action``, then act.

    The frame in hand is the outcome of the previous action; an episode's first frame
    (``is_init``) is not encoded, exactly as the training filter starts from the initial
    state. Writes ``deter``, ``stoch`` and the actor's ``action``.
    """
    wm, batch = policy.world_model, tensordict.shape
    is_init = tensordict.get("is_init").reshape(*batch, 1).bool()
    h0, z0 = wm.rssm.initial(batch)
    rssm = wm.rssm
    h = rssm.cell(h, z, action)
    embed = rssm.post_embed(wm.encoder(tensordict.get("pixels")))
    z = rssm.sample(rssm.post_out(rssm.post_deter(h) + embed))
    tensordict.set("deter", torch.where(is_init, h0, h))
    tensordict.set("stoch", torch.where(is_init, z0, z))
    return policy.actor(tensordict)


def rssm_state_primer(deter: int, stoch: int, actions: int):
    """A ``TensorDictPrimer`` of :class:`RecurrentWorldModelPolicy`'s state keys, zero at reset.

    Args:
        deter: size of ``h``.
        stoch: size of the flat ``z`` (``stoch * classes``).
        actions: size of the one-hot action.
    """
    from torchrl.data import Composite, Unbounded
    from torchrl.envs import TensorDictPrimer

    sizes = (deter, stoch, actions)
    specs = {k: Unbounded(shape=(n,)) for k, n in zip(RecurrentWorldModelPolicy.STATE_KEYS, sizes)}
    return TensorDictPrimer(Composite(specs), expand_specs=True)


class RecurrentWorldModelPolicy(TensorDictModuleBase):
    """:class:`WorldModelPolicy` with its model state in the tensordict, by TorchRL's convention.

    It reads the previous step's state from ``rssm_deter``, ``rssm_stoch`` and
    ``rssm_action`` and writes the new one under ``("next", ...)``, where the env's step carries
    it to the next call, as torchrl's ``LSTMModule`` does with its hidden state. The state
    then lives with each env of each worker process, so any collector can run the policy,
    ``MultiSyncCollector`` and Ray workers included. The env needs the primer of
    :meth:`make_tensordict_primer` (which zeroes the state at every reset) and torchrl's
    ``InitTracker``. Where ``is_init`` is set, the model restarts from its learned initial
    state. With the same random draws it acts exactly as :class:`WorldModelPolicy` does.

    Args:
        world_model: the live :class:`WorldModel`; training updates are seen at once.
        actor: the actor from :func:`make_dreamer_actor`.

    Example:
        >>> from torchrl.envs import InitTracker, TransformedEnv, Compose
        >>> from reverie.envs import make_env
        >>> wm = WorldModel(num_actions=17, size="tiny", image_size=32)
        >>> env = make_env("crafter", size=32, seed=0)
        >>> policy = RecurrentWorldModelPolicy(wm, make_dreamer_actor(env.action_spec, wm.size))
        >>> env = TransformedEnv(env, Compose(InitTracker(), policy.make_tensordict_primer()))
        >>> env.rollout(3, policy)["next", "rssm_deter"].shape
        torch.Size([3, 64])
    """

    STATE_KEYS = ("rssm_deter", "rssm_stoch", "rssm_action")

    def __init__(self, world_model: WorldModel, actor: ProbabilisticActor):
        super().__init__()
        self.world_model, self.actor = world_model, actor
        self.in_keys = ["pixels", "is_init", *self.STATE_KEYS]
        self.out_keys = ["action", "deter", "stoch", *(("next", k) for k in self.STATE_KEYS)]

    def make_tensordict_primer(self):
        """The ``TensorDictPrimer`` that gives every reset env a zero model state."""
        wm = self.world_model
        return rssm_state_primer(wm.size.deter, wm.size.stoch * wm.size.classes, wm.num_actions)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``action``, the model state, and the next call's state under ``next``."""
        moved = _on_model_device(self, tensordict)
        if moved is not None:
            return moved
        missing = [k for k in self.STATE_KEYS if k not in tensordict.keys()]
        if missing:
            raise KeyError(
                f"RecurrentWorldModelPolicy reads its model state from {missing}, which the "
                "input lacks: add policy.make_tensordict_primer() (and torchrl's InitTracker) "
                "to the env."
            )
        state = (tensordict.get(k) for k in self.STATE_KEYS)
        tensordict = _filter_and_act(self, tensordict, *state)
        new = (tensordict.get("deter"), tensordict.get("stoch"), tensordict.get("action").float())
        for key, value in zip(self.STATE_KEYS, new):
            tensordict.set(("next", key), value)
        return tensordict
