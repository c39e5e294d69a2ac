"""What the RIG actor sees, against how well TD3 can reach goals from it (a ceiling check).

Every view trains the ``oracle_reacher`` recipe: true goals (the fingertip's x, y), the true
distance as reward, goal-conditioned TD3 at 1 update per env step. Only the actor's and critic's
observation changes:

- ``state``: the suite's state (joint angles, the hidden task target's offset, velocities), the
  oracle as it is;
- ``position``: the two joint angles only, no velocity (what one image can show);
- ``pose``: cos and sin of the two joint angles, 4 numbers: a smooth 4-D code of the pose, the
  shape a good 4-D VAE latent could have;
- ``latent``: the latent mean of the current frame under a frozen VAE, pretrained as the RIG
  recipe pretrains it (``algo.explore_frames`` random-policy frames, ``algo.vae_pretrain_steps``
  steps of ``fit_vae`` with KL warm-up). ``--vae KEY=VALUE`` sets its ``algo`` keys
  (``latent_dim``, ``beta``, ``vae_depth``...) or, with a dot, any key (``env.size=64``);
  several ``--vae`` give several latent views.

``rig_image_goals`` is RIG itself (``rig_reacher``: latents, latent goals, the latent-distance
reward, the VAE trained in the loop, the ``--vae`` keys) with the oracle's goals: every
episode's goal is the latent of the env's own goal image (a reachable pose), never a prior
draw, and replay relabels with rollout and future goals only (0.5 / 0.5).

``pose_goal`` asks for the exact pose, as a goal image does: the actor sees ``pose``, the goal
is the goal pose's cos and sin, and the reward is minus the distance between the two codes
(replay relabels in that space), so either elbow branch no longer reaches the goal. Its
evaluation's ``final_distance`` is in those units; the fingertip's distance of the same greedy
episodes is measured afterwards (``fingertip_distance`` in the results).

Two views cross the actor's input with the goal space, to tell which half of RIG costs what:

- ``latent_pose_goal``: the actor sees the frozen VAE's latent (as ``latent``), with the goal,
  reward and relabelling of ``pose_goal``;
- ``pose_latent_goal``: RIG as ``rig_image_goals`` (latent goals, the latent-distance reward,
  the VAE trained in the loop), but the actor and critic read the pose code in place of the
  current frame's latent.

If a view fails where ``pose`` succeeds, what is missing is in the representation, not in the
task or the learner. It goes through ``train_rig``'s ``agent`` seam, with public transforms.

``--task jaco`` runs the views that do not read reacher's joints (``state``, ``latent``,
``rig_image_goals``; all three unless ``--views`` names some) on ``rig_jaco``: its oracle is
that recipe on true states with the true distance as the reward and rollout and future goals
(as ``rig_reacher.py --task jaco`` runs it), and its RIG is the recipe itself.

    python benchmarks/rig_ceiling.py --seeds 0 --frames 15000 --views state position pose latent \
        --vae latent_dim=4,beta=0.5 --vae latent_dim=8,beta=0.05
"""

from __future__ import annotations

import argparse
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
from torchrl.data import Unbounded
from torchrl.envs import Compose, Transform
from torchrl.envs.utils import RandomPolicy

from reverie.algos.rig import (
    GOAL_STATE,
    build_rig_agent,
    build_vae,
    build_vae_loss,
    fit_vae,
    train_rig,
)
from reverie.modules.vae import VAE
from reverie.pipeline import builders
from reverie.pipeline.recorder import MetricsCSV
from reverie.transforms.latent import VAEEncode

sys.path.insert(0, str(Path(__file__).parent))
from rig_reacher import final_eval, task_methods  # noqa: E402

VIEWS = (
    "state",
    "position",
    "pose",
    "latent",
    "rig_image_goals",
    "pose_goal",
    "latent_pose_goal",
    "pose_latent_goal",
)
LATENT_VIEWS = ("latent", "rig_image_goals", "latent_pose_goal", "pose_latent_goal")
POSE_GOAL_VIEWS = ("pose_goal", "latent_pose_goal")


