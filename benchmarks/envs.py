"""Env throughput: each library's own API against the same env through reverie.

For crafter, dmc reacher 64x64 and jaco reach_site_vision, measure in one run:
- raw: steps/s of a random-action loop through the library's own API (``crafter.Env.step``;
  dm_control's ``env.step`` plus ``physics.render``; dm_control.manipulation's ``env.step``,
  whose observation holds the camera image), both dm_control ones with reverie's fast render
  settings (no shadows, no multisampling);
- reverie: steps/s of the reverie env built by the pipeline's own builders (env, transforms and
  torchrl ``Collector``) with a random policy, exactly as a recipe collects.

Rounds alternate raw and reverie so drift in the machine's speed hits both alike; the median of
the rounds is reported with the ratio reverie / raw.

    python benchmarks/envs.py                 # all three, markdown table
    python benchmarks/envs.py --envs crafter --steps 3000 --rounds 5
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from datetime import date

import numpy as np
from omegaconf import OmegaConf

import reverie  # noqa: F401  (sets MUJOCO_GL)

SIZE = 64


def raw_crafter(steps: int, seed: int) -> float:
    import crafter

    env = crafter.Env(size=(SIZE, SIZE), seed=seed)
    rng = np.random.default_rng(seed)
    env.reset()
    t = time.perf_counter()
    for _ in range(steps):
        _, _, done, _ = env.step(int(rng.integers(17)))
        if done:
            env.reset()
    return steps / (time.perf_counter() - t)


def raw_dmc(steps: int, seed: int) -> float:
    from dm_control import suite

    env = suite.load("reacher", "easy", task_kwargs={"random": seed})
    env.physics.model.vis.quality.shadowsize = 0
    env.physics.model.vis.quality.offsamples = 0
    spec = env.action_spec()
    rng = np.random.default_rng(seed)
    env.reset()
    env.physics.render(SIZE, SIZE, camera_id=0)
    t = time.perf_counter()
    for _ in range(steps):
        ts = env.step(rng.uniform(spec.minimum, spec.maximum))
        env.physics.render(SIZE, SIZE, camera_id=0)
        if ts.last():
            env.reset()
    return steps / (time.perf_counter() - t)


def raw_jaco(steps: int, seed: int) -> float:
    from dm_control import manipulation

    env = manipulation.load("reach_site_vision", seed=seed)
    # the same fast render settings as reverie's, on the MJCF model: composer recompiles the
    # physics at reset, so settings made on a compiled physics would be lost
    quality = env.task.root_entity.mjcf_model.visual.quality
    quality.shadowsize = 0
    quality.offsamples = 0
    spec = env.action_spec()
    rng = np.random.default_rng(seed)
    env.reset()
    t = time.perf_counter()
    for _ in range(steps):
        ts = env.step(rng.uniform(spec.minimum, spec.maximum))
        if ts.last():
            env.reset()
    return steps / (time.perf_counter() - t)


ENV_CFGS = {
    "crafter": {"name": "crafter", "size": SIZE},
    "dmc": {"name": "dmc", "domain": "reacher", "task": "easy", "size": SIZE},
    "jaco": {"name": "jaco", "task": "reach_site_vision"},
}
RAW = {"crafter": raw_crafter, "dmc": raw_dmc, "jaco": raw_jaco}
LABELS = {"crafter": "crafter", "dmc": "dmc reacher 64x64", "jaco": "jaco reach_site_vision"}


def through_reverie(name: str, steps: int, seed: int, frames_per_batch: int) -> float:
    from torchrl.envs.utils import RandomPolicy

    from reverie.pipeline import builders

    env_fn = builders.env_factory(OmegaConf.create(ENV_CFGS[name]), seed=seed)
    env = env_fn()
    policy = RandomPolicy(env.action_spec)
    env.close()
    collector_cfg = OmegaConf.create({"frames_per_batch": frames_per_batch, "workers": 1})
    # one warm-up batch, not timed
    collector = builders.make_collector(
        collector_cfg, [env_fn], policy, total_frames=steps + frames_per_batch, seed=seed
    )
    it = iter(collector)
    next(it)
    t, n = time.perf_counter(), 0
    for batch in it:
        n += batch.numel()
    rate = n / (time.perf_counter() - t)
    collector.shutdown()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(RAW), choices=list(RAW))
    parser.add_argument("--steps", type=int, default=2000, help="timed steps per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="alternating raw/reverie rounds")
    parser.add_argument("--frames-per-batch", type=int, default=100)
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args()

    results = []
    for name in args.envs:
        raw, rev = [], []
        steps = args.steps if name != "jaco" else max(args.steps // 3, 200)
        for r in range(args.rounds):
            raw.append(RAW[name](steps, seed=r))
            rev.append(through_reverie(name, steps, r, args.frames_per_batch))
            print(f"{name} round {r}: raw {raw[-1]:.1f}/s, reverie {rev[-1]:.1f}/s", flush=True)
        raw_m, rev_m = statistics.median(raw), statistics.median(rev)
        results.append(
            {
                "env": LABELS[name],
                "raw": raw_m,
                "reverie": rev_m,
                "ratio": rev_m / raw_m,
                "steps": steps,
                "rounds": args.rounds,
            }
        )

    print(
        f"\n{date.today()} · {platform.processor() or platform.machine()} · "
        f"{len(__import__('os').sched_getaffinity(0))} cores\n"
    )
    print("| env | raw steps/s | reverie steps/s | reverie / raw |")
    print("|---|---|---|---|")
    for r in results:
        print(f"| {r['env']} | {r['raw']:.0f} | {r['reverie']:.0f} | {r['ratio']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
