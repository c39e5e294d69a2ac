"""How often each Dreamer clip acts: the gradient norms of the training loop's own updates.

Random-policy Crafter frames (the recipe's image size, crafter's own reward) fill a replay;
then ``--updates`` calls of :func:`reverie.algos.dreamer.dreamer_update` at the recipe's
settings, with the world model at ``--size``. Each update logs ``train/grad_norm_NAME``, the
norm each optimiser's clip saw before clipping (``builders.make_optimizer``). The script
reports, per part (``model``, ``actor``, ``critic``), the largest and the median norm, the
node's ``grad_clip`` and the updates whose norm was above it (the steps the clip shortened).

    python benchmarks/dreamer_grad_norms.py --recipe dreamer_crafter --size cpu --updates 150
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from datetime import date
from pathlib import Path

import torch
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import RandomPolicy

from reverie.algos.dreamer import STORED, build_dreamer, dreamer_update
from reverie.data.sequences import SequenceSampler
from reverie.envs.crafter import CrafterEnv
from reverie.pipeline.cli import compose_run_config
from reverie.pipeline.config import DreamerReward

RESULTS = Path(__file__).parent / "results"
#: each logged part -> the optimiser node whose grad_clip bounds it
NODES = {"model": "model_optim", "actor": "actor_optim", "critic": "critic_optim"}


def frames(size: int, count: int, seed: int):
    """``count`` random-policy Crafter steps as the loop stores them."""
    env = CrafterEnv(size=size, length=500, seed=seed)
    data = env.rollout(count, RandomPolicy(env.action_spec), break_when_any_done=False)
    env.close()
    is_init = torch.zeros(count, 1, dtype=torch.bool)
    is_init[0] = True
    is_init[1:] = data["next", "done"][:-1].reshape(-1, 1)
    data.set("is_init", is_init)
    data.set("action", data["action"].bool())
    return data.select(*STORED)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--recipe", default="dreamer_crafter", help="a DreamerV3 recipe")
    parser.add_argument("--size", default="cpu", help="the world model's size")
    parser.add_argument("--updates", type=int, default=150)
    parser.add_argument("--frames", type=int, default=3000, help="random-policy frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--name", default="dreamer_grad_norms", help="results file stem")
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    cfg = compose_run_config([f"recipe={args.recipe}", f"algo.size={args.size}"])
    algo = cfg.algo
    if algo.reward != DreamerReward.env:
        raise SystemExit(f"--recipe needs algo.reward=env (DreamerV3), got {args.recipe}.")
    env = CrafterEnv(size=int(cfg.env.size))
    parts = build_dreamer(algo, env.action_spec, image_size=int(cfg.env.size))
    env.close()
    rb = ReplayBuffer(
        storage=LazyTensorStorage(args.frames),
        sampler=SequenceSampler(int(algo.batch_length)),
    )
    rb.extend(frames(int(cfg.env.size), args.frames, args.seed))
    norms: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    for _ in range(args.updates):
        batch = rb.sample(int(algo.batch_size) * int(algo.batch_length))
        logs = dreamer_update(parts, algo, batch.reshape(int(algo.batch_size), -1))
        for key, value in logs.items():
            if key.startswith("train/grad_norm_"):
                norms.setdefault(key.removeprefix("train/grad_norm_"), []).append(value)
    seconds = time.perf_counter() - t0
    summary = {}
    for part, values in norms.items():
        clip = algo[NODES[part]].grad_clip
        summary[part] = {
            "max": [max(values)],
            "median": [statistics.median(values)],
            "grad_clip": [clip],
            "updates_clipped": [sum(v > clip for v in values) if clip is not None else 0],
        }
        print(
            f"{part}: max {max(values):.3g}, median {statistics.median(values):.3g}, "
            f"clip {clip}, clipped in {summary[part]['updates_clipped'][0]} of {len(values)}"
        )
    payload = {
        "command": "python benchmarks/dreamer_grad_norms.py " + " ".join(sys.argv[1:]),
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()} CPU, {os.cpu_count()} cores, {args.threads} thread(s)",
        "budget": {
            "updates": args.updates,
            "frames": args.frames,
            "recipe": args.recipe,
            "size": args.size,
            "batch": [int(algo.batch_size), int(algo.batch_length)],
        },
        "summary": summary,
        "seconds": round(seconds, 1),
        "norms": norms,
    }
    (RESULTS / f"{args.name}.json").write_text(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
