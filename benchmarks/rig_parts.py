"""Paired timings of three RIG parts on a finished run's replay and VAE (reacher or any task).

Each part is timed against what it replaced or adds to, in one process, the two interleaved
in rounds so that a change of load hits both alike:

- ``vae_step``: one VAE fine-tuning step (VAELoss forward, backward, Adam) at the run's batch,
  without and with the isometry term (``algo.vae_isometry``, at the run's weight and blur, or
  100 and 8 px if the run had it off);
- ``skew_refit``: one refit of :class:`SkewedGoalPool` on every stored row (the kNN radii
  against a 4096-row reference and the intrinsic dimension), beside one VAE round of
  ``algo.vae_steps`` isometry steps, which it follows in a run;
- ``pixel_mse_relabel``: one batch's relabelling with the pixel-MSE reward, each rollout goal
  decoded per row (as before the memo) against once per VAE version (``GoalRelabel``'s memo),
  at the relabelling fractions ``[0.5, 0.5, 0, 0]`` and replay goals (one goal per episode).
  The memo is filled first (every stored episode's goal decoded once, ``memo_fill_s``), then
  timed warm; ``memo_amortised_ms`` adds the fill spread over one VAE version's updates.

    python benchmarks/rig_parts.py RUN_DIR --rounds 5 --json benchmarks/results/rig_parts.json
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import sys
import time
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from reverie.algos.rig import LATENT_VERSION, build_vae
from reverie.data.goal_pools import SkewedGoalPool
from reverie.losses.vae import VAELoss
from reverie.pipeline.checkpoint import load_checkpoint
from reverie.transforms.goals import GoalRelabel

sys.path.insert(0, str(Path(__file__).parent))
from rig_diagnose import load_replay  # noqa: E402

COLUMNS = (
    "pixels", "latent", LATENT_VERSION, "goal", "index", ("collector", "traj_ids"),
    ("next", "pixels"), ("next", "latent"), ("next", LATENT_VERSION), ("next", "goal"),
    ("next", "done"), ("next", "terminated"), ("next", "truncated"), ("next", "reward"),
)  # fmt: skip


def timed(fn, repeats: int) -> float:
    """Median seconds of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def vae_steps(vae, replay: TensorDict, algo, rounds: int, steps: int) -> dict:
    """Seconds per VAE step without and with the isometry term, interleaved ``rounds`` times."""
    weight = float(algo.get("vae_isometry", 0.0)) or 100.0
    blur = float(algo.get("vae_isometry_blur", 8.0))
    losses = {
        "plain": VAELoss(vae, beta=float(algo.beta)),
        "isometry": VAELoss(vae, beta=float(algo.beta), isometry=weight, isometry_blur=blur),
    }
    optim = torch.optim.Adam(vae.parameters(), lr=1e-4)
    gen = torch.Generator().manual_seed(0)
    batch = int(algo.vae_batch_size)

    def step(loss) -> None:
        rows = torch.randint(len(replay), (batch,), generator=gen)
        out = loss(TensorDict(pixels=replay["pixels"][rows], batch_size=[batch]))
        optim.zero_grad()
        out["loss_vae"].backward()
        optim.step()

    per = {name: [] for name in losses}
    for _ in range(rounds):
        for name, loss in losses.items():
            per[name].append(timed(lambda loss=loss: step(loss), steps))
    out = {f"{name}_ms": round(1e3 * statistics.median(v), 2) for name, v in per.items()}
    out["isometry_over_plain"] = round(out["isometry_ms"] / out["plain_ms"], 3)
    out.update(batch=batch, isometry=weight, isometry_blur=blur, steps_per_round=steps)
    return out


def skew_refit(vae, replay: TensorDict, algo, rounds: int, vae_step_ms: float) -> dict:
    """Seconds per :class:`SkewedGoalPool` refit on every stored row, beside a VAE round."""
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(len(replay)))
    rb.extend(replay.select("pixels", "latent").to_tensordict())
    pool = SkewedGoalPool(
        rb, vae, alpha=float(algo.get("goal_skew", -1.0)), seed=0,
        neighbours=int(algo.get("goal_skew_neighbours", 10)),
    )  # fmt: skip

    def refit() -> None:
        pool._version = None  # as after a VAE round
        pool.weights()

    seconds = timed(refit, rounds)
    vae_round_s = vae_step_ms / 1e3 * int(algo.vae_steps)
    return {
        "rows": len(replay),
        "refit_s": round(seconds, 3),
        "dimension": round(float(pool.dimension), 3),
        "vae_round_s": round(vae_round_s, 3),
        "refit_over_vae_round": round(seconds / vae_round_s, 3),
        "vae_every_frames": int(algo.vae_every),
    }


