"""TD3 for RIG's goal-conditioned MLPs, computed on plain tensors."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torch.nn import functional as F
from torchrl.modules import TanhModule
from torchrl.objectives import SoftUpdate, TD3Loss
from torchrl.objectives.utils import distance_loss

from reverie.modules.actor_critic import ConcatMLP

__all__ = ["LeanTD3Loss", "ForeachSoftUpdate"]

Layers = list[tuple[NestedKey, NestedKey]]


def _under(prefix: tuple[str, ...], key: NestedKey) -> tuple[str, ...]:
    return (*prefix, *((key,) if isinstance(key, str) else key))


def _linear_keys(mlp: nn.Sequential, prefix: tuple[str, ...]) -> Layers:
    """The (weight, bias) keys of each Linear of a Linear-ReLU-...-Linear stack."""
    layers = list(mlp)
    shape_ok = len(layers) % 2 == 1 and all(
        isinstance(m, nn.Linear if i % 2 == 0 else nn.ReLU) for i, m in enumerate(layers)
    )
    if not shape_ok or any(m.bias is None for m in layers[::2]):
        raise TypeError(f"LeanTD3Loss needs Linear (with bias) and ReLU layers, got {mlp}.")
    return [
        (_under(prefix, (str(i), "weight")), _under(prefix, (str(i), "bias")))
        for i in range(0, len(layers), 2)
    ]


def _mlp(x: torch.Tensor, weights: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Apply Linear-ReLU-...-Linear; weights of shape (n, out, in) run n nets in one batch."""
    last = len(weights) - 1
    for i, (w, b) in enumerate(weights):
        x = torch.baddbmm(b.unsqueeze(-2), x, w.mT) if w.dim() == 3 else F.linear(x, w, b)
        if i < last:
            x = x.relu()
    return x


