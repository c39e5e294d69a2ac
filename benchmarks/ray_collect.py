"""Crafter DQN collection: 2 Ray workers against one local worker, in one run (issue 14, item 6).

Both collectors are built by ``builders.make_collector`` from the same config node but for
``backend`` and ``workers``, with the recipe ``dqn_crafter_cpu``'s policy (a depth-16 conv
encoder and a 128-unit Q head, epsilon-greedy) on 64 px Crafter worlds of 1000 steps. Measured:
- Ray's start-up (``ray.init`` of a local Ray) and the Ray collector's (its actors);
- frames/s of collection alone, from the first batch to the last, with the weights sent to
  every worker before each batch (the Ray collector does that itself);
- the cost of one weight update: ``send_weights`` to both workers, timed alone;
- the machine's load average before and after, since the cores may be shared.

The learner process uses one torch thread, as the recipes do (``threads=1``), and so does each
Ray actor (Ray gives an actor of one CPU one thread).

Rounds alternate local and Ray so drift in the machine's speed hits both alike; medians are
reported.

    python benchmarks/ray_collect.py --frames 3000 --rounds 3
    python benchmarks/ray_collect.py --sync benchmarks/results/ray_sync.json  # sync cost only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from datetime import date
from pathlib import Path

from omegaconf import OmegaConf

import reverie  # noqa: F401  (sets MUJOCO_GL)
from reverie.pipeline import builders
from reverie.pipeline.config import CollectorConfig

ENV = {"name": "crafter", "size": 64, "length": 1000}
RECIPES = Path(reverie.__file__).parent / "recipes"


def dqn_policy(env):
    algo = OmegaConf.load(RECIPES / "algo" / "dqn.yaml")
    algo.pop("defaults")
    algo.depth, algo.hidden = 16, 128  # recipe dqn_crafter_cpu
    return builders.make_dqn(algo, env)[1]


def collect(backend: str, workers: int, policy, frames: int, batch: int, seed: int) -> dict:
    cfg = OmegaConf.structured(
        CollectorConfig(frames_per_batch=batch, workers=workers, backend=backend)
    )
    fns = [builders.env_factory(ENV, seed=seed + i) for i in range(workers)]
    t0 = time.perf_counter()
    collector = builders.make_collector(cfg, fns, policy, total_frames=frames + batch, seed=seed)
    built = time.perf_counter() - t0
    sync = []
    if backend == "ray":
        for _ in range(10):
            t = time.perf_counter()
            collector.send_weights()
            sync.append(time.perf_counter() - t)
    batches = iter(collector)
    next(batches)  # the first batch holds the envs' start-up: not counted
    t = time.perf_counter()
    n = sum(data.numel() for data in batches)
    elapsed = time.perf_counter() - t
    collector.shutdown()
    out = {"fps": n / elapsed, "frames": n, "start_s": built}
    if sync:
        out["sync_ms"] = 1000 * statistics.median(sync)
    return out


def sync_costs(out: str) -> None:
    """Time one weight update per policy: DQN's two sizes to 2 workers, Dreamer's to 1."""
    from reverie.algos import dreamer
    from reverie.pipeline.cli import compose_run_config

    env = builders.make_env(ENV, seed=0)
    algo = OmegaConf.load(RECIPES / "algo" / "dqn.yaml")
    algo.pop("defaults")
    cases = [("dqn_crafter (64 px)", builders.make_dqn(algo, env)[1], 2, [ENV] * 2)]
    cases.append(("dqn_crafter_cpu (64 px)", dqn_policy(env), 2, [ENV] * 2))
    for size, px in [("tiny", 32), ("cpu", 64)]:
        cfg = compose_run_config(["recipe=dreamer_crafter", f"algo.size={size}", f"env.size={px}"])
        probe = dreamer.make_eval_env(cfg)
        parts = dreamer.build_dreamer(cfg.algo, probe.action_spec, image_size=px)
        fns = dreamer.collect_env_factories(cfg, parts.world_model, 1)[:1]  # with the primer
        cases.append((f"dreamer size={size} ({px} px)", parts.policy, 1, fns))
    rows = []
    for name, policy, workers, env_cfg in cases:
        cfg = OmegaConf.structured(
            CollectorConfig(frames_per_batch=64, workers=workers, backend="ray")
        )
        if isinstance(env_cfg[0], dict):  # env configs: one factory per worker
            fns = [builders.env_factory(e, seed=i) for i, e in enumerate(env_cfg)]
        else:
            fns = env_cfg
        collector = builders.make_collector(cfg, fns, policy, total_frames=64)
        times = []
        for _ in range(10):
            t = time.perf_counter()
            collector.send_weights()
            times.append(time.perf_counter() - t)
        collector.shutdown()
        params = sum(p.numel() for p in policy.parameters())
        rows.append({"policy": name, "parameters": params, "workers": workers})
        rows[-1]["sync_ms"] = 1000 * statistics.median(times)
        print(f"| {name} | {params} | {workers} | {rows[-1]['sync_ms']:.1f} |")
    Path(out).write_text(json.dumps({"date": str(date.today()), "rows": rows}, indent=2) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000, help="frames timed per round")
    parser.add_argument("--batch", type=int, default=100, help="frames per batch")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/results/ray_collect.json")
    parser.add_argument(
        "--sync", metavar="OUT", help="only time one weight update per policy, into OUT"
    )
    args = parser.parse_args()

    import ray
    import torch

    torch.set_num_threads(1)  # as the recipes run (threads=1); each Ray actor has one CPU too
    if args.sync:
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
        sync_costs(args.sync)
        ray.shutdown()
        return
    load_before = os.getloadavg()
    t = time.perf_counter()
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    ray_start = time.perf_counter() - t
    env = builders.make_env(ENV, seed=0)
    policy = dqn_policy(env)
    params = sum(p.numel() for p in policy.parameters())
    rounds = {"local_1": [], "ray_2": []}
    for r in range(args.rounds):
        rounds["local_1"].append(collect("local", 1, policy, args.frames, args.batch, 10 * r))
        rounds["ray_2"].append(collect("ray", 2, policy, args.frames, args.batch, 10 * r))
        print(f"round {r}: " + ", ".join(f"{k} {v[-1]['fps']:.0f} fps" for k, v in rounds.items()))
    ray.shutdown()

    def median(key: str, field: str) -> float:
        return statistics.median(x[field] for x in rounds[key])

    result = {
        "date": str(date.today()),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "env": ENV,
        "policy_parameters": params,
        "frames_per_round": args.frames,
        "frames_per_batch": args.batch,
        "ray_start_s": ray_start,
        "rounds": rounds,
        "local_1_fps": median("local_1", "fps"),
        "ray_2_fps": median("ray_2", "fps"),
        "ray_collector_start_s": median("ray_2", "start_s"),
        "weight_sync_ms": median("ray_2", "sync_ms"),
    }
    result["speedup"] = result["ray_2_fps"] / result["local_1_fps"]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"| collector | frames/s |\n|---|---|\n| local, 1 worker | {result['local_1_fps']:.0f} |\n"
        f"| Ray, 2 workers | {result['ray_2_fps']:.0f} ({result['speedup']:.2f}x) |\n"
        f"Ray start-up {ray_start:.1f} s, Ray collector start {result['ray_collector_start_s']:.1f}"
        f" s, weight update {result['weight_sync_ms']:.1f} ms to 2 workers ({params} parameters);"
        f" load {load_before[0]:.2f} before, {result['load_after'][0]:.2f} after"
    )


if __name__ == "__main__":
    main()
