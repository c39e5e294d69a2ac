"""Seconds per state computation: DiscretizeState's one-step path against its batched path.

``step_arrays`` computes one env's state on Python floats when it gets one blob vector (the
path the tabular loop takes every primitive step) and on numpy arrays for a batch. Both run
here on the same real blob vectors of the soccer env (uniformly random primitives, mission 0.5),
the one-step path on each vector, the batched path on each vector as a batch of one.

    python benchmarks/discretize_step.py --design wide_near --steps 2000
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import date

import numpy as np
import soccer_ceiling

from reverie.pipeline import builders
from reverie.transforms.vision import DiscretizeState


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--design", default="wide_near")
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    design = soccer_ceiling.design_of(args.design, [], [])
    env = builders.make_env({**design["env"], "mission": 0.5}, seed=0)
    td, blobs = env.reset(), []
    for _ in range(args.steps):
        td = env.rand_step(td)
        blobs.append(td["next", "blobs"].numpy().copy())
        td = env.reset() if td["next", "done"].item() else td["next"]
    env.close()
    states = DiscretizeState(**design["state"])
    key, out = states.in_keys[0], states.out_keys[0]
    memory = {}
    if states.needs_memory:  # the first step's memory, as a reset writes it
        memory[states.memory_key] = states.reset_memory(blobs[0])
    timings, results = {}, {}
    for name, shape in (("one step", lambda b: b), ("batched", lambda b: b[None])):
        previous = {k: v if name == "one step" else v[None] for k, v in memory.items()}
        found = []
        start = time.perf_counter()
        for b in blobs:
            arrays = {key: shape(b)}
            states.step_arrays(previous, arrays)
            previous = arrays
            found.append(int(np.asarray(arrays[out]).reshape(-1)[0]))
        timings[name] = (time.perf_counter() - start) / len(blobs)
        results[name] = found
    same = np.mean(np.array(results["one step"]) == np.array(results["batched"]))
    print(f"{date.today()} · {platform.machine()} · design {args.design}, {len(blobs)} steps")
    for name, t in timings.items():
        print(f"| {name} | {t * 1e6:.1f} µs |")
    print(
        f"batched / one step: {timings['batched'] / timings['one step']:.1f}x; "
        f"same state: {same:.3f}"
    )


if __name__ == "__main__":
    main()