class LeanTD3Loss(TD3Loss):
    """:class:`~torchrl.objectives.TD3Loss` for ConcatMLP networks, without tensordict plumbing.

    The losses, their targets and their gradients are TD3Loss's: the same clipped target-policy
    noise (drawn first, as TD3Loss draws it), the minimum of the two target critics, the value
    estimator's target and the same distance loss summed over the critics. The networks,
    parameters, target parameters and keys are TD3Loss's too (``SoftUpdate``, ``set_keys`` and
    checkpoints work unchanged); only the forward passes differ: the two critics run as one
    batched matrix product per layer instead of under ``vmap``, and no intermediate TensorDict
    is built. The actor loss evaluates the first critic only, the one TD3Loss's actor loss
    reads, so ``state_action_value_actor`` holds that critic's values alone.

    It needs the networks ``make_goal_actor`` and ``make_goal_critic`` build (a ConcatMLP
    followed by a TanhModule; a ConcatMLP in a ValueOperator).

    Args:
        actor_network: ``TensorDictSequential(TensorDictModule(ConcatMLP), TanhModule)``.
        qvalue_network: a ``TensorDictModule`` around a ConcatMLP whose in_keys are some of the
            actor's in_keys and the action.
        **kwargs: as for TD3Loss.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from reverie.losses import LeanTD3Loss
        >>> from reverie.modules import make_goal_actor, make_goal_critic
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> actor = make_goal_actor(spec, ["latent", ("goal", "latent")], 8, hidden=16)
        >>> critic = make_goal_critic(["latent", ("goal", "latent"), "action"], 10, hidden=16)
        >>> loss = LeanTD3Loss(actor, critic, action_spec=spec)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> batch = TensorDict({
        ...     "latent": torch.randn(8, 4), "goal": {"latent": torch.randn(8, 4)},
        ...     "action": torch.rand(8, 2) * 2 - 1,
        ...     "next": {"latent": torch.randn(8, 4), "goal": {"latent": torch.randn(8, 4)},
        ...              "reward": torch.randn(8, 1), "done": torch.zeros(8, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(8, 1, dtype=torch.bool)},
        ... }, [8])
        >>> loss_q, _ = loss.value_loss(batch)
        >>> loss_a, _ = loss.actor_loss(batch)
        >>> (loss_q + loss_a).backward()
    """

    def __init__(
        self, actor_network: TensorDictSequential, qvalue_network: TensorDictModule, **kwargs
    ):
        net, squash = self._check(actor_network, qvalue_network)
        super().__init__(actor_network, qvalue_network, **kwargs)
        self._actor_layers = _linear_keys(net.module.mlp, ("module", "0", "module", "mlp"))
        self._critic_layers = _linear_keys(qvalue_network.module.mlp, ("module", "mlp"))
        for params, layers in (
            (self.actor_network_params, self._actor_layers),
            (self.qvalue_network_params, self._critic_layers),
        ):
            missing = [k for pair in layers for k in pair if k not in params.keys(True, True)]
            if missing:
                raise TypeError(f"LeanTD3Loss: no parameters at {missing}.")
        self._actor_in = list(net.in_keys)
        self._critic_in = list(qvalue_network.in_keys)
        out = squash.out_keys[0]
        name = out if isinstance(out, str) else "_".join(out)
        self._bounds = (("module", "1", f"{name}_low"), ("module", "1", f"{name}_high"))
        self._clamp = squash.clamp
        # TanhModule rescales to the bounds whenever its non_trivial record is non-empty
        self._rescale = bool(squash.non_trivial)

    @staticmethod
    def _check(actor, critic) -> tuple[TensorDictModule, TanhModule]:
        parts = list(actor) if isinstance(actor, TensorDictSequential) else []
        if not (
            len(parts) == 2
            and isinstance(parts[0], TensorDictModule)
            and isinstance(parts[0].module, ConcatMLP)
            and isinstance(parts[1], TanhModule)
            and len(parts[1].out_keys) == 1
            and isinstance(critic, TensorDictModule)
            and isinstance(critic.module, ConcatMLP)
        ):
            raise TypeError(
                "LeanTD3Loss needs make_goal_actor's actor and make_goal_critic's critic."
            )
        return parts[0], parts[1]

    def _actor(self, params: TensorDictBase, inputs: list[torch.Tensor]) -> torch.Tensor:
        x = _mlp(
            torch.cat(inputs, -1), [(params.get(w), params.get(b)) for w, b in self._actor_layers]
        )
        x = x.tanh()
        if self._clamp:
            eps = torch.finfo(x.dtype).resolution
            x = x.clamp(-1 + eps, 1 - eps)
        if self._rescale:
            low, high = (params.get(k) for k in self._bounds)
            x = low + (high - low) * (x + 1) / 2
        return x

    def _critics(
        self, weights: list[tuple[torch.Tensor, torch.Tensor]], inputs: list[torch.Tensor]
    ) -> torch.Tensor:
        x = torch.cat(inputs, -1)
        if weights[0][0].dim() == 3:
            x = x.expand(weights[0][0].shape[0], *x.shape)
        return _mlp(x, weights).squeeze(-1)

    def _critic_weights(self, params: TensorDictBase) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return [(params.get(w), params.get(b)) for w, b in self._critic_layers]

    def _critic_inputs(self, td: TensorDictBase, action: torch.Tensor, prefix=()):
        act = self.tensor_keys.action
        return [action if k == act else td.get(_under(prefix, k)) for k in self._critic_in]

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """The critics' loss against the clipped double-Q target, as TD3Loss computes it."""
        weights = self._maybe_get_priority_weight(tensordict)
        act = tensordict.get(self.tensor_keys.action)
        noise = (torch.randn_like(act) * self.policy_noise).clamp(-self.noise_clip, self.noise_clip)
        with torch.no_grad():
            next_obs = [tensordict.get(("next", k)) for k in self._actor_in]
            next_action = (self._actor(self.target_actor_network_params, next_obs) + noise).clamp(
                self.min_action, self.max_action
            )
            target_q = self._critics(
                self._critic_weights(self.target_qvalue_network_params),
                self._critic_inputs(tensordict, next_action, ("next",)),
            )
        next_value = target_q.min(0)[0].unsqueeze(-1)
        target = self.value_estimator.value_estimate(tensordict, next_value=next_value).squeeze(-1)
        q = self._critics(
            self._critic_weights(self.qvalue_network_params),
            self._critic_inputs(tensordict, act),
        )
        loss = distance_loss(q, target.expand_as(q), loss_function=self.loss_function).sum(0)
        metadata = {
            "td_error": (q - target).pow(2),
            "next_state_value": next_value.squeeze(-1).detach(),
            "pred_value": q.detach(),
            "target_value": target.detach(),
        }
        return self._reduce_loss(loss, tensordict=tensordict, weights=weights), metadata

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Minus the first critic's value of the actor's action, the critic held fixed."""
        weights = self._maybe_get_priority_weight(tensordict)
        obs = [tensordict.get(k) for k in self._actor_in]
        action = self._actor(self.actor_network_params, obs)
        first = [
            (w[0].detach(), b[0].detach())
            for w, b in self._critic_weights(self.qvalue_network_params)
        ]
        q = self._critics(first, self._critic_inputs(tensordict, action))
        loss = self._reduce_loss(-q, tensordict=tensordict, weights=weights)
        return loss, {"state_action_value_actor": q.detach()}


class ForeachSoftUpdate(SoftUpdate):
    """:class:`~torchrl.objectives.SoftUpdate` as one foreach ``lerp_`` over every target tensor.

    The update is SoftUpdate's, ``target <- target + tau * (source - target)`` for each target
    parameter and buffer; it is applied to flat lists of tensors at once instead of through
    nested TensorDicts, which on CPU costs a fraction of the time.

    Example:
        >>> from torchrl.data import Bounded
        >>> from reverie.losses import ForeachSoftUpdate, LeanTD3Loss
        >>> from reverie.modules import make_goal_actor, make_goal_critic
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> actor = make_goal_actor(spec, ["latent"], 4, hidden=16)
        >>> loss = LeanTD3Loss(actor, make_goal_critic(["latent", "action"], 6, hidden=16),
        ...                    action_spec=spec)
        >>> target = ForeachSoftUpdate(loss, tau=0.005)
        >>> target.step()  # after each optimiser step
    """

    def step(self) -> None:
        """Move every target tensor a ``tau`` step towards its source."""
        if not self.initialized:
            raise RuntimeError("ForeachSoftUpdate must be initialised (init_()) before step().")
        for name in self._target_names:  # SoftUpdate does it too: the loss refreshes its targets
            getattr(self.loss_module, name)
        keys = list(self._sources.keys(True, True))
        targets = [self._targets.get(("target_" + k[0], *k[1:])) for k in keys]
        if any(t.requires_grad for t in targets):
            raise RuntimeError("A target parameter is part of a graph.")
        sources = [self._sources.get(k).data for k in keys]
        torch._foreach_lerp_([t.data for t in targets], sources, 1 - self.eps)
