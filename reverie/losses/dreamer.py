"""DreamerV3's behaviour learning in imagination: an actor and a critic on imagined model states.

torchrl's ``DreamerV3ModelLoss`` trains the world model unchanged (see
:func:`make_world_model_loss`). Its actor and value losses drive imagination through a
``DreamerEnv``, one TensorDict env step at a time; here imagination is a plain loop over the
RSSM, run without gradients, since discrete actions learn by REINFORCE and need no gradient
through the dynamics.

The flow of one behaviour update (a runnable version is :class:`DreamerBehaviourLoss`'s
example)::

    imagined = loss.imagine(start)  # (N, H + 1) model states and actions
    imagined = reward_fn(imagined)  # writes "reward": the model's head, or AIL's D
    losses = loss(imagined)  # loss_actor, loss_value
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DreamerV3ModelLoss, LossModule

from reverie.modules.world_model import WorldModel

__all__ = ["make_world_model_loss", "lambda_returns", "DreamerBehaviourLoss", "WorldModelReward"]


def _direct_sampler(actor, deter_key: NestedKey, stoch_key: NestedKey, action_key: NestedKey):
    """``(h, z) -> action``, sampled as ``actor`` samples but without building TensorDicts.

    This applies to a two-part ``ProbabilisticActor`` (a TensorDictModule reading exactly
    ``(deter, stoch)`` and writing its distribution's one parameter, then the probabilistic
    module drawing ``action`` once) such as :func:`reverie.modules.make_dreamer_actor` builds.
    The network is called on the tensors, and the same distribution is built and sampled as
    the probabilistic module would under random exploration. Imagination calls the actor once
    per step, and at the CPU recipe's size the TensorDict building and dispatch took about a
    third of each call's time (0.7 ms against 0.4 ms).

    Returns ``None`` for any other actor; imagination then calls it on a TensorDict.
    """
    from tensordict.nn import (
        ProbabilisticTensorDictModule,
        ProbabilisticTensorDictSequential,
        TensorDictModule,
    )

    if not isinstance(actor, ProbabilisticTensorDictSequential) or len(actor.module) != 2:
        return None
    net, prob = actor.module
    if type(net) is not TensorDictModule or not isinstance(prob, ProbabilisticTensorDictModule):
        return None
    if list(net.in_keys) != [deter_key, stoch_key] or list(net.out_keys) != list(prob.in_keys):
        return None
    if len(prob.in_keys) != 1 or list(prob.out_keys) != [action_key]:
        return None
    if prob.num_samples is not None or getattr(prob, "return_log_prob", False):
        return None
    (param,) = prob.dist_keys
    param = param[-1] if isinstance(param, tuple) else param
    module, kwargs = net.module, dict(prob.distribution_kwargs)

    def sample(h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        dist = prob.distribution_class(**{param: module(h, z)}, **kwargs)
        return dist.rsample() if dist.has_rsample else dist.sample()

    return sample


def make_world_model_loss(
    world_model: WorldModel,
    *,
    free_bits: float = 1.0,
    beta_pred: float = 1.0,
    beta_dyn: float = 0.5,
    beta_rep: float = 0.1,
    reward: bool = True,
) -> DreamerV3ModelLoss:
    """The torchrl ``DreamerV3ModelLoss`` set to the paper's choices for :class:`WorldModel`.

    KL balancing with free bits, two-hot reward, a continue loss, and pixels compared in [0, 1]
    rather than symlog space.

    Args:
        world_model: the model to train.
        free_bits: nats below which each KL term is not pushed further.
        beta_pred: weight of the prediction terms (pixels, reward, continue).
        beta_dyn: weight of the dynamics KL (trains the prior).
        beta_rep: weight of the representation KL (trains the posterior).
        reward: train the reward head; off for adversarial imitation, which never sees the
            env's reward.
    """
    return DreamerV3ModelLoss(
        world_model,
        lambda_reco=beta_pred,
        lambda_reward=beta_pred if reward else 0.0,
        lambda_continue=beta_pred,
        kl_mode="separate",
        lambda_dynamic=beta_dyn,
        lambda_representation=beta_rep,
        unimix=world_model.rssm.unimix,
        free_bits=free_bits,
        reco_symlog=False,
        num_reward_bins=world_model.two_hot.num_bins,
    )


def lambda_returns(
    reward: torch.Tensor, value: torch.Tensor, discount: torch.Tensor, lmbda: float
) -> torch.Tensor:
    """TD(lambda) returns of imagined trajectories, bootstrapped from the last value.

    ``R_t = r_{t+1} + d_{t+1} ((1 - lambda) v_{t+1} + lambda R_{t+1})`` and ``R_H = v_H``.

    Args:
        reward: ``(N, H, 1)`` rewards of reaching steps ``1..H``.
        value: ``(N, H + 1, 1)`` values of steps ``0..H``.
        discount: ``(N, H, 1)`` gamma times the continue probability of steps ``1..H``.
        lmbda: lambda.

    Returns:
        ``(N, H, 1)`` returns of steps ``0..H-1``.
    """
    out = []
    last = value[:, -1]
    for t in reversed(range(reward.shape[1])):
        last = reward[:, t] + discount[:, t] * ((1 - lmbda) * value[:, t + 1] + lmbda * last)
        out.append(last)
    return torch.stack(out[::-1], 1)


class WorldModelReward(torch.nn.Module):
    """Write the world model's predicted reward of each imagined state (plain Dreamer).

    Args:
        world_model: the live :class:`WorldModel`.
        reward_key: where the reward goes.
    """

    def __init__(self, world_model: WorldModel, *, reward_key: NestedKey = "reward"):
        super().__init__()
        self.world_model, self.reward_key = world_model, reward_key

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Add ``reward`` (0 at the start step) to an imagined (N, H + 1) rollout."""
        # step 0 is where imagination starts: nothing is reached there, so it is not scored
        h, z = tensordict.get("deter"), tensordict.get("stoch")
        reward = self.world_model.reward(h[:, 1:], z[:, 1:])
        tensordict.set(self.reward_key, torch.cat([torch.zeros_like(reward[:, :1]), reward], 1))
        return tensordict


