"""How a fresh RIG VAE's posterior develops on a run's frames: spread, width and KL per step.

Trains a fresh VAE of a finished RIG run's config (with ``algo`` overrides) on the run's first
``--first`` stored frames, as the loop pretrains: KL warm-up over the first half of
``--steps``, no collapse guard. Every ``--every`` steps it encodes 256 frames (drawn with a
generator of their own, so that the trace does not change the training) and records the
largest latent spread (std of the posterior mean), the narrowest posterior std, the largest
ratio of spread to posterior std, and the largest per-dimension KL from the prior in nats.
A collapsed posterior is the prior: spread and KL near 0, posterior std near 1. This tells
it from a VAE that has not yet learned to tell the frames apart.

    python benchmarks/rig_vae_trace.py RUN_DIR --seed 1 --steps 2000 latent_dim=8 beta=0.05
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from reverie.losses.vae import kl_per_dim
from reverie.pipeline.checkpoint import load_checkpoint

sys.path.insert(0, str(Path(__file__).parent))
from rig_diagnose import load_replay  # noqa: E402
from rig_goal_space import fresh_vae, with_setting  # noqa: E402


def trace(cfg, frames: torch.Tensor, *, steps: int, every: int, seed: int) -> list[dict]:
    """Train a fresh VAE on ``frames`` and return its posterior's statistics every ``every``."""
    algo = cfg.algo
    vae, loss, optim = fresh_vae(cfg, seed)
    train_gen = torch.Generator().manual_seed(seed)
    probe_gen = torch.Generator().manual_seed(10_000 + seed)
    ramp, rows = steps // 2, []
    for i in range(1, steps + 1):
        loss.beta.fill_(float(algo.beta) * min(1.0, (i - 1) / ramp))
        batch = frames[torch.randint(len(frames), (algo.vae_batch_size,), generator=train_gen)]
        out = loss(TensorDict(pixels=batch, batch_size=[len(batch)]))
        optim.zero_grad()
        out["loss_vae"].backward()
        optim.step()
        if i % every == 0:
            with torch.no_grad():
                probe = frames[torch.randint(len(frames), (256,), generator=probe_gen)]
                mean, var = vae.encode(probe)
                spread, std = mean.std(0), var.sqrt().mean(0)
                kl = kl_per_dim(mean, var)
            rows.append(
                {
                    "step": i,
                    "spread_max": round(float(spread.max()), 4),
                    "posterior_std_min": round(float(std.min()), 4),
                    "spread_over_std_max": round(float((spread / std).max()), 3),
                    "kl_max": round(float(kl.max()), 4),
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("overrides", nargs="*", help="algo KEY=VALUE")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--first", type=int, default=2000, help="frames to train on (0: all)")
    args = parser.parse_intermixed_args()
    if args.steps < 2 or args.every < 1 or args.first < 0:
        parser.error("--steps must be >= 2, --every >= 1 and --first >= 0.")
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.run)
    cfg = OmegaConf.create(ckpt["config"])
    try:
        cfg = with_setting(cfg, OmegaConf.to_container(OmegaConf.from_dotlist(args.overrides)))
    except KeyError as err:
        raise SystemExit(str(err)) from err
    replay = load_replay(args.run, ckpt)
    frames = (replay[: args.first] if args.first else replay)["pixels"]
    rows = trace(cfg, frames, steps=args.steps, every=args.every, seed=args.seed)
    print(json.dumps({"seed": args.seed, "overrides": args.overrides, "trace": rows}))


if __name__ == "__main__":
    main()