def pixel_mse_relabel(vae, replay: TensorDict, algo, rounds: int, batches: int) -> dict:
    """Seconds per pixel-MSE relabelled batch, rollout goals decoded per row against memoised."""
    rows = replay[: min(len(replay), 20000)].select(*COLUMNS).to_tensordict()
    # the run's goals are one per episode, as collected with replay goals
    # every stored latent is current: no encoder pass in either way of relabelling
    vae.version = int(rows[LATENT_VERSION].max()) + 1
    rows[LATENT_VERSION] = torch.full_like(rows[LATENT_VERSION], vae.version)
    rows[("next", LATENT_VERSION)] = torch.full_like(rows[LATENT_VERSION], vae.version)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(len(rows)), batch_size=128)
    relabel = GoalRelabel(
        vae, fractions=[0.5, 0.5, 0.0, 0.0], reward="pixel_mse", cache=True,
        version_key=LATENT_VERSION, generator=torch.Generator().manual_seed(0),
    )  # fmt: skip
    rb.append_transform(relabel)
    relabel.attach(rb)
    rb.extend(rows)
    memo = relabel._rollout_images

    def per_row(goals: torch.Tensor) -> torch.Tensor:  # the relabelling before the memo
        relabel.decoded += len(goals)
        return vae.decode(goals)

    # the memo fills once per VAE version: every stored episode's goal decoded once
    goals = torch.unique(rows["goal", "latent"], dim=0)
    t = time.perf_counter()
    memo(goals)
    fill_s = time.perf_counter() - t
    per = {"per_row": [], "memo": []}
    decoded = {}
    for _ in range(rounds):
        for name, fn in (("per_row", per_row), ("memo", memo)):
            relabel._rollout_images = fn
            before = relabel.decoded
            per[name].append(timed(rb.sample, batches))
            decoded[name] = (relabel.decoded - before) / batches
    relabel._rollout_images = memo
    out = {f"{name}_ms": round(1e3 * statistics.median(v), 2) for name, v in per.items()}
    out["memo_over_per_row"] = round(out["memo_ms"] / out["per_row_ms"], 3)
    out["decodings_per_batch"] = {k: round(v, 1) for k, v in decoded.items()}
    # a VAE version lasts vae_every env steps, at utd updates each
    updates = int(algo.vae_every) * float(algo.get("utd", 1.0))
    out["memo_fill_s"] = round(fill_s, 3)
    out["memo_amortised_ms"] = round(out["memo_ms"] + 1e3 * fill_s / updates, 2)
    out["memo_amortised_over_per_row"] = round(out["memo_amortised_ms"] / out["per_row_ms"], 3)
    out.update(batch=128, stored_rows=len(rows), episode_goals=len(goals), updates_per_vae=updates)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="a finished RIG-family run (its replay, its VAE)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds per part")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}.")
    torch.set_num_threads(args.threads)
    ckpt = load_checkpoint(args.run)
    cfg = OmegaConf.create(ckpt["config"])
    vae = build_vae(cfg)
    if vae is None:
        raise SystemExit(f"{args.run} is a state run: it has no VAE to time.")
    vae.load_state_dict(ckpt["vae"])
    replay = load_replay(args.run, ckpt)
    load = os.getloadavg()[0]
    # the steps train a copy: the run's VAE stays the one its cached latents came from
    parts = {"vae_step": vae_steps(copy.deepcopy(vae), replay, cfg.algo, args.rounds, steps=20)}
    print(json.dumps(parts), flush=True)
    step_ms = parts["vae_step"]["isometry_ms"]
    parts["skew_refit"] = skew_refit(vae, replay, cfg.algo, args.rounds, step_ms)
    print(json.dumps(parts["skew_refit"]), flush=True)
    with torch.no_grad():
        relabel = pixel_mse_relabel(vae, replay, cfg.algo, args.rounds, batches=10)
    parts["pixel_mse_relabel"] = relabel
    print(json.dumps(parts["pixel_mse_relabel"]), flush=True)
    payload = {
        "command": " ".join(["python", Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
        "date": str(date.today()),
        "machine": f"{platform.machine()} CPU, {os.cpu_count()} cores, {args.threads} torch thread",
        "load_average_1min": [round(load, 2), round(os.getloadavg()[0], 2)],
        "run": {"env": OmegaConf.to_container(cfg.env), "frames": int(ckpt["frames"])},
        "parts": parts,
    }
    if args.json:
        Path(args.json).write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
