"""Soccer env throughput, with and without rendering, and how well the two state paths agree.

Measures, with a uniformly random policy (primitives drawn in advance, stepped with
``step_and_maybe_reset`` so that resets are included) on the default env (64x48 camera,
mission 1, 500-step limit):
- pixels: ``render=True`` through ``ColorBlobs`` and ``DiscretizeState`` (the pixel learner's
  path);
- rendering-free: ``render=False``, bare, and through ``DiscretizeState``;
- agreement: the share of steps on which the discrete state from the env's geometric blobs
  equals the one from ``ColorBlobs`` on the rendered pixels (one env gives both), over
  random-policy episodes (200-step limit) at several missions, with and without the keeper.

Rounds alternate the configurations so that drift in the machine's load hits all alike; the
median of the rounds is reported. Torch runs on one thread, as the recipes' collectors do.

    python benchmarks/soccer.py                   # writes benchmarks/results/soccer.json
    python benchmarks/soccer.py --steps 1000 --rounds 1 --json soccer_quick.json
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

import torch
from torchrl.envs import Compose, TransformedEnv

import reverie  # noqa: F401  (sets MUJOCO_GL)
from reverie.envs.soccer import PRIMITIVES, SoccerShootEnv
from reverie.transforms.vision import BLOB_INDEX, ColorBlobs, DiscretizeState

EYE = torch.eye(len(PRIMITIVES), dtype=torch.bool)
RESULTS = Path(__file__).parent / "results" / "soccer.json"


def build(name: str, keeper: bool, seed: int):
    if name == "pixels":
        env = SoccerShootEnv(render=True, keeper=keeper, seed=seed)
        return TransformedEnv(env, Compose(ColorBlobs(), DiscretizeState()))
    env = SoccerShootEnv(render=False, keeper=keeper, seed=seed)
    return env if name == "free_bare" else TransformedEnv(env, DiscretizeState())


def steps_per_second(env, steps: int, seed: int) -> float:
    actions = EYE[
        torch.randint(len(PRIMITIVES), (steps,), generator=torch.Generator().manual_seed(seed))
    ]
    td = env.reset()
    for a in actions[:50]:  # warm-up, not timed
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
    t = time.perf_counter()
    for a in actions:
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
    return steps / (time.perf_counter() - t)


def agreement(keeper: bool, mission: float, steps: int, seed: int) -> dict[str, float]:
    objects = ("ball", "goal", "keeper") if keeper else ("ball", "goal")
    env = TransformedEnv(
        SoccerShootEnv(render=True, keeper=keeper, mission=mission, seed=seed, time_limit=200),
        Compose(
            ColorBlobs(out_keys=["pixel_blobs"]),
            DiscretizeState(objects=objects, occluded=keeper),
            DiscretizeState(
                in_keys=["pixel_blobs"], out_keys=["pixel_state"], objects=objects, occluded=keeper
            ),
        ),
    )
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    same = visible = episodes = 0
    for a in torch.randint(len(PRIMITIVES), (steps,), generator=gen):
        td["action"] = EYE[a]
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        same += int(nxt["discrete_state"] == nxt["pixel_state"])
        blobs = nxt["blobs"]
        visible += int(blobs[BLOB_INDEX["ball_present"]] + blobs[BLOB_INDEX["goal_present"]] > 0)
        episodes += int(nxt["done"])
    return {
        "keeper": keeper,
        "mission": mission,
        "steps": steps,
        "episodes_ended": episodes,
        "agreement": same / steps,
        "ball_or_goal_in_view": visible / steps,
    }


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per measurement")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--agreement-steps", type=int, default=2000, help="per configuration")
    parser.add_argument("--json", default=str(RESULTS))
    args = parser.parse_args()
    torch.set_num_threads(1)

    load_before = load()
    configs = [(n, k) for n in ("pixels", "free_bare", "free_discrete") for k in (False, True)]
    rates: dict[tuple[str, bool], list[float]] = {c: [] for c in configs}
    for r in range(args.rounds):
        for name, keeper in configs:
            env = build(name, keeper, seed=r)
            steps = args.steps if name != "pixels" else max(args.steps // 4, 200)
            rates[(name, keeper)].append(steps_per_second(env, steps, seed=r))
            env.close()
            print(
                f"round {r} {name} keeper={keeper}: {rates[(name, keeper)][-1]:.0f}/s", flush=True
            )
    agree = [
        agreement(keeper, mission, args.agreement_steps, seed=11)
        for keeper in (False, True)
        for mission in (0.0, 0.5, 1.0)
    ]
    for a in agree:
        print(
            f"agreement keeper={a['keeper']} mission={a['mission']}: {100 * a['agreement']:.2f}% "
            f"({a['episodes_ended']} episodes ended, ball or goal in view "
            f"{100 * a['ball_or_goal_in_view']:.0f}% of steps)",
            flush=True,
        )
    results = {
        "date": str(date.today()),
        "machine": f"{platform.machine()}, {len(os.sched_getaffinity(0))} cores, no GPU",
        "torch_threads": 1,
        "load_average_before": load_before,
        "load_average_after": load(),
        "steps_per_second": [
            {
                "config": name,
                "keeper": keeper,
                "median": statistics.median(rates[(name, keeper)]),
                "rounds": rates[(name, keeper)],
            }
            for name, keeper in configs
        ],
        "agreement": agree,
    }
    print(f"\n{results['date']} · {results['machine']} · load {load_before} -> {load()}\n")
    print("| config | keeper | steps/s |")
    print("|---|---|---|")
    for row in results["steps_per_second"]:
        print(f"| {row['config']} | {row['keeper']} | {row['median']:.0f} |")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    with open(args.json, "w") as f:
        json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
