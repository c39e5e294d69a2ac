"""Tabular Q-learning on the RoboCup shooting task: the paper's Table 1, Table 2 and Fig. 10.

Every run goes through :func:`reverie.algos.tabular.train_qlearn` with a shipped recipe, on
the rendering-free env (blobs from the camera geometry), so that its hyperparameters are the
recipe's. For each seed:

- ``grid_lem`` (``qlearn_shoot_lem``): the hand-designed ball-goal states, with Learning from
  Easy Missions;
- ``grid_nolem`` (``qlearn_shoot_lem`` with ``algo.lem=false``): the same learner and budget
  from arbitrary starts throughout (no LEM);
- ``actions`` (``qlearn_shoot_actionstates``): the grid learned first, its cells merged by their
  greedy action, then the merged states learned;
- ``avoid`` (``qlearn_avoid``): the keeper-avoiding table on the keeper states (gamma 0.1);
- ``sum``, ``switch`` (``qlearn_keeper_sum``, ``qlearn_keeper_switch``): ``grid_lem``'s Q_g and
  ``avoid``'s Q_k combined, evaluated against the keeper;
- ``learn`` (``qlearn_keeper_learn``): a new table on the combined state from Q_g + Q_k, the
  keeper scheduled still -> half -> full speed (the opponent LEM of the paper's Fig. 10), and
  ``learn_nolem``, the same against a full-speed keeper from the start;
- ``only_q_g``: ``grid_lem``'s table playing against the keeper;
- each of these five keeper runs again from the starts of mission 0.25 (``sum_easy``, ...,
  ``learn_easy`` with the keeper scheduled at that mission): from arbitrary starts Q_g seldom
  scores, which leaves nothing for the coordinations to differ in.

The runs of all seeds share one pool of worker processes: first the four tables, then the
coordinations that reuse them. Evaluation is greedy, from arbitrary starts (mission 1), each
trial ending at a goal, off the field or at the env's limit of 500 primitive steps. The four
shooting tables are also evaluated per mission level of the starts, with a scripted ball-chaser
beside them, and from arbitrary starts as the paper's trials run: sampling the Boltzmann policy
at the schedule's final temperature (relative where the recipe's is) until a goal or the field
line, cut at 5000 steps.

Writes ``benchmarks/results/soccer_qlearn.json`` (``--results``: another folder) and
``soccer_qlearn_lem.png``; the JSON is rewritten after every finished run, marked
``partial`` until the last, so that a stop loses little. Its ``summary`` maps issue 12's
method names (``grid_lem``, ``actionstates_lem``, ``only_qg``, ``keeper_sum``,
``keeper_switch``, ``keeper_learn``, ...) to per-seed finals. ``--tables`` picks the tables
learned first (``grid_nolem`` is ``grid_lem``'s learner and budget without LEM). With
``--table1-only`` it runs only the three shooting learners and keeps Table 2, its curves and its
runs from the JSON already there (recorded under ``table2_from``).

Usage::

    nice .venv/bin/python benchmarks/soccer_qlearn.py --seeds 0 1 2 --jobs 2
    nice .venv/bin/python benchmarks/soccer_qlearn.py --scale 1.5 --table1-only
    nice .venv/bin/python benchmarks/soccer_qlearn.py --speed 4000  # actions/s of the loop
    nice .venv/bin/python benchmarks/soccer_qlearn.py --speed 4000 --set algo.n_steps=1
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing
import statistics
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictSequential
from torchrl.envs import ExplorationType

from reverie.algos.tabular import (
    BALL_GOAL,
    design_state,
    evaluate_soccer,
    make_soccer_env,
    train_qlearn,
)
from reverie.modules.qtable import BoltzmannPolicy, QTable
from reverie.pipeline.checkpoint import load_checkpoint
from reverie.pipeline.cli import compose_run_config, validate
from reverie.pipeline.config import choice
from reverie.pipeline.evaluate import eval_seed
from reverie.pipeline.recorder import MetricsCSV

RESULTS = Path(__file__).parent / "results"
#: the tables learned first, per seed: name -> recipe
TABLES = {
    "grid_lem": "qlearn_shoot_lem",
    "grid_nolem": "qlearn_shoot_lem",  # the same learner and budget, with algo.lem=false
    "grid_lem_1step": "qlearn_shoot_lem",  # the paper's one-step update (algo.n_steps=1)
    "actions": "qlearn_shoot_actionstates",
    "avoid": "qlearn_avoid",
}
#: the runs against the keeper that reuse grid_lem's and avoid's tables: name -> recipe
COORDINATIONS = {
    "sum": "qlearn_keeper_sum",
    "switch": "qlearn_keeper_switch",
    "learn": "qlearn_keeper_learn",
    "learn_nolem": "qlearn_keeper_learn",
}
CURVES = ("grid_lem", "grid_nolem", "learn", "learn_nolem")
#: Table 2 is also measured from these easier starts (suffix ``_easy``), where Q_g does shoot
EASY_MISSION = 0.25
TABLE2 = ("only_q_g", "sum", "switch", "learn", "learn_nolem")
#: the tables the coordinations read (``--tables`` must keep them for Table 2)
NEEDED = ("grid_lem", "avoid")
#: run name -> method name of the results' ``summary`` (issue 12's names)
SUMMARY_NAMES = {
    "grid_lem": "grid_lem",
    "grid_nolem": "grid_nolem",
    "grid_lem_1step": "grid_lem_1step",
    "actions": "actionstates_lem",
    "only_q_g": "only_qg",
    "sum": "keeper_sum",
    "switch": "keeper_switch",
    "learn": "keeper_learn",
    "learn_nolem": "keeper_learn_nolem",
}
MACHINE = "x86_64 CPU, 2 cores, no GPU (the dev box)"


def _compose(recipe: str, overrides: list[str], *, check: bool = True) -> DictConfig:
    cfg = compose_run_config([f"recipe={recipe}", *overrides])
    if check:  # sum and switch play with no budget of their own, which the CLI refuses
        validate(cfg)
    return cfg


def _common(seed: int, run: Path, episodes: int) -> list[str]:
    return [
        f"seed={seed}",
        f"run_dir={run}",
        f"eval_episodes={episodes}",
        "checkpoint_every=0",
        "env.render=false",
        "logger.video=false",
        "logger.progress=false",
    ]


def _final(run: Path) -> dict[str, float]:
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("eval/success_rate")]
    return {k: float(v) for k, v in rows[-1].items() if k.startswith("eval/") and v != ""}


def _curve(run: Path) -> list[tuple[int, float]]:
    rows = MetricsCSV(run / "metrics.csv").rows
    return [
        (int(r["frames"]), float(r["eval/success_rate"]))
        for r in rows
        if r.get("eval/success_rate")
    ]


def _last(run: Path, key: str) -> float:
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get(key) not in (None, "")]
    return float(rows[-1][key]) if rows else float("nan")


MISSIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


class _Chaser(torch.nn.Module):
    """A three-rule policy on the discrete state: turn to the ball's side, push when centred.

    Args:
        design: the run's ``DiscretizeState`` keywords (:func:`design_state`); the ball's
            position bins left of the middle one count as left, right of it as right.
    """

    TURN = {"left": 6, "right": 2, "centre": 0}  # back-forward, forward-back, forward-forward

    def __init__(self, design: dict | None = None):
        super().__init__()
        from reverie.transforms.vision import DiscretizeState

        self.states = DiscretizeState(**(design or {}))
        self.middle = len(self.states.bounds("position", "ball")) / 2

    def forward(self, td):
        s = int(td["discrete_state"])
        ball = self.states.digits(s)["ball"]
        if ball is None:
            side = self.states.decode(s)["ball"][-1]
        else:
            side = (
                "centre" if ball[0] == self.middle else "left" if ball[0] < self.middle else "right"
            )
        return td.set(
            "action", torch.nn.functional.one_hot(torch.tensor(self.TURN[side]), 9).bool()
        )


def _eval_env(cfg: DictConfig, partition, *, seed: int, **env_overrides):
    """The evaluation env of the per-mission tables, seeded (with torch) for the same starts."""
    env_cfg = cfg.env.copy()
    for key, value in env_overrides.items():
        env_cfg[key] = value
    env = make_soccer_env(
        env_cfg,
        (BALL_GOAL,),
        seed=seed + 2_000_003,
        max_repeats=int(cfg.algo.max_repeats),
        design=design_state(choice(cfg.algo.design), cfg.env),
        partition=partition,
        extra=list(cfg.algo.get("state_transforms") or []),
    )
    torch.manual_seed(seed)
    return env


def table_policy(
    table: torch.Tensor, temperature: float = 1.0, relative: bool = False
) -> TensorDictSequential:
    """A learned table with its Boltzmann policy: greedy when deterministic, else sampled."""
    q = QTable(table.shape[0], table.shape[1])
    q.table.data.copy_(table)
    pi = BoltzmannPolicy(
        table.shape[1], temperature_init=temperature, temperature_end=temperature, relative=relative
    )
    return TensorDictSequential(q, pi)


def by_mission(
    cfg: DictConfig,
    policy,
    partition,
    *,
    seed: int,
    episodes: int,
    missions: tuple[float, ...] = MISSIONS,
    exploration: ExplorationType = ExplorationType.DETERMINISTIC,
    time_limit: int | None = None,
) -> dict[str, dict[str, float]]:
    """Success and time-out rates (and steps to a goal) of ``policy`` per mission level's starts.

    Greedy by default; ``exploration=ExplorationType.RANDOM`` samples the policy. With
    ``time_limit`` the trials last up to that many primitive steps instead of the env's own.
    """
    out: dict[str, dict[str, float]] = {
        "by_mission": {},
        "timeouts_by_mission": {},
        "steps_to_success": {},
    }
    overrides = {} if time_limit is None else {"time_limit": time_limit}
    max_steps = cfg.eval_max_steps if time_limit is None else time_limit
    for level in missions:
        env = _eval_env(cfg, partition, seed=seed, mission=level, **overrides)
        result = evaluate_soccer(
            env, policy, episodes=episodes, max_steps=max_steps, exploration=exploration
        )
        out["by_mission"][str(level)] = result["eval/success_rate"]
        out["timeouts_by_mission"][str(level)] = result["eval/timeout_rate"]
        out["steps_to_success"][str(level)] = result["eval/steps_to_success"]
        env.close()
    return out


#: trials of the paper's kind: they end at a goal or off the field, in practice never in time
LONG_LIMIT = 5000


def run_job(job: tuple[int, str, str, int, float, str]) -> dict:
    """One run of one seed; returns its final evaluation, curve and counters."""
    seed, full_name, recipe, episodes, scale, root = job
    torch.set_num_threads(1)
    base = Path(root) / f"seed{seed}"
    run = base / full_name
    t0 = time.perf_counter()
    name = full_name.removesuffix("_easy")
    mission = EASY_MISSION if name != full_name else 1.0
    overrides = _common(seed, run, episodes)
    if name != full_name:
        overrides.append(f"env.mission={mission}")
    tables = [f"algo.goal_run={base / 'grid_lem'}", f"algo.keeper_run={base / 'avoid'}"]
    if name in ("sum", "switch"):
        overrides += [*tables, "total_frames=0"]
    if name == "grid_lem_1step":
        overrides.append("algo.n_steps=1")
    if name == "grid_nolem":
        overrides.append("algo.lem=false")
    if name == "learn_nolem":
        overrides += ["algo.lem_keeper_speeds=[1.0]"]
    if name in ("learn", "learn_nolem"):
        # only the keeper is scheduled here, at the evaluation's mission: Q_g is learned already
        overrides += [*tables, f"algo.lem_start={mission}", f"algo.lem_end={mission}"]
    if name not in ("sum", "switch", "only_q_g"):
        total = _compose(recipe, []).total_frames
        if name in ("learn", "learn_nolem"):
            # the recipe's budget beyond the Q_g and Q_k it would otherwise learn first
            algo = _compose(recipe, overrides).algo
            total -= algo.goal_frames + algo.keeper_frames
        if name == "actions":
            construct = int(_compose(recipe, []).algo.construct_frames * scale)
            overrides.append(f"algo.construct_frames={construct}")
        total = int(total * scale)
        # four points on each learning curve
        overrides += [f"total_frames={total}", f"eval_every={max(total // 4, 1)}"]
    out: dict = {"seed": seed, "name": full_name, "recipe": recipe, "mission": mission}
    if name == "only_q_g":
        cfg = _compose("qlearn_keeper_sum", overrides)
        env = make_soccer_env(
            cfg.env,
            (BALL_GOAL,),
            seed=eval_seed(seed),
            max_repeats=int(cfg.algo.max_repeats),
            design=design_state(choice(cfg.algo.design), cfg.env),
        )
        policy = table_policy(load_checkpoint(base / "grid_lem")["tables"]["main"])
        torch.manual_seed(seed)
        out.update(evaluate_soccer(env, policy, episodes=episodes, max_steps=cfg.eval_max_steps))
    else:
        cfg = _compose(recipe, overrides, check=name not in ("sum", "switch"))
        if not (run / "done.txt").exists():  # a finished run of an earlier --root is kept
            train_qlearn(cfg, run)
            (run / "done.txt").write_text(f"{time.perf_counter() - t0:.1f}\n")
        out.update(_final(run) if name != "avoid" else {})
        out["actions"] = int(cfg.total_frames)
        out["primitive_steps"] = _last(run, "train/primitive_steps")
        out["curve"] = _curve(run)
        if name == "grid_lem":
            out["final_mission"] = _last(run, "train/mission")
        if name == "actions":
            out["num_states"] = int(load_checkpoint(run)["partition"].max()) + 1
        elif name in ("grid_lem", "grid_nolem", "grid_lem_1step"):
            out["num_states"] = int(load_checkpoint(run)["tables"]["main"].shape[0])
        if name in ("grid_lem", "grid_nolem", "grid_lem_1step", "actions"):
            ckpt = load_checkpoint(run)
            partition = ckpt["partition"] if name == "actions" else None
            table = ckpt["tables"]["constructed" if name == "actions" else "main"]
            greedy = by_mission(cfg, table_policy(table), partition, seed=seed, episodes=episodes)
            out["by_mission"] = greedy["by_mission"]
            out["timeouts_by_mission"] = greedy["timeouts_by_mission"]
            # the paper's trials: its Boltzmann policy at the schedule's final temperature,
            # ended only by a goal or the field line
            temperature = float(cfg.algo.temperature_end)
            relative = bool(cfg.algo.get("temperature_relative", False))
            out["sampled_long"] = by_mission(
                cfg, table_policy(table, temperature, relative), partition, seed=seed,
                episodes=episodes,
                missions=(1.0,), exploration=ExplorationType.RANDOM, time_limit=LONG_LIMIT,
            )  # fmt: skip
            if name == "grid_lem":
                design = design_state(choice(cfg.algo.design), cfg.env)
                chaser = by_mission(cfg, _Chaser(design), None, seed=seed, episodes=episodes)
                out["chaser_by_mission"] = chaser["by_mission"]
                out["chaser_timeouts_by_mission"] = chaser["timeouts_by_mission"]
    out["seconds"] = time.perf_counter() - t0
    return out


def speed(actions: int, extra: list[str] = ()) -> dict[str, float]:
    """Train ``qlearn_shoot_lem`` (seed 100) for ``actions`` without evaluating; time the loop.

    The rates are the run's last ``perf/fps`` row (collection and updates, after the env and
    the collector are built), in actions and in primitive steps per second.
    """
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as root:
        run = Path(root) / "speed"
        overrides = [*_common(100, run, 1), f"total_frames={actions}", "eval_every=1000000000"]
        overrides += list(extra)
        train_qlearn(_compose("qlearn_shoot_lem", overrides), run)
        fps, steps = _last(run, "perf/fps"), _last(run, "train/primitive_steps")
    return {"actions_per_s": fps, "primitive_steps_per_s": fps * steps / actions}


def summary_of(runs: dict[tuple[int, str], dict], seeds: list[int]) -> dict[str, dict]:
    """Method -> metric -> per-seed finals, for every run name that has finished on a seed.

    ``success`` is in % of the final evaluation's trials; ``steps_between_collisions`` and
    ``steps_to_success`` are in primitive steps (NaN where no trial scored). Runs from the
    easier starts keep their ``_easy`` suffix.
    """
    out: dict[str, dict] = {}
    names = sorted({name for _, name in runs if name != "avoid"})
    for name in names:
        base = name.removesuffix("_easy")
        method = SUMMARY_NAMES.get(base, base) + name[len(base) :]
        done = [s for s in seeds if (s, name) in runs]
        rows = [runs[(s, name)] for s in done]
        out[method] = {
            "seeds": done,
            "success": [100.0 * float(r.get("eval/success_rate", math.nan)) for r in rows],
            "steps_between_collisions": [
                float(r.get("eval/steps_between_collisions", math.nan)) for r in rows
            ],
            "steps_to_success": [float(r.get("eval/steps_to_success", math.nan)) for r in rows],
        }
    return out


def _command(args) -> str:
    command = "nice .venv/bin/python benchmarks/soccer_qlearn.py"
    command += f" --seeds {' '.join(map(str, args.seeds))} --episodes {args.episodes}"
    command += f" --jobs {args.jobs}"
    if args.scale != 1.0:
        command += f" --scale {args.scale}"
    if list(args.tables) != list(TABLES):
        command += f" --tables {' '.join(args.tables)}"
    if args.root is not None:
        command += " --root DIR"
    if args.table1_only:
        command += " --table1-only"
    return command


def _header(args, t0: float, runs: dict[tuple[int, str], dict]) -> dict:
    """The results' ``command``, ``date``, ``machine``, ``budget`` and ``summary``."""
    actions = {name: r["actions"] for (_, name), r in sorted(runs.items()) if "actions" in r}
    return {
        "command": _command(args),
        "date": time.strftime("%Y-%m-%d"),
        "machine": MACHINE,
        "budget": {
            "seeds": list(args.seeds),
            "eval_episodes": args.episodes,
            "scale": args.scale,
            "actions_per_run": actions,
            "max_primitive_steps_per_run": max(
                (
                    r["primitive_steps"]
                    for r in runs.values()
                    if not math.isnan(r.get("primitive_steps", math.nan))
                ),
                default=0.0,
            ),
        },
        "summary": summary_of(runs, list(args.seeds)),
        "mode": "rendering-free (render=false: blobs from the camera geometry)",
        "wall_seconds": time.perf_counter() - t0,
    }


