"""Milliseconds per batch of ``multi_step``: its vector pass against a loop over the windows.

The tabular loop turns every collected batch (with the windows held from the batch before)
into n-step transitions with :func:`reverie.losses.tabular_q.multi_step`. Until 2026-12-18 it
walked each window in Python (``loop_multi_step`` below, kept here as the baseline); it now
extends every window by one step per pass. Both run here, in the same process, on the same
random batches (episodes end with probability ``--done``), and the script checks that they
agree bitwise before it times them.

    python benchmarks/multi_step.py --length 10 --steps 8 30 200 --repeats 200
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from datetime import date

import torch
from tensordict import TensorDict

from reverie.losses.tabular_q import multi_step


def loop_multi_step(data: TensorDict, *, gamma: float, n_steps: int) -> TensorDict:
    """The windows one at a time, as ``multi_step`` computed them before the vector pass."""
    nxt = data.get("next")
    length = data.shape[0]
    done = nxt.get("done").reshape(length).tolist()
    reward = nxt.get("reward").reshape(length)
    last, steps, summed = [], [], torch.zeros_like(reward)
    for t in range(length):
        k, total = 1, reward[t].clone()
        while k < n_steps and t + k < length and not done[t + k - 1]:
            total = total + gamma**k * reward[t + k]
            k += 1
        last.append(t + k - 1)
        steps.append(k)
        summed[t] = total
    out = data.clone(False)
    shifted = nxt[torch.tensor(last)]
    shifted.set("reward", summed.reshape(nxt.get("reward").shape))
    out.set("next", shifted)
    out.set("steps_to_next_obs", torch.tensor(steps).reshape(length, 1))
    return out


def batch(length: int, p_done: float, generator: torch.Generator) -> TensorDict:
    """Random transitions of the tabular loop's shape: a state index, a reward, end flags."""
    done = torch.rand(length, 1, generator=generator) < p_done
    return TensorDict(
        {
            "discrete_state": torch.randint(0, 1000, (length, 1), generator=generator),
            "action": torch.randint(0, 2, (length, 7), generator=generator).bool(),
            "next": {
                "discrete_state": torch.randint(0, 1000, (length, 1), generator=generator),
                "reward": torch.rand(length, 1, generator=generator),
                "done": done,
                "terminated": done,
            },
        },
        [length],
    )


def timed(fn, batches: list[TensorDict], n_steps: int) -> float:
    """Median milliseconds of ``fn`` over the batches."""
    times = []
    for td in batches:
        t0 = time.perf_counter()
        fn(td, gamma=0.95, n_steps=n_steps)
        times.append(1000 * (time.perf_counter() - t0))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--length", type=int, default=10, help="actions per collected batch (the recipe's)"
    )
    parser.add_argument("--steps", type=int, nargs="+", default=[8, 30, 200])
    parser.add_argument("--repeats", type=int, default=200, help="batches per timing")
    parser.add_argument("--done", type=float, default=0.02, help="chance a step ends a trial")
    args = parser.parse_args()
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(0)
    rows = {}
    for n in args.steps:
        # the windows the loop holds back: a batch plus n - 1 transitions of the one before
        batches = [batch(args.length + n - 1, args.done, generator) for _ in range(args.repeats)]
        for td in batches:
            fast, slow = (
                multi_step(td, gamma=0.95, n_steps=n),
                loop_multi_step(td, gamma=0.95, n_steps=n),
            )
            if not (fast == slow).all():
                raise SystemExit(f"the two paths disagree at n_steps={n}")
        loop_ms, vector_ms = timed(loop_multi_step, batches, n), timed(multi_step, batches, n)
        rows[n] = {"loop_ms": loop_ms, "vector_ms": vector_ms, "ratio": vector_ms / loop_ms}
        print(
            f"n_steps={n:4d} (batch {args.length + n - 1}): loop {loop_ms:.2f} ms, "
            f"vector {vector_ms:.2f} ms, vector/loop {vector_ms / loop_ms:.3f}"
        )
    print(json.dumps({"date": str(date.today()), "machine": platform.machine(), "rows": rows}))


if __name__ == "__main__":
    main()