def _recipe(task: str, method: str) -> list[str]:
    """``rig_reacher.py``'s recipe and overrides of ``method`` on ``task``, as overrides."""
    recipe, overrides = task_methods(task)[method]
    return [f"recipe={recipe}", *overrides]


#: task -> (the oracle's recipe and overrides, RIG's, the views it can run)
TASKS = {
    task: (_recipe(task, "oracle"), _recipe(task, "rig"), views)
    for task, views in (("reacher", VIEWS), ("jaco", ("state", "latent", "rig_image_goals")))
}


class PoseView(Transform):
    """Write a view of the suite's ``state`` (the joint angles, or their cos and sin) as ``pose``.

    Args:
        position: the slice of ``state`` that holds the joint angles.
        trig: write ``cos`` and ``sin`` of the angles instead of the angles.
    """

    def __init__(self, position: slice, *, trig: bool):
        super().__init__(in_keys=["state"], out_keys=["pose"])
        self.position, self.trig = position, trig

    def _apply_transform(self, state: torch.Tensor) -> torch.Tensor:
        q = state[..., self.position]
        return torch.cat([q.cos(), q.sin()], -1) if self.trig else q.clone()

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        """Add the ``pose`` entry's spec."""
        width = self.position.stop - self.position.start
        shape = (*observation_spec["state"].shape[:-1], width * (2 if self.trig else 1))
        observation_spec["pose"] = Unbounded(shape=shape, dtype=torch.float32)
        return observation_spec


class PoseGoal(Transform):
    """Make the goal the goal pose's code, cos and sin of its joint angles.

    ``achieved_goal`` and ``("goal", "state")`` become the codes of the current and the goal
    angles; the fingertip goal moves to ``fingertip`` and ``("goal", "fingertip")``.

    Args:
        env: the reacher env with goals (its ``goal_sampler.qpos`` holds each goal's angles).
    """

    def __init__(self, env):
        keys = ["achieved_goal", ("goal", "state")]
        super().__init__(in_keys=keys, out_keys=keys)
        self.env = env
        self.position = env.state_slices["position"]

    def _call(self, tensordict):
        q = tensordict["state"][..., self.position]
        goal = torch.as_tensor(self.env.goal_sampler.qpos[:, self.position], dtype=q.dtype)
        goal = goal.reshape(q.shape)
        tensordict["fingertip"] = tensordict["achieved_goal"]
        tensordict["goal", "fingertip"] = tensordict["goal", "state"]
        tensordict["achieved_goal"] = torch.cat([q.cos(), q.sin()], -1)
        tensordict["goal", "state"] = torch.cat([goal.cos(), goal.sin()], -1)
        return tensordict

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        """The goal entries take the pose code's width; the fingertip entries keep theirs."""
        width = 2 * (self.position.stop - self.position.start)
        batch = observation_spec["state"].shape[:-1]
        observation_spec["fingertip"] = observation_spec["achieved_goal"].clone()
        observation_spec["goal", "fingertip"] = observation_spec["goal", "state"].clone()
        for key in self.in_keys:
            observation_spec[key] = Unbounded(shape=(*batch, width), dtype=torch.float32)
        return observation_spec


def fingertip_distance(cfg, run_dir: Path, agent, episodes: int = 8) -> list[float]:
    """The fingertip's final distance in greedy episodes of a ``pose_goal`` run's actor."""
    from torchrl.envs import ExplorationType, set_exploration_type

    from reverie.algos.rig import build_td3
    from reverie.pipeline.checkpoint import load_checkpoint
    from reverie.pipeline.evaluate import eval_seed

    env, keys, _ = agent(cfg, None, seed=eval_seed(cfg.seed), eval_mode=True)
    td3 = build_td3(cfg.algo, env, keys)
    td3.loss.load_state_dict(load_checkpoint(run_dir)["loss"])
    env.set_seed(cfg.seed + 7)  # the run's own evaluation goals
    out = []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(episodes):
            last = env.rollout(cfg.eval_max_steps, td3.actor, break_when_any_done=True)[-1]
            out.append(
                float((last["next", "fingertip"] - last["next", "goal", "fingertip"]).norm())
            )
    env.close()
    return out


