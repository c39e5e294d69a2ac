"""Which VAE settings give a latent space that locates what the goal images show (any task).

Takes a finished RIG run (its config and its replay of uint8 frames) and trains fresh VAEs on
those stored frames, one per setting, with the recipe's own ``fit_vae`` (KL warm-up over the
first half, the collapse guard), for ``--steps`` steps each. Each VAE, and the run's own
trained one, then goes through ``rig_diagnose.goal_space_probe``: whether the latent distance
orders stored frames by the true distance of what they show (``achieved_goal``: reacher's
fingertip, Jaco's hand), how well the latents locate it (5-NN R², the nearest latent
neighbour's true error), and how often a frame within the success threshold of a goal is
nearer in latent space than one beyond three times it. The raw pixels go through the same
probe first, as the reference of what the frames themselves locate.

A setting is a space-separated list of ``algo`` keys (``latent_dim=8 beta=0.1``); without
any, only the raw pixels and the run's own VAE are probed. The frames'
size is the run's: settings cannot change ``env.size``. This checks the representation alone,
without a policy; a setting that locates the hand here is worth a training run.

    python benchmarks/rig_goal_space.py RUN_DIR --steps 3000 --setting "latent_dim=16"
    python benchmarks/rig_goal_space.py RUN_DIR --pixel-blur 8 --setting "vae_isometry=1000"

``--pixel-blur SIGMA`` adds the raw pixels seen through a Gaussian blur of SIGMA pixels: the
distance that ``vae_isometry`` holds the latents to. On reacher every row also orders the
frames near each goal by pose (``pose_local``, :func:`rig_diagnose.pose_local_order`): a
fingertip's neighbourhood mixes both elbow branches, and a goal image shows one pose.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import platform
import sys
import time
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf, open_dict
from tensordict import TensorDict

from reverie.algos.rig import build_vae, build_vae_loss, fit_vae_with
from reverie.modules.vae import GaussianBlur, as_float
from reverie.pipeline import builders
from reverie.pipeline.checkpoint import load_checkpoint
from reverie.pipeline.config import RIGConfig

sys.path.insert(0, str(Path(__file__).parent))
from rig_diagnose import (  # noqa: E402
    is_reacher,
    load_replay,
    pose_local_order,
    probe_codes,
    sample_codes,
)


def parse_setting(text: str) -> dict[str, object]:
    """``"latent_dim=8 beta=0.1"`` -> ``{"latent_dim": 8, "beta": 0.1}`` (YAML values)."""
    items = text.split()
    for item in items:
        key, sep, _ = item.partition("=")
        if not sep or not key:
            raise ValueError(f"a setting is KEY=VALUE items, got {item!r} in {text!r}.")
    return OmegaConf.to_container(OmegaConf.from_dotlist(items))


def with_setting(cfg, setting: dict):
    """A copy of a run's config with ``setting``'s ``algo`` keys set.

    A key the run's config lacks but RIG's schema has (a run saved before it existed) is
    allowed; any other unknown key raises ``KeyError``.
    """
    cfg = copy.deepcopy(cfg)
    known = set(cfg.algo) | {f.name for f in dataclasses.fields(RIGConfig)}
    for key, value in setting.items():
        if key not in known:
            raise KeyError(f"unknown algo key {key!r} in setting {setting}.")
        with open_dict(cfg.algo):
            cfg.algo[key] = value
    return cfg


def fresh_vae(cfg, seed: int) -> tuple:
    """A freshly seeded VAE of ``cfg``'s size, with its loss and its optimiser."""
    torch.manual_seed(seed)
    vae = build_vae(cfg)
    loss = build_vae_loss(cfg.algo, vae)
    return vae, loss, vae.track(builders.make_optimizer(cfg.algo.vae_optim, vae.parameters()))


def train_setting(cfg, replay: TensorDict, setting: dict, steps: int, seed: int) -> tuple:
    """A fresh VAE with ``setting``'s ``algo`` keys, fitted to the stored frames."""
    cfg = with_setting(cfg, setting)
    algo = cfg.algo
    vae, loss, optim = fresh_vae(cfg, seed)
    gen = torch.Generator().manual_seed(seed)

    def images(n: int) -> TensorDict:
        rows = torch.randint(len(replay), (n,), generator=gen)
        return TensorDict(pixels=replay["pixels"][rows], batch_size=[n])

    t = time.perf_counter()
    fit = fit_vae_with(algo, loss, optim, images, steps, beta=float(algo.beta), warmup=True)
    vae.eval()
    info = {"active_dims": int(fit["active"]), "restarts": int(fit["restarts"])}
    # the guard's measure: a setting without the guard still says what it would have seen
    info["spread_max"] = round(float(fit["spread"].max()), 4)
    info["beta_end"] = float(fit["beta"])
    info["train_s"] = round(time.perf_counter() - t, 1)
    return vae, info