def _stat(values: list[float]) -> dict[str, float]:
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return {"mean": statistics.fmean(values), "std": std, "n": len(values)}


def _plot(curves_of: dict[str, list], path: Path, table1: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels_n = 3 if table1 and "by_mission" in table1.get("hand_grid", {}) else 2
    fig, axes = plt.subplots(1, panels_n, figsize=(4.5 * panels_n, 3.4))
    panels = (
        (("grid_lem", "with LEM (missions)"), ("grid_nolem", "without LEM")),
        (("learn", "with LEM (keeper still, half, full)"), ("learn_nolem", "without LEM")),
    )
    titles = ("Shooting, no keeper", "Shooting past the keeper (learn)")
    for ax, panel, title in zip(axes, panels, titles):
        for name, label in panel:
            if name not in curves_of:
                continue
            curves = curves_of[name]
            xs = [x for x, _ in curves[0]]
            ys = [[c[i][1] * 100 for c in curves if i < len(c)] for i in range(len(xs))]
            ax.plot(xs, [statistics.fmean(y) for y in ys], marker="o", label=label)
            ax.fill_between(xs, [min(y) for y in ys], [max(y) for y in ys], alpha=0.2)
        ax.set_xlabel("actions learned")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("success rate, arbitrary starts (%)")
    if panels_n == 3:
        ax = axes[2]
        rows = (
            ("hand_grid", "grid, LEM, 8-step"),
            ("hand_grid_one_step", "grid, LEM, one-step"),
            ("action_based", "action-based, LEM, 8-step"),
            ("hand_grid_no_lem", "grid, no LEM, 8-step"),
            ("scripted_chaser", "scripted ball-chaser"),
        )
        for entry, label in rows:
            if entry not in table1:
                continue
            stats = table1[entry]["by_mission"]
            xs = [float(m) for m in stats]
            ys = [stats[m]["mean"] * 100 for m in stats]
            err = [stats[m]["std"] * 100 for m in stats]
            style = "k--" if entry == "scripted_chaser" else "-"
            ax.errorbar(xs, ys, yerr=err, fmt=style, marker="o", capsize=3, label=label)
        ax.set_xlabel("mission level of the starts (0 easy, 1 arbitrary)")
        ax.set_ylabel("greedy success rate (%)")
        ax.set_title("After learning, by start difficulty")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    """Run the seeds, then write the tables and the figure."""
    global RESULTS
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=50, help="evaluation trials")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--scale", type=float, default=1.0, help="multiply the recipes' budgets (smoke runs)"
    )
    parser.add_argument("--results", type=Path, default=None, help="folder of the results")
    parser.add_argument(
        "--root",
        type=Path,
        default=None,
        help="keep the run folders here (default: a temporary folder); a run holding done.txt "
        "is evaluated again, not trained",
    )
    parser.add_argument(
        "--tables",
        nargs="+",
        choices=list(TABLES),
        default=list(TABLES),
        help="the tables learned first (Table 2 needs grid_lem and avoid)",
    )
    parser.add_argument(
        "--table1-only",
        action="store_true",
        help="run only the three shooting learners; keep Table 2 from the existing JSON",
    )
    parser.add_argument(
        "--speed",
        type=int,
        default=0,
        help="only time one qlearn_shoot_lem run of this many actions",
    )
    parser.add_argument(
        "--set", nargs="*", default=[], help="Hydra overrides of the --speed run (key=value)"
    )
    parser.add_argument(
        "--replot", action="store_true", help="only redraw the figure from the JSON"
    )
    args = parser.parse_args()
    RESULTS = args.results or RESULTS
    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.replot:
        kept = json.loads((RESULTS / "soccer_qlearn.json").read_text())
        _plot(kept["curves"], RESULTS / "soccer_qlearn_lem.png", kept["table1"])
        return
    if args.speed:
        print(json.dumps(speed(args.speed, args.set)))
        return
    t0 = time.perf_counter()
    runs: dict[tuple[int, str], dict] = {}
    kept: dict = {}
    if args.table1_only:
        kept = json.loads((RESULTS / "soccer_qlearn.json").read_text())
    with contextlib.ExitStack() as stack:
        if args.root is None:  # a temporary root, gone at the end
            root = stack.enter_context(tempfile.TemporaryDirectory())
        else:
            root = str(args.root)
        tables = {
            n: r
            for n, r in TABLES.items()
            if n in args.tables and not (args.table1_only and n == "avoid")
        }
        if not args.table1_only and set(NEEDED) - set(tables):
            parser.error(f"--tables must keep {NEEDED} for Table 2, got {args.tables}.")
        phases = [
            [
                (s, n, r, args.episodes, args.scale, root)
                for n, r in tables.items()
                for s in args.seeds
            ]
        ]
        if not args.table1_only:
            phases.append(
                [
                    (s, n, r, args.episodes, args.scale, root)
                    for coordination, r in [*COORDINATIONS.items(), ("only_q_g", "")]
                    for n in (coordination, f"{coordination}_easy")
                    for s in args.seeds
                ]
            )
        # fork: the workers inherit the parent's imports and env registry
        with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
            for jobs in phases:
                for out in pool.imap_unordered(run_job, jobs):
                    runs[(out["seed"], out["name"])] = out
                    print(f"seed {out['seed']} {out['name']}: {out['seconds']:.0f} s", flush=True)
                    if not args.table1_only:  # what is done so far, so that a stop loses little
                        partial = _header(args, t0, runs)
                        partial["partial"] = True
                        partial["per_seed"] = [runs[key] for key in sorted(runs)]
                        (RESULTS / "soccer_qlearn.json").write_text(json.dumps(partial, indent=2))
    seeds = args.seeds

    def stat(name: str, key: str) -> dict[str, float]:
        return _stat([float(runs[(s, name)][key]) for s in seeds])

    table1 = {}

    def table1_row(name: str) -> dict:
        states = (
            stat(name, "num_states")
            if name == "actions"
            else {"mean": runs[(seeds[0], name)]["num_states"], "std": 0.0, "n": len(seeds)}
        )
        return {
            "num_states": states,
            "learning_actions": runs[(seeds[0], name)]["actions"],
            "primitive_steps": stat(name, "primitive_steps"),
            "success_rate": stat(name, "eval/success_rate"),
        }

    rows_of = {
        "hand_grid": "grid_lem",
        "hand_grid_one_step": "grid_lem_1step",
        "hand_grid_no_lem": "grid_nolem",
        "action_based": "actions",
    }
    for entry, name in rows_of.items():
        if (seeds[0], name) not in runs:
            continue
        table1[entry] = table1_row(name)
        for key in ("by_mission", "timeouts_by_mission"):
            table1[entry][key] = {
                str(m): _stat([runs[(s, name)][key][str(m)] for s in seeds]) for m in MISSIONS
            }
        table1[entry]["success_rate_sampled_long"] = _stat(
            [runs[(s, name)]["sampled_long"]["by_mission"]["1.0"] for s in seeds]
        )
    table1["scripted_chaser"] = {
        key: {
            str(m): _stat([runs[(s, "grid_lem")][f"chaser_{key}"][str(m)] for s in seeds])
            for m in MISSIONS
        }
        for key in ("by_mission", "timeouts_by_mission")
    }
    curves = {
        name: [runs[(s, name)]["curve"] for s in seeds]
        for name in CURVES
        if (seeds[0], name) in runs
    }
    if args.table1_only:
        # Table 2, its curves and its runs come unchanged from the earlier full run
        table2 = kept["table2"]
        curves = {**kept["curves"], **curves}
        per_seed = [r for r in kept["per_seed"] if r["name"] not in tables]
        table2_from = kept.get("table2_from", {"command": kept["command"], "date": kept["date"]})
    else:
        table2 = {
            name: {
                key: stat(name, f"eval/{key}")
                for key in ("success_rate", "steps_between_collisions", "steps_to_success")
            }
            for name in (*TABLE2, *(f"{n}_easy" for n in TABLE2))
        }
        per_seed, table2_from = [], None
    RESULTS.mkdir(exist_ok=True)
    _plot(curves, RESULTS / "soccer_qlearn_lem.png", table1)
    result = {
        **_header(args, t0, runs),
        "table1": table1,
        "table2": table2,
        "curves": curves,
        "per_seed": [*per_seed, *(runs[key] for key in sorted(runs))],
    }
    if table2_from is not None:
        result["table2_from"] = table2_from
    (RESULTS / "soccer_qlearn.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({"table1": table1, "table2": table2}, indent=2))


if __name__ == "__main__":
    main()