def compose(overrides: list[str]):
    """The run config of ``overrides``, composed as ``reverie train`` composes it."""
    from reverie.pipeline.cli import compose_run_config

    return compose_run_config(overrides)


def pretrain_vae(cfg, seed: int) -> tuple[VAE, dict]:
    """A VAE pretrained as RIG pretrains it, on random-policy frames of the run's env."""
    algo = cfg.algo
    env = builders.make_env(cfg.env, seed=seed)
    torch.manual_seed(seed)
    frames = []
    while sum(len(f) for f in frames) < algo.explore_frames:
        ro = env.rollout(cfg.eval_max_steps, RandomPolicy(env.full_action_spec["action"]))
        frames.append(ro["next", "pixels"])
    env.close()
    pixels = torch.cat(frames)[: algo.explore_frames]
    # the views train the oracle's recipe, which has no VAE of its own: RIG's, of its keys
    vae = build_vae(OmegaConf.merge(cfg, {"algo": {"reward": "latent"}}))
    fit = fit_vae(
        build_vae_loss(algo, vae),
        builders.make_optimizer(algo.vae_optim, vae.parameters()),
        lambda n: TensorDict(pixels=pixels[torch.randint(len(pixels), (n,))], batch_size=[n]),
        algo.vae_pretrain_steps,
        beta=algo.beta,
        batch_size=algo.vae_batch_size,
        warmup=True,
        threshold=algo.collapse_threshold,
        check_every=algo.collapse_check_every,
    )
    vae.eval().requires_grad_(False)
    return vae, {
        "active_dims": fit["active"],
        "spread": [round(float(s), 3) for s in fit["spread"]],
    }


def agent_for(view: str, vae: VAE | None):
    """A ``train_rig`` agent builder whose actor sees ``view`` (true goals, true reward)."""

    def agent(cfg, live_vae, *, seed, eval_mode):
        if view == "rig_image_goals":  # the env's goal images in training too
            return build_rig_agent(cfg, live_vae, seed=seed, eval_mode=True)
        if view == "pose_latent_goal":
            env, _, sampler = build_rig_agent(cfg, live_vae, seed=seed, eval_mode=True)
            position = env.base_env.state_slices["position"]
            env = env.append_transform(PoseView(position, trig=True))
            return env, ["pose", ("goal", "latent")], sampler
        base = builders.make_env(cfg.env, seed=seed)
        if view == "latent_pose_goal":
            env = base.append_transform(Compose(VAEEncode(vae), PoseGoal(base)))
            return env, ["latent", GOAL_STATE], None
        if view == "state":
            return base, ["state", GOAL_STATE], None
        if view == "latent":
            return base.append_transform(Compose(VAEEncode(vae))), ["latent", GOAL_STATE], None
        position = base.state_slices["position"]
        env = base.append_transform(PoseView(position, trig=view != "position"))
        if view == "pose_goal":
            env = env.append_transform(PoseGoal(base))
        return env, ["pose", GOAL_STATE], None

    return agent


