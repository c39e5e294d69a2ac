"""Seconds per world-model plus behaviour update: Reverie's Dreamer against torchrl's blocks.

Each measurement runs in a fresh subprocess (so peak memory is its own), and the two
implementations alternate round by round, so a busy machine slows both alike. One update is:
world-model loss, backward, step; imagination of ``horizon`` steps from every posterior state;
actor and critic losses, backward, steps; slow-critic update. Both run on the same random
replay-shaped batch (uint8 64x64 pixels, 17 one-hot actions), with the same allocator settings.

- ``reverie``: :mod:`reverie.algos.dreamer`'s pieces (``build_dreamer``, plain DreamerV3),
  with the ``dreamer_crafter`` recipe's settings.
- ``reverie_ail``: the same plus Dreamer + AIL's discriminator step on expert posterior states,
  with the ``dreamer_ail_wood`` recipe's settings (a state-action discriminator).
- ``torchrl``: torchrl 0.14.1's DreamerV3 blocks and losses (benchmarks/_torchrl_dreamer.py).

torchrl's image blocks accept odd kernels only, so the like-for-like comparison uses kernel 5 for
both; Reverie's default kernel 4 is timed beside it.

    python benchmarks/dreamer_update.py --size cpu --batch 16 --length 64 --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
# glibc hands freed memory back and faults it in again on every large update; keep it
ALLOC = {
    "MALLOC_MMAP_THRESHOLD_": "4294967296",
    "MALLOC_TRIM_THRESHOLD_": "68719476736",
    "MALLOC_TOP_PAD_": "1073741824",
}


def _reverie_update(args: argparse.Namespace, kernel: int, ail: bool):
    from torchrl.data import OneHot

    from reverie.algos.dreamer import build_dreamer, dreamer_update, expert_chunks
    from reverie.pipeline.cli import compose_run_config

    sys.path.insert(0, str(HERE))
    from _torchrl_dreamer import _random_batch

    # the recipe's own settings (AIL's discriminator sees the action), then the sizes timed
    recipe = "dreamer_ail_wood" if ail else "dreamer_crafter"
    algo = compose_run_config([f"recipe={recipe}"]).algo
    algo.size, algo.kernel, algo.horizon = args.size, kernel, args.horizon
    algo.imagine_starts = args.imagine_starts or None
    algo.reward = "ail" if ail else "env"
    device = torch.device(args.device)
    parts = build_dreamer(algo, OneHot(17, dtype=torch.bool), image_size=args.image)
    parts.to(device)
    data = _random_batch(args.batch, args.length, 17, torch.Generator().manual_seed(0), args.image)
    # the training loop's very update: AIL's expert chunks are the recipe's share of the batch
    expert = None
    if ail:
        n = expert_chunks(algo) or args.batch
        expert = data[:n].clone().to(device)
        data = data[n:] if expert_chunks(algo) else data
    data = data.to(device)
    modules = [parts.world_model, parts.actor, parts.behaviour.critic]
    modules += [parts.discriminator] if ail else []
    params = sum(p.numel() for m in modules for p in m.parameters())

    def update():
        dreamer_update(parts, algo, data, expert)
        if device.type == "cuda":
            torch.cuda.synchronize()

    return update, {"params": params}


def _torchrl_update(args: argparse.Namespace, kernel: int):
    sys.path.insert(0, str(HERE))
    from _torchrl_dreamer import SIZES, build_torchrl_update

    spec = dict(SIZES[args.size], kernel=kernel)
    built, info = build_torchrl_update(
        spec, args.batch, args.length, args.horizon, device=args.device
    )

    def update():
        built()
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()

    return update, {"params": info["params"]["total"]}


def measure(args: argparse.Namespace) -> dict:
    """Build one implementation, warm it up once, time ``--updates`` updates (in this process)."""
    torch.manual_seed(0)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.impl == "torchrl":
        update, info = _torchrl_update(args, args.kernel)
    else:
        ail = args.impl == "reverie_ail"
        update, info = _reverie_update(args, args.kernel, ail)
    update()
    times = []
    for _ in range(args.updates):
        t = time.perf_counter()
        update()
        times.append(time.perf_counter() - t)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {**info, "update_s": times, "peak_rss_mb": peak}


def _child(impl: str, kernel: int, args: argparse.Namespace) -> dict:
    cmd = [sys.executable, __file__, "--child", "--impl", impl, "--kernel", str(kernel)]
    cmd += ["--size", args.size, "--batch", str(args.batch), "--length", str(args.length)]
    cmd += ["--horizon", str(args.horizon), "--updates", str(args.updates)]
    cmd += ["--threads", str(args.threads), "--image", str(args.image)]
    cmd += ["--imagine-starts", str(args.imagine_starts), "--device", args.device]
    out = subprocess.run(
        cmd, capture_output=True, text=True, env={**os.environ, **ALLOC}, check=False
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", default="cpu")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--length", type=int, default=64)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--updates", type=int, default=3, help="timed updates per subprocess")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds")
    parser.add_argument("--threads", type=int, default=0, help="torch threads; 0: default")
    parser.add_argument("--impl", default="reverie")
    parser.add_argument("--kernel", type=int, default=5)
    parser.add_argument("--image", type=int, default=64, help="image size (torchrl's: 64 only)")
    parser.add_argument("--imagine-starts", type=int, default=0, help="0: every posterior state")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args)))
        return

    variants = [("torchrl", 5), ("reverie", 5), ("reverie", 4), ("reverie_ail", 4)]
    if args.image != 64 or args.imagine_starts:  # torchrl's blocks: 64 px, every start
        variants = [("reverie", 4), ("reverie_ail", 4)]
    runs: dict[str, list[dict]] = {f"{i} k{k}": [] for i, k in variants}
    for r in range(args.rounds):
        for impl, kernel in variants:
            result = _child(impl, kernel, args)
            runs[f"{impl} k{kernel}"].append(result)
            times = ", ".join(f"{t:.2f}" for t in result["update_s"])
            print(f"round {r}: {impl} kernel {kernel}: {times} s", flush=True)
    summary = {}
    for name, results in runs.items():
        times = [t for res in results for t in res["update_s"]]
        summary[name] = {
            "median_s": statistics.median(times),
            "min_s": min(times),
            "updates": len(times),
            "peak_rss_mb": max(res["peak_rss_mb"] for res in results),
            "params": results[0]["params"],
        }
    base = summary["torchrl k5"]["median_s"] if "torchrl k5" in summary else None
    print(f"\n{date.today()} · {platform.node() or 'this machine'} · {os.cpu_count()} CPUs")
    print(f"size {args.size}, batch {args.batch}x{args.length}, horizon {args.horizon}, ")
    print(f"{args.image} px, imagine_starts {args.imagine_starts or 'all'}, {args.device}\n")
    print("| update | params | median s | min s | peak RSS (MB) | torchrl / this |")
    print("|---|---|---|---|---|---|")
    for name, s in summary.items():
        ratio = base / s["median_s"] if base else float("nan")
        print(
            f"| {name} | {s['params'] / 1e6:.2f}M | {s['median_s']:.2f} | {s['min_s']:.2f} "
            f"| {s['peak_rss_mb']:.0f} | {ratio:.2f}x |"
        )
    name = f"dreamer_update_{args.size}_{args.batch}x{args.length}"
    if args.image != 64 or args.imagine_starts or args.device != "cpu":
        name += f"_{args.image}px_s{args.imagine_starts}_{args.device.replace(':', '')}"
    out = HERE / "results" / f"{name}.json"
    out.parent.mkdir(exist_ok=True)
    record = {"date": str(date.today()), "args": vars(args), "summary": summary, "runs": runs}
    out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
