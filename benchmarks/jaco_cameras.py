"""Which Jaco camera gives RIG a goal space: the goal-space probe on each camera's goal images.

RIG on Jaco ends farther from its goals than a random policy (BENCHMARKS.md), and the
goal-space probe found why: on the task's ``front_close`` camera the latent distance does not
order frames by where the hand is (rank correlation 0.06) on a run's own frames. This check
compares cameras before any training run. For each
``--camera`` (the task's own, or one of ``reverie.envs.jaco.CAMERAS``) it draws ``--frames``
goal images of the ``rig_jaco`` recipe's env (random arm configurations with the hand in the
reach workspace), each with the hand's position, and passes them through
``rig_diagnose.goal_space_probe``:

- the raw pixels, as the reference of what the frames themselves locate;
- a fresh VAE per ``--setting`` (``algo`` keys of the recipe, e.g. ``"latent_dim=8 beta=0.05"``),
  trained on the same frames with the recipe's own ``fit_vae`` (KL warm-up, the collapse guard)
  for ``--steps`` steps.

It reports, per camera and code, the nearest latent neighbour's true error of the hand, the
5-NN R² of each coordinate, the rank correlation of code distance against true distance, and
how often a frame within the success threshold of a goal is nearer in the code than one beyond
three times it. The frames are goal images, so every camera sees the same arm poses (the same
seed draws the same configurations).

    MUJOCO_GL=egl python benchmarks/jaco_cameras.py --camera front_close steep overhead
        --setting "latent_dim=4 beta=0.5" --setting "latent_dim=8 beta=0.05" --steps 2000

(one command line).
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from datetime import date
from pathlib import Path

import torch
from tensordict import TensorDict

from reverie.envs import make_env
from reverie.envs.jaco import CAMERAS
from reverie.pipeline.cli import compose_run_config

sys.path.insert(0, str(Path(__file__).parent))
from rig_diagnose import goal_space_probe  # noqa: E402
from rig_goal_space import parse_setting, train_setting  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "jaco_cameras.json"
MACHINE = "2-core x86_64 CPU, no GPU"


def goal_frames(cfg, camera: str, frames: int, seed: int) -> TensorDict:
    """``frames`` goal images of ``cfg``'s Jaco env seen by ``camera``, and the hand's position.

    Returns a TensorDict with ``pixels`` (uint8) and ``achieved_goal`` (the goal's pinch site),
    the two keys the goal-space probe reads.
    """
    env = make_env(
        "jaco", task=cfg.env.task, size=int(cfg.env.size), camera=camera, goals=True, seed=seed
    )
    pixels, where = [], []
    for _ in range(frames):
        td = env.reset()
        pixels.append(td["goal", "pixels"])
        where.append(td["goal", "state"])
    env.close()
    return TensorDict(
        pixels=torch.stack(pixels), achieved_goal=torch.stack(where), batch_size=[frames]
    )


def main() -> None:
    """Probe each camera's goal images on the raw pixels and on a fresh VAE per setting."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--camera", nargs="+", default=["front_close", *CAMERAS])
    parser.add_argument("--setting", action="append", default=None, help="algo KEY=VALUE ...")
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--probe-seed", type=int, default=999)
    parser.add_argument("--json", type=Path, default=RESULTS)
    parser.add_argument("overrides", nargs="*", help="recipe overrides, e.g. env.size=64")
    args = parser.parse_args()
    if args.frames < 300 or args.steps < 1:
        parser.error(f"--frames must be >= 300 and --steps >= 1, got {args.frames}, {args.steps}.")
    torch.set_num_threads(1)
    cfg = compose_run_config(["recipe=rig_jaco", *args.overrides])
    threshold = float(cfg.algo.success_threshold)
    settings = args.setting or []
    out = {
        "command": " ".join(["python", *map(shlex.quote, sys.argv)]),
        "date": date.today().isoformat(),
        "machine": f"{MACHINE} ({platform.machine()})",
        "budget": {
            "frames": args.frames,
            "vae_steps": args.steps,
            "size": int(cfg.env.size),
            "frames_are": "goal images of rig_jaco's env, the same arm poses for every camera",
        },
        "cameras": {},
    }
    for camera in args.camera:
        t = time.perf_counter()
        frames = goal_frames(cfg, camera, args.frames, args.seed)
        rows = {
            "raw pixels": {"goal_space": goal_space_probe(None, frames, args.probe_seed, threshold)}
        }
        print(camera, "raw pixels", json.dumps(rows["raw pixels"]), flush=True)
        for text in settings:
            vae, info = train_setting(cfg, frames, parse_setting(text), args.steps, args.seed)
            rows[text] = {
                **info,
                "goal_space": goal_space_probe(vae, frames, args.probe_seed, threshold),
            }
            print(camera, text, json.dumps(rows[text]), flush=True)
        rows["seconds"] = round(time.perf_counter() - t, 1)
        out["cameras"][camera] = rows
        out["summary"] = {
            f"{cam}/{code}": {
                "nearest_error_m": [row["goal_space"]["nearest_latent_goal_error_m"]],
                "rank_correlation": [row["goal_space"]["rank_correlation_median"]],
                "close_preferred": [row["goal_space"]["close_preferred_median"]],
            }
            for cam, codes in out["cameras"].items()
            for code, row in codes.items()
            if code != "seconds"
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps(out, indent=2))
        tmp.replace(args.json)


if __name__ == "__main__":
    main()