def run(
    view: str, vae_keys: str, seed: int, frames: int, out: Path, task: str = "reacher",
    final_goals: int = 0,
) -> dict:  # fmt: skip
    """Train one view and seed (unless its folder is finished) and read its evaluations.

    With ``final_goals`` (``rig_image_goals`` only) the last checkpoint also faces that many
    goals of ``rig_reacher.py --final-eval``'s seed.
    """
    name = f"{view}[{vae_keys}]" if view in LATENT_VIEWS else view
    name = name if task == "reacher" else f"{task}/{name}"
    folder = "".join(c if c.isalnum() or c in "._" else "_" for c in name)
    run_dir = out / folder / f"seed{seed}"
    vae_info = None
    if not (run_dir / "wall_seconds.txt").exists():
        image_goals = view in ("rig_image_goals", "pose_latent_goal")
        oracle, rig, _ = TASKS[task]
        overrides = [
            *(rig if image_goals else oracle),
            f"seed={seed}",
            f"total_frames={frames}",
            f"eval_every={max(frames // 10, 1)}",
            f"checkpoint_every={frames}",
            f"buffer.size={max(frames, 1000)}",
            "logger.progress=false",
            "logger.video=false",
            f"run_dir={run_dir}",
        ]
        if image_goals:
            overrides.append("algo.relabel=[0.5,0.5,0.0,0.0]")
        if view in LATENT_VIEWS:  # algo keys, or any dotted key (env.size=64)
            keys = [kv for kv in vae_keys.split(",") if kv]
            overrides += [kv if "." in kv.split("=")[0] else f"algo.{kv}" for kv in keys]
        cfg = compose(overrides)
        t = time.perf_counter()
        vae = None
        if view in ("latent", "latent_pose_goal"):
            vae, vae_info = pretrain_vae(cfg, seed)
        run_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(cfg, run_dir / "config.yaml")  # a run folder `reverie eval` reads
        train_rig(cfg, run_dir, agent=agent_for(view, vae))
        if view in POSE_GOAL_VIEWS:
            tips = fingertip_distance(cfg, run_dir, agent_for(view, vae))
            vae_info = {**(vae_info or {}), "fingertip_distance": tips}
        (run_dir / "wall_seconds.txt").write_text(f"{time.perf_counter() - t:.1f}\n")
        (run_dir / "vae.json").write_text(json.dumps(vae_info))
    else:
        vae_info = json.loads((run_dir / "vae.json").read_text())
    rows = MetricsCSV(run_dir / "metrics.csv").rows
    curve = [
        (int(r["frames"]), float(r["eval/final_distance"]), float(r["eval/success_rate"]))
        for r in rows
        if r.get("eval/final_distance") not in (None, "")
    ]
    wall = float((run_dir / "wall_seconds.txt").read_text())
    out = {"view": name, "seed": seed, "curve": curve, "wall_s": wall, "vae": vae_info}
    if final_goals:
        out["final_eval"] = {"goals": final_goals, **image_goals_final_eval(run_dir, final_goals)}
    return out


def image_goals_final_eval(run_dir: Path, goals: int) -> dict:
    """``rig_reacher.py --final-eval``'s figure for a ``rig_image_goals`` run: the same goals.

    The view trains RIG's own agent (only its training goals differ), so the loop's evaluation
    applies. A folder trained before the config was saved gets it from its checkpoint.
    """
    if not (run_dir / "config.yaml").exists():
        from reverie.pipeline.checkpoint import load_checkpoint

        OmegaConf.save(
            OmegaConf.create(load_checkpoint(run_dir)["config"]), run_dir / "config.yaml"
        )
    return final_eval(run_dir, goals)