def blurred_pixels_probe(
    replay: TensorDict, sigma: float, seed: int, threshold: float, pose: bool = False
) -> dict:
    """The probe's figures for the raw pixels seen through a Gaussian blur of ``sigma`` px.

    The reference for ``vae_isometry``: the distance its latents are held to.
    """
    rows, _ = sample_codes(None, replay, seed)
    images = GaussianBlur(sigma)(as_float(replay["pixels"][rows]))
    return codes_probe(images.flatten(1), rows, replay, threshold, pose)


def space_probe(vae, replay: TensorDict, seed: int, threshold: float, pose: bool) -> dict:
    """:func:`rig_diagnose.goal_space_probe`, plus :func:`pose_local_order` with ``pose``."""
    rows, z = sample_codes(vae, replay, seed)
    return codes_probe(z, rows, replay, threshold, pose)


def codes_probe(z, rows, replay: TensorDict, threshold: float, pose: bool) -> dict:
    """The probe's figures for codes ``z`` of the stored ``rows``; reacher's pose order too."""
    out = probe_codes(z, replay["achieved_goal"][rows].float(), threshold)
    if pose:
        out["pose_local"] = pose_local_order(z, replay["state"][rows][:, :2].float())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--setting", action="append", default=None, help="algo KEY=VALUE ...")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--probe-seed", type=int, default=999)
    parser.add_argument(
        "--first", type=int, default=0,
        help="train the fresh VAEs on the replay's first N frames only (0: all), e.g. the "
        "frames a run pretrains on; the probe still reads the whole replay",
    )  # fmt: skip
    parser.add_argument(
        "--pixel-blur", type=float, action="append", default=[],
        help="also probe the raw pixels through a Gaussian blur of this many pixels",
    )  # fmt: skip
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}.")
    if args.first < 0:
        parser.error(f"--first must be >= 0 (0: every frame), got {args.first}.")
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.run)
    cfg = OmegaConf.create(ckpt["config"])
    threshold = float(cfg.algo.success_threshold)
    replay = load_replay(args.run, ckpt)
    own = build_vae(cfg)
    if own is None:
        raise SystemExit(f"{args.run} is a state run: it has no VAE to probe.")
    own.load_state_dict(ckpt["vae"])
    own.eval()
    # reacher's joints order the frames near a goal by pose (what a goal image shows)
    pose = is_reacher(cfg)
    rows = [{"setting": "raw pixels"}, {"setting": "the run's own VAE"}]
    for row, vae in zip(rows, (None, own)):
        row["goal_space"] = space_probe(vae, replay, args.probe_seed, threshold, pose)
        print(json.dumps(row), flush=True)
    for sigma in args.pixel_blur:
        probe = blurred_pixels_probe(replay, sigma, args.probe_seed, threshold, pose)
        rows.append({"setting": f"raw pixels, blur {sigma:g} px", "goal_space": probe})
        print(json.dumps(rows[-1]), flush=True)
    write(args, cfg, ckpt, rows)
    fit_on = replay[: args.first] if args.first else replay
    for text in args.setting or []:
        vae, info = train_setting(cfg, fit_on, parse_setting(text), args.steps, args.seed)
        probe = space_probe(vae, replay, args.probe_seed, threshold, pose)
        rows.append({"setting": text, "steps": args.steps, **info, "goal_space": probe})
        print(json.dumps(rows[-1]), flush=True)
        write(args, cfg, ckpt, rows)


def write(args, cfg, ckpt: dict, rows: list[dict]) -> None:
    """Rewrite ``--json`` (if given) with every row so far."""
    if not args.json:
        return
    payload = {
        "command": " ".join(["python", Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
        "date": str(date.today()),
        "machine": f"{platform.machine()} CPU, 1 torch thread",
        "run": {"env": OmegaConf.to_container(cfg.env), "frames": int(ckpt["frames"])},
        "budget": {
            "vae_steps": args.steps,
            "vae_frames": args.first or "all",
            "probe_frames": rows[0]["goal_space"]["frames"],
        },
        "rows": rows,
    }
    Path(args.json).write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
