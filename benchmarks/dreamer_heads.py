"""Do Dreamer's reward head, critic and actor become state-dependent within hundreds of updates?

Real Crafter frames from a uniform random policy (32 px) are rewarded by a known function:

- ``do``: 1 when the action is "do" (the action feeds ``h`` directly);
- ``sleeping``: 1 when the next frame shows the player asleep (the dark view); the player falls
  asleep after the "sleep" action, so the reward depends on the frame and on an action.

A world model, actor and critic train with the training loop's own ``dreamer_update`` on random
chunks of these frames. Every ``--every`` updates, on held-out chunks, the script reports:

- reward head: the mean prediction on rewarded rows and on the other rows (true gap: 1);
- critic: the mean value on rewarded posterior states and on the others, beside the same means
  of the imagined lambda-returns (what the critic is trained towards);
- actor: the mean probability of the rewarded action, and the policy's entropy.

Each ``--variant NAME:KEY=VALUE,...`` runs with those ``algo`` overrides; results go to
``benchmarks/results/dreamer_heads.json``.

    python benchmarks/dreamer_heads.py --reward do --updates 300 \
        --variant fixed: --variant raw:algo.standardize_heads=false,algo.head_lr=0.0001
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import RandomPolicy

from reverie.algos.dreamer import STORED, build_dreamer, dreamer_update
from reverie.envs.crafter import ACTIONS, STATE_FIELDS, CrafterEnv
from reverie.losses.dreamer import lambda_returns
from reverie.pipeline.config import DreamerConfig, legacy_overrides

# the action each reward is paid for
REWARDED_ACTION = {"do": "do", "sleeping": "sleep"}


def crafter_rows(frames: int, reward: str, *, size: int = 32, seed: int = 0) -> TensorDict:
    """``frames`` random-policy Crafter transitions laid out as the replay stores them.

    ``("next", "reward")`` is the known reward named by ``reward`` (see the module docstring).
    """
    if reward not in REWARDED_ACTION:
        raise ValueError(f"Unknown reward {reward!r}; allowed: {', '.join(REWARDED_ACTION)}.")
    torch.manual_seed(seed)
    env = CrafterEnv(size=size, length=500, seed=seed)
    data = env.rollout(frames, RandomPolicy(env.action_spec), break_when_any_done=False)
    env.close()
    action = data.get("action")
    if reward == "do":
        paid = action[:, ACTIONS.index("do")]
    else:
        paid = data.get(("next", "state"))[:, STATE_FIELDS.index("sleeping")] > 0.5
    is_init = torch.zeros(frames, 1, dtype=torch.bool)
    is_init[0] = True
    is_init[1:] = data.get(("next", "done"))[:-1].reshape(-1, 1)
    data.set("is_init", is_init)
    data.set(("next", "reward"), paid.float().reshape(-1, 1))
    return data.select(*STORED)


def chunks(rows: TensorDict, count: int, length: int, generator=None) -> TensorDict:
    """``count`` random chunks of ``length`` consecutive rows, ``(count, length)``."""
    starts = torch.randint(0, rows.shape[0] - length, (count,), generator=generator)
    return rows[(starts[:, None] + torch.arange(length)).reshape(-1)].reshape(count, length)


@torch.no_grad()
def probe(parts: dict, rows: TensorDict, length: int, action: int) -> dict[str, float]:
    """Held-out figures of the reward head, the critic and the actor (module docstring)."""
    wm, behaviour = parts.world_model, parts.behaviour
    n = rows.shape[0] // length * length
    test = rows[:n].reshape(-1, length).clone()
    paid = test.get(("next", "reward")).reshape(-1) > 0.5
    test.set("action", test.get("action").float())
    nxt = wm(test).get("next")
    pred = nxt.get("reward").reshape(-1)
    states = nxt.select("deter", "stoch").reshape(-1)
    value = wm.two_hot(behaviour.critic(states.clone()).get("value_logits")).reshape(-1)
    imagined = parts.reward_fn(behaviour.imagine(states))
    ivalue = wm.two_hot(behaviour.critic(imagined.select("deter", "stoch")).get("value_logits"))
    discount = behaviour.gamma * imagined.get("continue")[:, 1:]
    ret = lambda_returns(imagined.get("reward")[:, 1:], ivalue, discount, behaviour.lmbda)[:, 0]
    ret = ret.reshape(-1)
    dist = parts.actor.get_dist(states.clone())
    return {
        "reward_rewarded": pred[paid].mean().item(),
        "reward_other": pred[~paid].mean().item(),
        "value_rewarded": value[paid].mean().item(),
        "value_other": value[~paid].mean().item(),
        "return_rewarded": ret[paid].mean().item(),
        "return_other": ret[~paid].mean().item(),
        "action_probability": dist.probs[:, action].mean().item(),
        "entropy": dist.entropy().mean().item(),
    }


def run(args: argparse.Namespace, name: str, overrides: list[str]) -> dict:
    """Train one variant and probe it every ``--every`` updates."""
    torch.set_num_threads(1)
    rows = crafter_rows(args.frames, args.reward, size=args.px, seed=args.seed)
    split = int(0.8 * rows.shape[0])
    train, test = rows[:split], rows[split:]
    algo = OmegaConf.structured(DreamerConfig)
    algo.size, algo.reward = args.size, "env"
    algo.batch_size, algo.batch_length = args.batch, args.length
    # the loose optimiser keys of older commands become their nodes' fields
    algo.merge_with_dotlist([o.removeprefix("algo.") for o in legacy_overrides(overrides)[0]])
    torch.manual_seed(args.seed)
    parts = build_dreamer(algo, CrafterEnv(size=args.px).action_spec, image_size=args.px)
    action = ACTIONS.index(REWARDED_ACTION[args.reward])
    generator = torch.Generator().manual_seed(args.seed)
    curve, start = [], time.perf_counter()
    for update in range(1, args.updates + 1):
        logs = dreamer_update(parts, algo, chunks(train, args.batch, args.length, generator))
        if update % args.every == 0 or update == args.updates:
            row = {"update": update, **probe(parts, test, args.length, action)}
            row["entropy_train"] = logs["train/entropy"]
            curve.append(row)
            print(name, json.dumps({k: round(v, 4) for k, v in row.items()}), flush=True)
    seconds = time.perf_counter() - start
    return {"overrides": overrides, "curve": curve, "seconds_per_update": seconds / args.updates}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reward", default="do", choices=sorted(REWARDED_ACTION))
    parser.add_argument("--frames", type=int, default=6000)
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--size", default="cpu")
    parser.add_argument("--px", type=int, default=32)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--length", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--variant", action="append", default=[], help="NAME:KEY=VALUE,...")
    parser.add_argument("--out", default="benchmarks/results/dreamer_heads.json")
    args = parser.parse_args()
    variants = {}
    for text in args.variant or ["fixed:"]:
        name, _, overrides = text.partition(":")
        variants[name] = [o for o in overrides.split(",") if o]
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = {name: pool.submit(run, args, name, o) for name, o in variants.items()}
        results = {name: job.result() for name, job in jobs.items()}
    out = Path(args.out)
    previous = json.loads(out.read_text()) if out.exists() else {}
    previous[args.reward] = {
        "command": "python benchmarks/dreamer_heads.py " + " ".join(sys.argv[1:]),
        "date": str(date.today()),
        "machine": f"{platform.machine()} CPU, {os.cpu_count()} cores; one torch thread per "
        f"variant, {args.workers} at a time",
        "budget": {"updates": args.updates, "batch": [args.batch, args.length]},
        "variants": results,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(previous, indent=2))


if __name__ == "__main__":
    main()