class DreamerBehaviourLoss(LossModule):
    """Actor and critic losses on imagined trajectories, as in DreamerV3.

    - Returns are TD(lambda) over the horizon, discounted by gamma times the predicted
      continuation.
    - Advantages are divided by ``max(1, S)``, where ``S`` is a running average of the
      spread between the 95th and 5th percentiles of the returns.
    - The actor learns by REINFORCE with an entropy bonus.
    - The critic predicts two-hot returns and is pulled towards a slow EMA copy of itself.

    Args:
        world_model: the live :class:`WorldModel` that imagines.
        actor: a ``ProbabilisticActor`` over one-hot actions reading ``deter`` and ``stoch``
            (see :func:`reverie.modules.world_model.make_dreamer_actor`).
        critic: a module writing two-hot ``value_logits`` from ``deter`` and ``stoch``.
        horizon: imagined steps.
        gamma: discount.
        lmbda: lambda of the returns.
        entropy: weight of the actor's entropy bonus.
        slow_critic_decay: EMA decay of the slow critic.
        slow_critic_weight: weight of the pull towards the slow critic.
        return_decay: EMA decay of the return percentiles.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import OneHot
        >>> from reverie.losses import DreamerBehaviourLoss, WorldModelReward
        >>> from reverie.modules import WorldModel, make_dreamer_actor, make_dreamer_critic
        >>> wm = WorldModel(num_actions=4, size="tiny", image_size=32)
        >>> actor, critic = make_dreamer_actor(OneHot(4), "tiny"), make_dreamer_critic("tiny")
        >>> loss = DreamerBehaviourLoss(wm, actor, critic, horizon=5)
        >>> h, z = wm.rssm.initial((3,))  # start states, e.g. the posteriors of real frames
        >>> imagined = loss.imagine(TensorDict(deter=h, stoch=z, batch_size=[3]))
        >>> imagined.shape
        torch.Size([3, 6])
        >>> imagined = WorldModelReward(wm)(imagined)
        >>> out = loss(imagined)
        >>> (out["loss_actor"] + out["loss_value"]).backward()
        >>> loss.update_slow_critic()
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the imagined rollout.

        Attributes:
            deter: the deterministic model state.
            stoch: the stochastic model state.
            action: the imagined action.
            reward: the reward of reaching each step (written by the reward function).
            value_logits: where the critic writes its two-hot logits.
        """

        deter: NestedKey = "deter"
        stoch: NestedKey = "stoch"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        value_logits: NestedKey = "value_logits"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = [
        "loss_actor",
        "loss_value",
        "entropy",
        "imagined_return",
        "imagined_reward",
        "return_scale",
    ]

    def __init__(
        self,
        world_model: WorldModel,
        actor,
        critic,
        *,
        horizon: int = 15,
        gamma: float = 0.997,
        lmbda: float = 0.95,
        entropy: float = 3e-4,
        slow_critic_decay: float = 0.98,
        slow_critic_weight: float = 1.0,
        return_decay: float = 0.99,
    ):
        super().__init__()
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}.")
        if not 0 < gamma <= 1 or not 0 <= lmbda <= 1:
            raise ValueError(f"gamma must be in (0, 1] and lmbda in [0, 1], got {gamma}, {lmbda}.")
        self.world_model, self.actor, self.critic = world_model, actor, critic
        self.slow_critic = copy.deepcopy(critic).requires_grad_(False)
        self.horizon, self.gamma, self.lmbda, self.entropy = horizon, gamma, lmbda, entropy
        self.slow_critic_decay, self.slow_critic_weight = slow_critic_decay, slow_critic_weight
        self.return_decay = return_decay
        self.register_buffer("return_low", torch.zeros(()))
        self.register_buffer("return_high", torch.zeros(()))
        self.register_buffer("return_seen", torch.zeros((), dtype=torch.bool))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @torch.no_grad()
    def imagine(self, start: TensorDictBase) -> TensorDict:
        """Roll the actor out in the model from the states of ``start`` (any batch shape).

        Returns:
            A ``(N, horizon + 1)`` TensorDict of ``deter``, ``stoch``, ``action`` (the action
            taken at each step; the last is never used) and ``continue`` (the predicted
            probability of going on; 1 at the start).

        Raises:
            FloatingPointError: an imagined state is NaN or infinite.
        """
        keys = self.tensor_keys
        h = start.get(keys.deter).reshape(-1, self.world_model.size.deter).detach()
        z = start.get(keys.stoch).reshape(h.shape[0], -1).detach()
        hs, zs, actions = [h], [z], []
        direct = _direct_sampler(self.actor, keys.deter, keys.stoch, keys.action)
        with set_exploration_type(ExplorationType.RANDOM):
            for _ in range(self.horizon + 1):
                if direct is not None:
                    action = direct(h, z).float()
                else:
                    td = TensorDict({keys.deter: h, keys.stoch: z}, batch_size=[h.shape[0]])
                    action = self.actor(td).get(keys.action).float()
                actions.append(action)
                if len(hs) > self.horizon:
                    break
                h, z = self.world_model.rssm.imagine_step(h, z, action)
                if not (bool(torch.isfinite(h).all()) and bool(torch.isfinite(z).all())):
                    # the actor would sample from NaN logits next: say what went wrong instead
                    raise FloatingPointError("an imagined model state (the model's weights)")
                hs.append(h)
                zs.append(z)
        h, z = torch.stack(hs, 1), torch.stack(zs, 1)
        # the start states are real: they go on; only imagined steps ask the continue head
        cont = torch.cat(
            [torch.ones_like(h[:, :1, :1]), self.world_model.continues(h[:, 1:], z[:, 1:])], 1
        )
        return TensorDict(
            {keys.deter: h, keys.stoch: z, keys.action: torch.stack(actions, 1), "continue": cont},
            batch_size=h.shape[:2],
        )

    def _scale(self, returns: torch.Tensor) -> torch.Tensor:
        flat = returns.detach().flatten()
        low, high = torch.quantile(flat, 0.05), torch.quantile(flat, 0.95)
        if not bool(self.return_seen):
            self.return_low.copy_(low)
            self.return_high.copy_(high)
            self.return_seen.fill_(True)
        else:
            d = self.return_decay
            self.return_low.mul_(d).add_((1 - d) * low)
            self.return_high.mul_(d).add_((1 - d) * high)
        return torch.clamp(self.return_high - self.return_low, min=1.0)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """The actor and value losses of an imagined rollout carrying ``reward``."""
        keys = self.tensor_keys
        two_hot = self.world_model.two_hot
        reward = tensordict.get(keys.reward, None)
        if reward is None:
            raise KeyError(
                f"The imagined rollout has no {keys.reward!r}; reward it first "
                f"(WorldModelReward, DiscriminatorReward or your own)."
            )
        reward = reward[:, 1:].detach()
        discount = self.gamma * tensordict.get("continue")[:, 1:].detach()
        weight = torch.cumprod(
            torch.cat([torch.ones_like(discount[:, :1]), discount[:, :-1]], 1), 1
        )
        states = tensordict.select(keys.deter, keys.stoch)
        logits = self.critic(states.clone(False)).get(keys.value_logits)
        with torch.no_grad():
            slow = two_hot(self.slow_critic(states[:, :-1].clone(False)).get(keys.value_logits))
        value = two_hot(logits).detach()
        returns = lambda_returns(reward, value, discount, self.lmbda)
        scale = self._scale(returns)
        advantage = (returns - value[:, :-1]) / scale

        head = tensordict[:, :-1].select(keys.deter, keys.stoch, keys.action)
        dist = self.actor.get_dist(head.clone(False))
        log_prob = dist.log_prob(head.get(keys.action).float()).unsqueeze(-1)
        entropy = dist.entropy().unsqueeze(-1)
        actor_loss = -(weight * (log_prob * advantage + self.entropy * entropy)).mean()

        value_loss = two_hot.loss(logits[:, :-1], returns) + self.slow_critic_weight * (
            two_hot.loss(logits[:, :-1], slow)
        )
        value_loss = (weight.squeeze(-1) * value_loss).mean()
        return TensorDict(
            {
                "loss_actor": actor_loss,
                "loss_value": value_loss,
                "entropy": entropy.mean().detach(),
                "imagined_return": returns.mean().detach(),
                "imagined_reward": reward.mean().detach(),
                "return_scale": scale.detach(),
            },
            batch_size=[],
        )

    @torch.no_grad()
    def update_slow_critic(self) -> None:
        """Move the slow critic one EMA step towards the critic (call after each update).

        Buffers (the input standardisation's running estimates) are copied: the slow critic
        runs without gradients and never updates them itself, and its weights only make sense
        on the inputs the live critic is trained on.
        """
        for slow, live in zip(self.slow_critic.parameters(), self.critic.parameters()):
            slow.lerp_(live, 1 - self.slow_critic_decay)
        for slow, live in zip(self.slow_critic.buffers(), self.critic.buffers()):
            slow.copy_(live)
