"""Baseline for the DreamerV3 speed target: one update built only from torchrl's own blocks.

``build_torchrl_update`` wires torchrl 0.14.1's DreamerV3 pieces for Crafter-shaped data (64x64x3
uint8 pixels, one-hot actions) and returns a zero-argument function that runs one full update on a
fixed random batch:

1. world model: ``DreamerV3ModelLoss`` over an encoder, ``RSSMRolloutV3`` (block GRU prior, RMS-norm
   posterior), image decoder and two-hot reward / continue heads; backward; optimiser step;
2. behaviour: ``DreamerV3ActorLoss`` imagines ``horizon`` steps in a ``DreamerEnv`` from every
   posterior state (REINFORCE for the discrete actor); backward; step; then ``DreamerV3ValueLoss``
   (two-hot, slow-critic regulariser) on the imagined states; backward; step; slow-critic update.

Settings follow the DreamerV3 paper where torchrl's defaults differ: separate KL terms (dynamics
0.5, representation 0.1, one free nat), unimix 0.01, continue loss on, REINFORCE, block GRU, RMS
norm in the posterior, LaProp-style ``DreamerV3Optimizer`` with adaptive gradient clipping. With
``fused=True`` the update is torchrl's own ``DreamerV3Loss`` + ``DreamerV3OptimizationStepper``
instead: one backward of all the losses (plus the replay-value term) and one optimiser.

    python benchmarks/_torchrl_dreamer.py --size cpu --batch 16 --length 64
    python benchmarks/_torchrl_dreamer.py --size cpu --batch 2 --length 8 --updates 1
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Composite, OneHot, Unbounded
from torchrl.envs.model_based.dreamer import DreamerEnv
from torchrl.modules import (
    DreamerV3DiscreteActor,
    DreamerV3ImageDecoder,
    DreamerV3ImageEncoder,
    DreamerV3MLP,
    RSSMPosteriorV3,
    RSSMPriorV3,
    RSSMRolloutV3,
    SymExpTwoHot,
    WorldModelWrapper,
)
from torchrl.objectives import (
    DreamerV3ActorLoss,
    DreamerV3Loss,
    DreamerV3ModelLoss,
    DreamerV3ValueLoss,
    SoftUpdate,
    ValueEstimators,
)
from torchrl.trainers.algorithms import DreamerV3OptimizationStepper, DreamerV3Optimizer

__all__ = ["SIZES", "build_torchrl_update"]

SIZES: dict[str, dict[str, int]] = {
    "tiny": dict(depth=8, deter=64, stoch=8, classes=8, hidden=64, layers=1),
    "cpu": dict(depth=16, deter=256, stoch=16, classes=16, hidden=256, layers=2),
    "small": dict(depth=32, deter=512, stoch=32, classes=32, hidden=512, layers=2),
    "medium": dict(depth=48, deter=1024, stoch=32, classes=32, hidden=640, layers=3),
}

IMAGE = (64, 64, 3)
BINS = 255
# DreamerV3 paper values
KERNEL = 5  # torchrl's conv blocks take odd kernels only (padding k // 2)
BLOCKS = 8
UNIMIX = 0.01
GAMMA = 1 - 1 / 333
LAMBDA = 0.95
LR = 4e-5
SLOW_CRITIC_TAU = 0.02


def _float(value: torch.Tensor) -> torch.Tensor:
    return value.float()


def _to_chw(pixels: torch.Tensor) -> torch.Tensor:
    return pixels.movedim(-1, -3)


def _to_hwc(image: torch.Tensor) -> torch.Tensor:
    return image.movedim(-3, -1)


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _random_batch(
    batch: int, length: int, num_actions: int, generator: torch.Generator, image: int = 64
):
    """A replay-shaped sample: two episodes per row, the second starting mid-row."""
    shape = (batch, length)
    action = torch.zeros(*shape, num_actions)
    action.scatter_(-1, torch.randint(num_actions, (*shape, 1), generator=generator), 1.0)
    is_init = torch.zeros(*shape, 1, dtype=torch.bool)
    is_init[:, 0] = True
    terminated = torch.zeros(*shape, 1, dtype=torch.bool)
    if length > 2:
        terminated[:, length // 2 - 1] = True
        is_init[:, length // 2] = True
    reward = (torch.rand(*shape, 1, generator=generator) < 0.05).float()
    return TensorDict(
        {
            "action": action,
            "is_init": is_init,
            "next": {
                "pixels": torch.randint(0, 256, (*shape, image, image, 3), dtype=torch.uint8),
                "reward": reward,
                "done": terminated.clone(),
                "terminated": terminated,
            },
        },
        batch_size=shape,
    )


def build_torchrl_update(
    size: dict,
    batch: int,
    length: int,
    horizon: int = 15,
    num_actions: int = 17,
    seed: int = 0,
    *,
    fused: bool = False,
    device: str | torch.device = "cpu",
) -> tuple[Callable[[], dict], dict]:
    """Build one DreamerV3 world-model plus behaviour update from torchrl's blocks only.

    Args:
        size: ``depth`` (CNN channel multiplier, stages ``depth * (1, 2, 4, 8)``), ``deter`` (GRU
            width), ``stoch`` (categoricals), ``classes`` (classes each), ``hidden`` (MLP width),
            ``layers`` (MLP hidden layers); ``kernel`` (odd, default 5) is optional.
        batch: sequences per update.
        length: steps per sequence.
        horizon: imagination steps from each posterior state.
        num_actions: size of the one-hot action.
        seed: seed of the weights and of the fixed random batch.
        fused: use torchrl's ``DreamerV3Loss`` + ``DreamerV3OptimizationStepper`` (one backward,
            one optimiser, replay-value term 0.3) instead of three sequential updates.
        device: where the networks, the imagination env and the batch live.

    Returns:
        ``(update, info)``: ``update()`` runs one full update on the fixed batch and returns its
        losses as floats; ``info`` holds the parameter counts per part and the settings.

    Example:
        >>> update, info = build_torchrl_update(SIZES["cpu"], batch=2, length=8)
        >>> sorted(update())[:2]
        ['loss_actor', 'loss_model_continue']
    """
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    depth, deter, hidden, layers = size["depth"], size["deter"], size["hidden"], size["layers"]
    stoch_dim = size["stoch"] * size["classes"]
    feat = stoch_dim + deter
    kernel = size.get("kernel", KERNEL)

    encoder_net = DreamerV3ImageEncoder(3, depth=depth, mults=(1, 2, 4, 8), kernel_size=kernel)
    embed = encoder_net.output_features((3, IMAGE[0], IMAGE[1]))
    prior_net = RSSMPriorV3(
        action_shape=(num_actions,),
        action_dim=num_actions,
        hidden_dim=hidden,
        rnn_hidden_dim=deter,
        num_categoricals=size["stoch"],
        num_classes=size["classes"],
        recurrent_model="block_gru",
        num_blocks=BLOCKS,
        prior_num_layers=layers,
        unimix=UNIMIX,
    )
    posterior_net = RSSMPosteriorV3(
        hidden_dim=hidden,
        num_categoricals=size["stoch"],
        num_classes=size["classes"],
        rnn_hidden_dim=deter,
        obs_embed_dim=embed,
        use_rms_norm=True,
        num_layers=1,
        unimix=UNIMIX,
    )
    decoder_net = DreamerV3ImageDecoder(
        feat, (3, IMAGE[0], IMAGE[1]), depth=depth, mults=(1, 2, 4, 8), kernel_size=kernel
    )
    reward_net = DreamerV3MLP(feat, BINS, depth=layers, num_cells=hidden, outscale=0.0)
    continue_net = DreamerV3MLP(feat, 1, depth=layers, num_cells=hidden)
    value_net = DreamerV3MLP(feat, BINS, depth=layers, num_cells=hidden, outscale=0.0)
    reward_decoder = SymExpTwoHot(BINS)

    nxt = "next"
    world_model = TensorDictSequential(
        TensorDictModule(_to_chw, in_keys=[(nxt, "pixels")], out_keys=[(nxt, "pixels_chw")]),
        TensorDictModule(
            encoder_net, in_keys=[(nxt, "pixels_chw")], out_keys=[(nxt, "encoded_latents")]
        ),
        RSSMRolloutV3(
            TensorDictModule(
                prior_net,
                in_keys=["state", "belief", "action"],
                out_keys=[(nxt, "prior_logits"), (nxt, "state"), (nxt, "belief")],
            ),
            TensorDictModule(
                posterior_net,
                in_keys=[(nxt, "belief"), (nxt, "encoded_latents")],
                out_keys=[(nxt, "posterior_logits"), (nxt, "state")],
            ),
            reset_key="is_init",
        ),
        TensorDictModule(
            decoder_net, in_keys=[(nxt, "state"), (nxt, "belief")], out_keys=[(nxt, "reco_chw")]
        ),
        TensorDictModule(_to_hwc, in_keys=[(nxt, "reco_chw")], out_keys=[(nxt, "reco_pixels")]),
        TensorDictModule(
            reward_net, in_keys=[(nxt, "belief"), (nxt, "state")], out_keys=[(nxt, "reward_logits")]
        ),
        TensorDictModule(
            reward_decoder, in_keys=[(nxt, "reward_logits")], out_keys=[(nxt, "reward")]
        ),
        TensorDictModule(
            continue_net,
            in_keys=[(nxt, "belief"), (nxt, "state")],
            out_keys=[(nxt, "continue_pred")],
        ),
    )

    # imagination shares the prior and the heads with the world model
    imagination = WorldModelWrapper(
        TensorDictModule(
            prior_net, in_keys=["state", "belief", "action"], out_keys=["_", "state", "belief"]
        ),
        TensorDictSequential(
            TensorDictModule(reward_net, in_keys=["belief", "state"], out_keys=["reward_logits"]),
            TensorDictModule(_float, in_keys=["reward_logits"], out_keys=["reward_logits"]),
            TensorDictModule(reward_decoder, in_keys=["reward_logits"], out_keys=["reward"]),
        ),
    )
    continuation = TensorDictSequential(
        TensorDictModule(continue_net, in_keys=["belief", "state"], out_keys=["continue_logits"]),
        TensorDictModule(torch.sigmoid, in_keys=["continue_logits"], out_keys=["continuation"]),
    )
    device = torch.device(device)
    mb_env = DreamerEnv(imagination, prior_shape=(stoch_dim,), belief_shape=(deter,), device=device)
    # DreamerEnv has no spec of its own: set them by hand, as torchrl's DreamerV3Loss example does
    mb_env.observation_spec = Composite(
        state=Unbounded(stoch_dim, device=device),
        belief=Unbounded(deter, device=device),
        device=device,
    )
    mb_env.state_spec = mb_env.observation_spec.clone()
    mb_env.action_spec = OneHot(num_actions, device=device)
    mb_env.reward_spec = Unbounded((1,), device=device)

    actor = DreamerV3DiscreteActor(feat, num_actions, depth=layers, num_cells=hidden, unimix=UNIMIX)
    value = TensorDictSequential(
        TensorDictModule(value_net, in_keys=["belief", "state"], out_keys=["state_value_logits"]),
        TensorDictModule(_float, in_keys=["state_value_logits"], out_keys=["state_value_logits"]),
        TensorDictModule(
            SymExpTwoHot(BINS), in_keys=["state_value_logits"], out_keys=["state_value"]
        ),
    )

    model_loss = DreamerV3ModelLoss(
        world_model,
        kl_mode="separate",
        lambda_dynamic=0.5,
        lambda_representation=0.1,
        free_bits=1.0,
        unimix=UNIMIX,
        lambda_continue=1.0,
        reco_symlog=False,  # images: MSE on pixels / 255, as in the paper
        num_reward_bins=BINS,
        detach_output=not fused,
    )
    actor_loss = DreamerV3ActorLoss(
        actor,
        value,
        mb_env,
        continuation_model=continuation,
        imagination_horizon=horizon,
        use_reinforce=True,
        entropy_bonus=3e-4,
    )
    actor_loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=LAMBDA)
    value_loss = DreamerV3ValueLoss(
        value,
        value_loss="two_hot",
        num_value_bins=BINS,
        actor_loss=actor_loss,
        slow_critic_regularization=1.0,
    )
    for module in (model_loss, actor_loss, value_loss):
        module.to(device)
    slow_critic = SoftUpdate(value_loss, tau=SLOW_CRITIC_TAU)

    data = _random_batch(batch, length, num_actions, generator)
    data.set("state", torch.zeros(batch, length, stoch_dim))
    data.set("belief", torch.zeros(batch, length, deter))
    data = data.to(device)

    parts = {
        "encoder": encoder_net,
        "rssm": torch.nn.ModuleList([prior_net, posterior_net]),
        "decoder": decoder_net,
        "reward": reward_net,
        "continue": continue_net,
        "actor": actor,
        "value": value_net,
    }
    params = {name: _count(module) for name, module in parts.items()}
    params["world_model"] = _count(world_model)
    params["total"] = _count(torch.nn.ModuleList([world_model, actor, value]))
    info: dict[str, Any] = {
        "builder": "torchrl "
        + (
            "DreamerV3Loss + DreamerV3OptimizationStepper"
            if fused
            else "DreamerV3ModelLoss, ActorLoss, ValueLoss (sequential)"
        ),
        "size": dict(size, kernel=kernel),
        "batch": batch,
        "length": length,
        "horizon": horizon,
        "num_actions": num_actions,
        "embed": embed,
        "params": params,
        "settings": dict(
            kl_mode="separate",
            beta_dyn=0.5,
            beta_rep=0.1,
            beta_pred=1.0,
            free_bits=1.0,
            unimix=UNIMIX,
            lambda_continue=1.0,
            reco="mse on pixels/255",
            reward_bins=BINS,
            value_bins=BINS,
            use_reinforce=True,
            entropy=3e-4,
            recurrent_model="block_gru",
            num_blocks=BLOCKS,
            posterior_rms_norm=True,
            gamma=GAMMA,
            lmbda=LAMBDA,
            optimizer="DreamerV3Optimizer",
            lr=LR,
            agc=0.3,
            slow_critic=1.0,
            slow_critic_tau=SLOW_CRITIC_TAU,
            zero_grad_set_to_none=False,
            replay_value_loss=0.3 if fused else 0.0,
            threads=torch.get_num_threads(),
        ),
    }

    if fused:
        loss = DreamerV3Loss(model_loss, actor_loss, value_loss, replay_value_loss_weight=0.3)
        optimizer = DreamerV3Optimizer(loss.parameters(), lr=LR)
        stepper = DreamerV3OptimizationStepper(
            loss, optimizer, slow_critic, compile_train_step=False, cudagraph=False
        )

        def update() -> dict:
            metrics = stepper.step(None, data.clone(False))
            return {k: float(v) for k, v in metrics.items() if k.startswith("loss_")}

        return update, info

    opt_model = DreamerV3Optimizer(world_model.parameters(), lr=LR)
    opt_actor = DreamerV3Optimizer(actor.parameters(), lr=LR)
    opt_value = DreamerV3Optimizer(value_net.parameters(), lr=LR)

    def update() -> dict:
        model_losses, posterior = model_loss(data)
        total = sum(v for k, v in model_losses.items() if k.startswith("loss_")).squeeze()
        opt_model.zero_grad(set_to_none=False)
        total.backward()
        opt_model.step()

        start = TensorDict(
            state=posterior.get((nxt, "state")).reshape(-1, stoch_dim),
            belief=posterior.get((nxt, "belief")).reshape(-1, deter),
            batch_size=[batch * length],
            device=device,
        )
        actor_losses, imagined = actor_loss(start)
        opt_actor.zero_grad(set_to_none=False)
        actor_losses["loss_actor"].backward()
        opt_actor.step()

        value_losses, _ = value_loss(imagined.detach())
        opt_value.zero_grad(set_to_none=False)
        value_losses["loss_value"].backward()
        opt_value.step()
        slow_critic.step()

        out = {k: float(v.detach()) for k, v in model_losses.items() if k.startswith("loss_")}
        out["loss_actor"] = float(actor_losses["loss_actor"].detach())
        out["loss_value"] = float(value_losses["loss_value"].detach())
        return out

    return update, info


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", choices=sorted(SIZES), default="cpu")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--length", type=int, default=64)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--updates", type=int, default=2, help="timed updates after 1 warm-up")
    parser.add_argument("--fused", action="store_true", help="DreamerV3Loss + stepper")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    update, info = build_torchrl_update(
        SIZES[args.size], args.batch, args.length, args.horizon, fused=args.fused
    )
    rss_built = _rss_mb()
    t = time.perf_counter()
    losses = update()
    warmup = time.perf_counter() - t
    times = []
    for _ in range(args.updates):
        t = time.perf_counter()
        losses = update()
        times.append(time.perf_counter() - t)
    result = dict(
        info,
        warmup_s=round(warmup, 3),
        update_s=[round(x, 3) for x in times],
        mean_update_s=round(sum(times) / len(times), 3) if times else None,
        peak_rss_mb=round(_rss_mb()),
        rss_after_build_mb=round(rss_built),
        losses={k: round(v, 4) for k, v in losses.items()},
    )
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
