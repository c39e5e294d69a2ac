"""What a finished RIG-family run learned: its goal space on any task, joint by joint on reacher.

For each run folder (its last checkpoint, its config and its replay):

- **Goal-space probe** (latent runs, any task, e.g. Jaco): whether the latent distance orders
  stored frames by the true distance of what they show (``goal_space_probe``).

On Visual Reacher also:

- **Latent probes** (latent runs only): the VAE's latent means of 3000 stored frames, and how
  well they locate each joint: the R² of a 5-nearest-neighbour regression (in latent space) of
  cos and sin of the shoulder and the wrist, on held-out frames; the fingertip error of the
  nearest latent neighbour; and each joint's weight in the latent distance, the median latent
  distance between two frames where that joint moved by 0.15-0.3 rad and the other by less
  than 0.05 rad; and the **wrist profile**: for pairs of frames with the same shoulder angle
  (within 0.15 rad), the median latent distance per band of wrist error, and the rank
  correlation of the two. A reward that pays for the wrist must keep growing with its error;
  one that flattens or falls past some error cannot pull a far-off wrist back. And where the
  prior's imagined goals fall: how far a prior draw is from the nearest stored frame's latent,
  and how often that frame has the wrist folded (``prior_goals_nearest``). And how evenly goals
  drawn from replay would cover the poses (``replay_goal_coverage``): the total variation to
  uniform over an 8 x 8 grid of the two joint angles, and the folded share, for frames drawn
  uniformly and with Skew-Fit's weights (``algo.train_goals=skew``; alpha -1 unless the run
  sets it), on the same codes.
- **Greedy endings**: 24 goals (the env's own goal images, a seed apart from the run's
  evaluation), the deterministic actor, 50 steps; where each episode ends: its final distance,
  the share of episodes that end with the wrist folded against its limit (|wrist| > 2.6 rad;
  the limit is 2.79), how many of those goals fold the other way, and the median shoulder and
  wrist errors of the rest.
- **Actions**: the share of the last 3000 replay actions at the bounds (|a| > 0.95).

Runs made by ``reverie train`` (``build_rig_agent``'s envs), not ``rig_ceiling.py``'s views.

    python benchmarks/rig_diagnose.py RUN_DIR [RUN_DIR ...] --json RESULTS.json
    python benchmarks/rig_diagnose.py RUN_DIR ... --coverage -0.5 -1 --json RESULTS.json

``--coverage ALPHA ...`` runs only the replay-goal coverage, at each alpha given.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from reverie.algos.rig import build_rig_agent, build_td3, build_vae
from reverie.data.goal_pools import intrinsic_dimension, knn_radius, skew_weights
from reverie.modules.vae import VAE
from reverie.pipeline.checkpoint import load_checkpoint
from reverie.pipeline.config import choice

WRIST_FOLDED = 2.6  # rad; reacher's wrist is limited to +-160 degrees (2.79 rad)


PROBE_FRAMES = 3000  # stored frames each probe encodes


def load_replay(run_dir: Path, ckpt: dict) -> TensorDict:
    """The run's stored transitions: its replay's filled rows.

    A buffer larger than the run holds unwritten rows past its frames.
    """
    replay = TensorDict.load_memmap(run_dir / "buffer")
    return replay[: min(len(replay), int(ckpt["frames"]))]


def sample_codes(vae: VAE | None, replay: TensorDict, seed: int) -> tuple[torch.Tensor, ...]:
    """``PROBE_FRAMES`` random stored rows and their codes.

    The codes are the VAE's latent means, or with ``vae=None`` the flattened raw pixels (what
    the images themselves tell apart).
    """
    gen = torch.Generator().manual_seed(seed)
    rows = torch.randperm(len(replay), generator=gen)[:PROBE_FRAMES]
    if vae is None:
        return rows, replay["pixels"][rows].flatten(1).float() / 255
    with torch.no_grad():
        return rows, torch.cat([vae.encode(replay["pixels"][part])[0] for part in rows.split(500)])


def _neighbours(z: torch.Tensor) -> tuple[slice, slice, torch.Tensor]:
    """The first two thirds of the codes fit, the rest test: each test code's 5 nearest."""
    n = len(z)
    fit, test = slice(0, 2 * n // 3), slice(2 * n // 3, n)
    return fit, test, torch.cdist(z[test], z[fit]).topk(5, largest=False).indices


def _knn_r2(y: torch.Tensor, fit: slice, test: slice, near: torch.Tensor) -> torch.Tensor:
    """The R² of each column of ``y`` predicted by its 5 nearest codes' mean."""
    pred = y[fit][near].mean(1)
    return 1 - ((pred - y[test]) ** 2).mean(0) / y[test].var(0)


def latent_probes(rows: torch.Tensor, z: torch.Tensor, replay: TensorDict) -> dict:
    """How well the latent means ``z`` of stored ``rows`` locate each joint and the fingertip."""
    q = replay["state"][rows][:, :2]
    target = torch.stack([q[:, 0].cos(), q[:, 0].sin(), q[:, 1].cos(), q[:, 1].sin()], -1)
    tip = replay["achieved_goal"][rows]
    fit, test, near = _neighbours(z)
    r2 = _knn_r2(target, fit, test, near)
    tip_error = (tip[fit][near[:, 0]] - tip[test]).norm(dim=-1).median()
    names = ("shoulder_cos", "shoulder_sin", "wrist_cos", "wrist_sin")
    # each joint's share of the latent distance: pairs of frames where one joint moved by
    # 0.15-0.3 rad and the other by under 0.05 rad
    delta = torch.remainder(q[:, None] - q[None] + math.pi, 2 * math.pi) - math.pi
    moved, still = (delta.abs() > 0.15) & (delta.abs() < 0.3), delta.abs() < 0.05
    gap = torch.cdist(z, z)
    sensitivity = {}
    for j, name in enumerate(("shoulder", "wrist")):
        pairs = moved[..., j] & still[..., 1 - j]
        sensitivity[name] = round(float(gap[pairs].median()), 3) if pairs.any() else None
        sensitivity[f"{name}_pairs"] = int(pairs.sum()) // 2
    return {
        "wrist_profile": wrist_profile(z, q),
        "knn_r2": {n: round(float(v), 3) for n, v in zip(names, r2)},
        "nearest_latent_fingertip_error_m": round(float(tip_error), 4),
        "latent_distance_for_one_joint_moved_0.15_to_0.3_rad": sensitivity,
        "prior_goals": prior_goals_nearest(z, q[:, 1], seed=0),
    }


WRIST_LIMIT = 2.79  # rad, reacher's wrist range is +-160 degrees


def replay_goal_coverage(
    z: torch.Tensor, q: torch.Tensor, alpha: float, neighbours: int = 10, bins: int = 8
) -> dict:
    """How evenly goals drawn from stored frames (codes ``z``, joints ``q``) cover the poses.

    For uniform draws and for :func:`skew_weights` at ``alpha`` (kNN radii among the same
    codes): the total variation distance between the draws' share of each cell of a
    ``bins`` x ``bins`` grid of (shoulder, wrist) and the uniform share, and the share with
    the wrist folded (uniform poses: 7 %).
    """
    shoulder = torch.remainder(q[:, 0] + math.pi, 2 * math.pi) / (2 * math.pi)
    wrist = ((q[:, 1] + WRIST_LIMIT) / (2 * WRIST_LIMIT)).clamp(0, 1 - 1e-6)
    cell = (shoulder * bins).long().clamp_max(bins - 1) * bins + (wrist * bins).long()
    radii = knn_radius(z, z, neighbours + 1)[:, 1:]
    dimension = intrinsic_dimension(radii)
    folded = (q[:, 1].abs() > FOLDED_RAD).double()
    out = {"latent_intrinsic_dimension": round(dimension, 2), "alpha": alpha}
    for name, a in (("uniform", 0.0), ("skewed", alpha)):
        w = skew_weights(radii[:, -1].double(), dimension, a)
        share = torch.zeros(bins * bins, dtype=w.dtype).index_add_(0, cell, w)
        out[name] = {
            "tv_to_uniform_poses": round(float((share - 1 / bins**2).abs().sum() / 2), 3),
            "folded_share": round(float((w * folded).sum()), 3),
        }
    return out


FOLDED_RAD = 2.6  # |wrist| beyond this is folded against the limit (2.79 rad)


def prior_goals_nearest(z: torch.Tensor, wrist: torch.Tensor, seed: int, draws: int = 2000) -> dict:
    """Where RIG's imagined goals fall among the stored frames' latents ``z`` (N, D).

    ``draws`` goals from the prior N(0, I): the median latent distance to the nearest stored
    frame, beside the median distance between neighbouring frames, and the share of those
    nearest frames with the wrist folded (``|wrist| > FOLDED_RAD``), beside the stored frames'
    own share. A prior goal far from every frame is rewarded by the frame nearest it.
    """
    gen = torch.Generator().manual_seed(seed)
    prior = torch.randn(draws, z.shape[-1], generator=gen)
    gap = torch.cdist(prior, z).min(1)
    sub = z[:1000]
    neighbours = torch.cdist(sub, sub).fill_diagonal_(float("inf")).min(1).values
    folded = wrist.abs() > FOLDED_RAD
    return {
        "prior_to_nearest_frame_median": round(float(gap.values.median()), 3),
        "frame_to_nearest_frame_median": round(float(neighbours.median()), 3),
        "nearest_frames_folded_share": round(float(folded[gap.indices].float().mean()), 3),
        "stored_frames_folded_share": round(float(folded.float().mean()), 3),
    }


WRIST_BANDS = ((0.0, 0.25), (0.25, 0.5), (0.5, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 2.5), (2.5, 4.0))


def goal_space_probe(vae: VAE | None, replay: TensorDict, seed: int, threshold: float) -> dict:
    """Whether the latent distance orders stored frames by the true distance of what they show.

    Any task: ``achieved_goal`` is what the goal images show (reacher's fingertip, Jaco's
    hand). Of 3000 stored frames, 200 serve in turn as the goal; for each, the rank correlation
    over the other frames of latent distance against true distance, and the chance that a frame
    within ``threshold`` of the goal is nearer in latent space than one beyond 3 ``threshold``
    (1: the latent reward always prefers the reached frame; 0.5: it cannot tell them apart).
    Near the goal, where a reached goal is told from a near miss: the rank correlation among
    the frames within 2 ``threshold`` (``local_rank_correlation``), and the chance that a frame
    within ``threshold``/2 is nearer in latent space than one between 1 and 2 ``threshold``
    (``near_preferred``).
    Also the 5-nearest-neighbour R² of each goal coordinate from the latents (held-out frames)
    and the true error of the nearest latent neighbour, beside the frames' own spread. With
    ``vae=None`` the flattened raw pixels stand for the latents: the reference of what the
    images themselves locate.
    """
    rows, z = sample_codes(vae, replay, seed)
    return probe_codes(z, replay["achieved_goal"][rows].float(), threshold)


def probe_codes(z: torch.Tensor, g: torch.Tensor, threshold: float, goals: int = 200) -> dict:
    """:func:`goal_space_probe`'s figures for codes ``z`` (N, D) of frames showing ``g`` (N, G).

    The first two thirds of the rows fit the nearest-neighbour regression, the rest test it;
    the first ``goals`` rows serve as goals.
    """
    n = len(z)
    fit, test, near = _neighbours(z)
    r2 = _knn_r2(g, fit, test, near)
    true, latent = torch.cdist(g, g), torch.cdist(z, z)
    corr, prefer, local, hits = [], [], [], []
    for k in range(min(goals, n)):
        others = torch.ones(n, dtype=torch.bool)
        others[k] = False
        t, d = true[k, others], latent[k, others]
        corr.append(float(torch.corrcoef(torch.stack([_ranks(t), _ranks(d)]))[0, 1]))
        close, far = d[t < threshold], d[t > 3 * threshold]
        if len(close) and len(far):
            prefer.append(float((close[:, None] < far[None]).float().mean()))
        # near the goal: the order among frames within 2 thresholds, and whether a frame
        # within half the threshold beats one between 1 and 2 thresholds (the reward's precision)
        inside = t < 2 * threshold
        if int(inside.sum()) >= 10:
            pair = torch.stack([_ranks(t[inside]), _ranks(d[inside])])
            local.append(float(torch.corrcoef(pair)[0, 1]))
        hit, miss = d[t < threshold / 2], d[(t >= threshold) & (t < 2 * threshold)]
        if len(hit) and len(miss):
            hits.append(float((hit[:, None] < miss[None]).float().mean()))

    median = _median
    pairs = torch.triu_indices(min(n, 300), min(n, 300), 1).unbind()
    return {
        "frames": n,
        "goal_spread_median_m": round(float(true[pairs].median()), 4),
        "knn_r2": [round(float(v), 3) for v in r2],
        "nearest_latent_goal_error_m": round(
            float((g[fit][near[:, 0]] - g[test]).norm(dim=-1).median()), 4
        ),
        "rank_correlation_median": median(corr),
        "close_preferred_median": median(prefer),
        "close_preferred_goals": len(prefer),
        "local_rank_correlation_median": median(local),
        "near_preferred_median": median(hits),
        "near_preferred_goals": len(hits),
        "threshold_m": threshold,
    }


def _median(values: list[float]) -> float | None:
    """The upper median of ``values``, to 3 decimals (``None`` for none)."""
    return round(sorted(values)[len(values) // 2], 3) if values else None


def is_reacher(cfg) -> bool:
    """Whether a run's config is dm_control reacher (whose joints the pose probes read)."""
    return cfg.env.name == "dmc" and cfg.env.get("domain", "reacher") == "reacher"


def _ranks(x: torch.Tensor) -> torch.Tensor:
    return x.argsort().argsort().float()


def pose_local_order(
    z: torch.Tensor, q: torch.Tensor, radius: float = 0.5, goals: int = 200
) -> dict:
    """How well codes ``z`` order the frames near a goal by their pose (joints ``q``), on reacher.

    The fingertip's neighbourhood mixes poses (the two elbow branches, any shoulder angle near
    the base); a goal image shows one pose. For each of the first ``goals`` frames, among the
    frames whose pose lies within ``radius`` rad of it (the norm of the two wrapped joint
    errors): the rank correlation of code distance against pose distance, and the chance that a
    frame within ``radius``/4 is nearer in code than one beyond ``radius``/2. Over all frames, the
    code distance's profile: its median in each band of :data:`POSE_BANDS` over its median in
    the last (how much of the distance's range lies near the goal).
    """
    corr, prefer, errors, distances = [], [], [], []
    for g in range(min(goals, len(q))):
        delta = torch.remainder(q - q[g] + math.pi, 2 * math.pi) - math.pi
        pose = delta.norm(dim=-1)
        code = (z - z[g]).norm(dim=-1)
        errors.append(pose)
        distances.append(code)
        inside = pose < radius
        inside[g] = False
        if int(inside.sum()) < 10:
            continue
        t, d = pose[inside], code[inside]
        corr.append(float(torch.corrcoef(torch.stack([_ranks(t), _ranks(d)]))[0, 1]))
        hit, miss = d[t < radius / 4], d[t >= radius / 2]
        if len(hit) and len(miss):
            prefer.append(float((hit[:, None] < miss[None]).float().mean()))

    median = _median
    # the distance's shape: its median per band of pose error, over its median beyond the last
    # band's start (a squared distance such as pixel MSE has this profile squared)
    error, distance = torch.cat(errors), torch.cat(distances)
    far = distance[error >= POSE_BANDS[-1][0]].median()
    profile = {}
    for low, high in POSE_BANDS:
        band = (error > 0) & (error >= low) & (error < high)
        if band.any():
            profile[f"{low}-{high}"] = round(float(distance[band].median() / far), 3)
    return {
        "radius_rad": radius,
        "rank_correlation_median": median(corr),
        "near_preferred_median": median(prefer),
        "goals": len(corr),
        "distance_by_pose_error_over_far": profile,
    }


#: bands of pose error (rad) for :func:`pose_local_order`'s profile; the last is "far"
POSE_BANDS = ((0.0, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 0.8), (0.8, 1.6), (1.6, 10.0))


def wrist_profile(z: torch.Tensor, q: torch.Tensor, goals: int = 300) -> dict:
    """The latent distance against the wrist error, between frames of the same shoulder angle.

    Each of the first ``goals`` frames is a goal; the frames whose shoulder is within 0.15 rad
    of its shoulder are compared with it.
    """
    errors, distances, rank_corr = [], [], []
    for g in range(min(goals, len(q))):
        delta = torch.remainder(q - q[g] + math.pi, 2 * math.pi) - math.pi
        same = delta[:, 0].abs() < 0.15
        same[g] = False
        if int(same.sum()) < 20:
            continue
        error, distance = delta[same, 1].abs(), (z[same] - z[g]).norm(dim=-1)
        errors.append(error)
        distances.append(distance)
        pair = torch.stack([_ranks(error), _ranks(distance)])
        rank_corr.append(float(torch.corrcoef(pair)[0, 1]))
    error, distance = torch.cat(errors), torch.cat(distances)
    bands = {}
    for low, high in WRIST_BANDS:
        inside = (error >= low) & (error < high)
        if inside.any():
            bands[f"{low}-{high}"] = round(float(distance[inside].median()), 3)
    return {
        "median_latent_distance_by_wrist_error_rad": bands,
        "rank_correlation_median": round(sorted(rank_corr)[len(rank_corr) // 2], 3),
        "goals": len(rank_corr),
    }


def greedy_endings(cfg, vae, ckpt: dict, episodes: int, seed: int) -> dict:
    """Where the deterministic actor's episodes end, joint by joint."""
    env, keys, _ = build_rig_agent(cfg, vae, seed=seed, eval_mode=True)
    td3 = build_td3(cfg.algo, env, keys)
    td3.loss.load_state_dict(ckpt["loss"])
    base = env.base_env if hasattr(env, "base_env") else env
    env.set_seed(seed)
    ends = []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(episodes):
            ro = env.rollout(cfg.eval_max_steps, td3.actor, break_when_any_done=True)
            last = ro[-1]["next"]
            goal = torch.as_tensor(base.goal_sampler.qpos[0][:2], dtype=torch.float32)
            q = last["state"][:2]
            shoulder = float(torch.remainder(q[0] - goal[0] + math.pi, 2 * math.pi) - math.pi)
            distance = float((last["achieved_goal"] - last["goal", "state"]).norm())
            ends.append((distance, float(q[1]), float(goal[1]), abs(shoulder)))
    env.close()
    folded = [e for e in ends if abs(e[1]) > WRIST_FOLDED]
    rest = [e for e in ends if abs(e[1]) <= WRIST_FOLDED]

    def median(values):
        values = sorted(values)
        return round(values[len(values) // 2], 3) if values else None

    return {
        "episodes": episodes,
        "final_distance_mean": round(sum(e[0] for e in ends) / len(ends), 4),
        "success": sum(e[0] < cfg.algo.success_threshold for e in ends) / len(ends),
        "wrist_folded_share": len(folded) / len(ends),
        "folded_with_goal_on_the_other_side": sum(e[1] * e[2] < 0 for e in folded),
        "others_wrist_error_median_rad": median([abs(e[1] - e[2]) for e in rest]),
        "others_shoulder_error_median_rad": median([e[3] for e in rest]),
    }


def diagnose(run_dir: Path, episodes: int, seed: int) -> dict:
    """All three checks for one run folder."""
    ckpt = load_checkpoint(run_dir)
    cfg = OmegaConf.create(ckpt["config"])
    algo = cfg.algo
    replay = load_replay(run_dir, ckpt)
    vae = build_vae(cfg)
    out: dict = {
        "run": "/".join(run_dir.parts[-3:]),
        "frames": int(ckpt["frames"]),
        "reward": choice(algo.reward),
    }
    reacher = is_reacher(cfg)
    if vae is not None:
        vae.load_state_dict(ckpt["vae"])
        vae.eval()
        rows, z = sample_codes(vae, replay, seed)  # one encoding for both probes
        goal = replay["achieved_goal"][rows].float()
        out["goal_space"] = probe_codes(z, goal, float(algo.success_threshold))
        if reacher:
            out["latent"] = latent_probes(rows, z, replay)
            alpha = float(algo.get("goal_skew", -1.0)) or -1.0
            q = replay["state"][rows][:, :2]
            out["latent"]["replay_goals"] = replay_goal_coverage(z, q, alpha)
    if reacher:
        out["endings"] = greedy_endings(cfg, vae, ckpt, episodes, seed)
    actions = replay["action"][-3000:]
    out["replay_actions_saturated"] = round(float((actions.abs() > 0.95).float().mean()), 3)
    return out


def coverage_only(run_dir: Path, alphas: list[float], seed: int) -> dict:
    """:func:`replay_goal_coverage` alone, at each of ``alphas``, for a reacher run folder."""
    ckpt = load_checkpoint(run_dir)
    cfg = OmegaConf.create(ckpt["config"])
    replay = load_replay(run_dir, ckpt)
    vae = build_vae(cfg)
    vae.load_state_dict(ckpt["vae"])
    vae.eval()
    rows, z = sample_codes(vae, replay, seed)
    q = replay["state"][rows][:, :2]
    return {
        "run": "/".join(run_dir.parts[-3:]),
        "frames": int(ckpt["frames"]),
        "replay_goals": [replay_goal_coverage(z, q, a) for a in alphas],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--seed", type=int, default=999)
    parser.add_argument("--json", default=None)
    parser.add_argument("--coverage", type=float, nargs="+", default=None, metavar="ALPHA")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = []
    for run_dir in args.runs:
        if args.coverage:
            results.append(coverage_only(run_dir, args.coverage, args.seed))
        else:
            results.append(diagnose(run_dir, args.episodes, args.seed))
        print(json.dumps(results[-1]), flush=True)
    if args.json:
        payload = {
            "command": " ".join(["python", Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
            "date": str(date.today()),
            "runs": results,
        }
        Path(args.json).write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