def plot(runs: list[dict], path: Path) -> None:
    """Final distance against env steps, mean over seeds, one line per view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    # the pose-goal views evaluate in pose-code units, not metres: they are left out
    for view in dict.fromkeys(
        r["view"] for r in runs if r["view"].split("[")[0] not in POSE_GOAL_VIEWS
    ):
        mine = [r for r in runs if r["view"] == view]
        length = min(len(r["curve"]) for r in mine)
        steps = [mine[0]["curve"][i][0] for i in range(length)]
        mean = [statistics.mean(r["curve"][i][1] for r in mine) for i in range(length)]
        ax.plot(steps, mean, marker="o", ms=3, label=f"{view} ({len(mine)} seeds)")
    ax.axhline(0.05, color="grey", lw=0.8, ls="--", label="success (0.05 m)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("final distance to goal (m)")
    ax.set_title("Reacher: what TD3 sees, against final distance (mean over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; ``--views`` defaults to every view ``--task`` can run."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--frames", type=int, default=15000)
    parser.add_argument(
        "--views", nargs="+", default=None, choices=VIEWS, help="default: every view of --task"
    )
    parser.add_argument("--vae", action="append", default=None, help="algo keys of a latent view")
    parser.add_argument("--out", default="runs/bench_rig_ceiling")
    parser.add_argument("--results", default="benchmarks/results/rig_ceiling.json")
    parser.add_argument("--replot", action="store_true", help="only plot the results file")
    parser.add_argument("--task", default="reacher", choices=list(TASKS))
    parser.add_argument(
        "--final-eval", type=int, default=0, metavar="N",
        help="rig_image_goals only: also evaluate the last checkpoint on N goals, as "
        "rig_reacher.py --final-eval does",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.final_eval < 0:
        parser.error(f"--final-eval must be >= 0 (0: off), got {args.final_eval}.")
    if args.final_eval and set(args.views or []) != {"rig_image_goals"}:
        parser.error(
            f"--final-eval evaluates RIG's own agent: only --views rig_image_goals, got "
            f"{args.views}."
        )
    allowed = TASKS[args.task][2]
    args.views = args.views or list(allowed)
    if not set(args.views) <= set(allowed):
        bad = sorted(set(args.views) - set(allowed))
        parser.error(f"views {bad} need reacher's joints; --task {args.task} allows {allowed}.")
    return args


def main() -> None:
    args = parse_args()
    if args.replot:
        plot(
            json.loads(Path(args.results).read_text())["runs"],
            Path(args.results).with_suffix(".png"),
        )
        return
    torch.set_num_threads(1)
    jobs = [
        (view, keys, seed)
        for seed in args.seeds
        for view in args.views
        for keys in (args.vae or ["latent_dim=4,beta=0.5"] if view in LATENT_VIEWS else [""])
    ]
    command = " ".join(["python", Path(sys.argv[0]).as_posix(), *sys.argv[1:]])
    results = []
    for view, keys, seed in jobs:
        results.append(
            run(view, keys, seed, args.frames, Path(args.out), args.task, args.final_eval)
        )
        r = results[-1]
        print(
            f"{r['view']} seed {seed}: final distance {r['curve'][-1][1]:.3f} m, success "
            f"{r['curve'][-1][2]:.2f}, best {min(c[1] for c in r['curve']):.3f} m, "
            f"{r['wall_s'] / 60:.1f} min",
            flush=True,
        )
        summary: dict = {}
        for res in results:
            row = summary.setdefault(
                res["view"], {"final_distance": [], "success": [], "mean_last3": []}
            )
            row["final_distance"].append(res["curve"][-1][1])
            row["success"].append(res["curve"][-1][2])
            row["mean_last3"].append(statistics.mean(c[1] for c in res["curve"][-3:]))
            if "final_eval" in res:  # the same goals as rig_reacher.py --final-eval N
                n = res["final_eval"]["goals"]
                row.setdefault(f"final_distance_{n}", []).append(
                    res["final_eval"]["final_distance"]
                )
                row.setdefault(f"success_{n}", []).append(res["final_eval"]["success"])
            tips = (res["vae"] or {}).get("fingertip_distance")
            if tips:  # pose_goal: its final_distance is in pose-code units
                row.setdefault("fingertip_distance", []).append(statistics.mean(tips))
                row.setdefault("fingertip_success", []).append(
                    sum(t < 0.05 for t in tips) / len(tips)
                )
        payload = {
            "command": command,
            "date": str(date.today()),
            "machine": f"{platform.machine()} CPU, {os.cpu_count()} cores, 1 torch thread",
            "budget": {
                "env_steps": args.frames,
                "seeds": args.seeds,
                "eval_goals": 8,
                "task": args.task,
            },
            "summary": summary,
            "runs": results,
        }
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps(payload, indent=2))
        plot(results, Path(args.results).with_suffix(".png"))


if __name__ == "__main__":
    main()
