"""Why tabular Q-learning with LEM stalls on the ``wide_near`` soccer state: a probe per variant.

Each variant trains ``qlearn_shoot_lem`` (the rendering-free shooting task, ``wide_near``
states, Learning from Easy Missions) for ``--actions`` actions per seed through the CLI, with
the variant's overrides on top of ``BASE`` (the recipe before the learner's additions, so that
each variant names what it adds). Then, from the final table:

- ``mission_reached``: the LEM level training had opened at the end (1 is arbitrary starts);
- ``success_mission_X``: greedy success (%) from the starts of mission X, on evaluation seeds;
- ``success``: the same from arbitrary starts (mission 1), the issue's metric;
- ``success_sampled``: from arbitrary starts, the Boltzmann policy at the schedule's final
  temperature (relative to each state's value spread where the run's was);
- ``value_gap``: the median, over the states visited, of the gap between the best and the
  second-best action's value; ``gap_over_temperature``: that gap over the final Boltzmann
  temperature. Far below 1, the Boltzmann policy is near uniform whatever was learned.

A variant with ``algo.states=actions`` learns the grid for half the actions, merges its cells
by their greedy action and learns the merged states; the probe reads the merged table.

Writes ``benchmarks/results/NAME.json`` (``--name``) after every finished run, so a stopped
probe keeps what it measured; a rerun skips the (variant, seed) pairs already there.

Usage::

    .venv/bin/python benchmarks/soccer_lem_probe.py --seeds 0 1 2 --actions 60000 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import date
from pathlib import Path

import torch
from omegaconf import OmegaConf

RESULTS = Path(__file__).parent / "results"
RECIPE = "qlearn_shoot_lem"
#: the recipe as it was before the learner's additions (until 2026-12-18): the paper's
#: temperature schedule and discount, 8-step targets, no demonstrations, the ball free to leave
#: the field, no failure penalty. Every variant starts from it, so each names what it adds.
BASE = [
    "algo.gamma=0.8",
    "algo.temperature_relative=false",
    "algo.temperature_init=0.2",
    "algo.temperature_end=0.02",
    "algo.n_steps=8",
    "algo.demo_trials=0",
    "env.keep_ball_in=false",
    "algo.failure_penalty=0.0",
    "algo.timeout_penalty=0.0",
]
COLD = ["algo.temperature_init=0.005", "algo.temperature_end=0.001"]
DEMOS = ["algo.demo_trials=200"]
#: the temperature a share of each state's value spread (algo.temperature_relative)
RELATIVE = [
    "algo.temperature_relative=true",
    "algo.temperature_init=0.5",
    "algo.temperature_end=0.1",
]
#: the paper's trials: a goal or the robot off the field; unseen walls keep the ball in
BALL_IN = ["env.keep_ball_in=true"]
#: a discount of 0.95 per action. On wide_near a trial from anywhere takes 40-60 actions (many
#: of them one primitive, where a bin boundary flickers), and 0.8 per action leaves 1e-4 to
#: 1e-8 of a goal's value there, below the noise of the returns
G95 = ["algo.gamma=0.95"]
#: action-based states: the grid for half the budget, then its cells merged by their greedy
#: action and learned again (construct_frames is set from --actions)
ACTIONS = ["algo.states=actions"]
#: the recipe's additions as of 2026-12-18 (the variant recipe_now)
NOW = [*DEMOS, *RELATIVE, "algo.n_steps=30", *BALL_IN, *G95]
#: half the training trials finished by the true-state controller after a roll-in of up to 60
#: learner actions (AggreVaTe's roll-in/roll-out, algo.handover_share)
HANDOVER = ["algo.handover_share=0.5", "algo.handover_actions=60"]
#: the state transform of a memory of one action (reverie.transforms.PreviousAction)
PREVIOUS = "algo.state_transforms=[{_target_:reverie.transforms.PreviousAction,num_actions:9}]"
#: variant -> Hydra overrides of the recipe
VARIANTS = {
    "recipe": [],  # the recipe before 2026-12-18 (BASE)
    # the recipe of the second 2026-12-18 session: everything below that its probes kept
    "recipe_now": NOW,
    # the recipe now: recipe_now and the failure penalty (the same as failpen)
    "recipe_failpen": [*NOW, "algo.failure_penalty=1.0"],
    "handover": [*NOW, *HANDOVER],
    "actions_handover": [*NOW, *HANDOVER, *ACTIONS],
    # a trial that ends without a goal (the robot off the field) costs 1 (a goal pays 3)
    "failpen": [*NOW, "algo.failure_penalty=1.0"],
    # ... and a memory of one action: the state is the camera state times the primitive that
    # led into it (PreviousAction), which breaks part of the aliasing the value check finds
    "failpen_prev": [*NOW, "algo.failure_penalty=1.0", PREVIOUS],
    "actions_failpen": [*NOW, "algo.failure_penalty=1.0", *ACTIONS],
    # ... and every action costs 0.01: a two-state cycle loses value with each turn
    "failpen_cost": [*NOW, "algo.failure_penalty=1.0", "algo.action_cost=0.01"],
    "actions_failpen_cost": [*NOW, "algo.failure_penalty=1.0", "algo.action_cost=0.01", *ACTIONS],
    # ... and the time limit costs as much: the pairs of a cycle's last turns pay it
    "failpen_timeout": [*NOW, "algo.failure_penalty=1.0", "algo.timeout_penalty=1.0"],
    # ... with 200-action returns: Monte Carlo for nearly every trial, no bootstrapped value
    "failpen_cost_mc": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.action_cost=0.01",
        "algo.n_steps=200",
    ],  # fmt: skip
    # nearly on-policy: a replay of the last 3000 actions (about 60 trials), no demonstrations
    # (the controller's returns are those of a policy the aliased states cannot follow)
    "failpen_recent": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.replay_size=3000",
        "algo.demo_trials=0",
    ],  # fmt: skip
    # a mission level opens at 60 % training success, not 30 %: each level learned first
    "failpen_lem60": [*NOW, "algo.failure_penalty=1.0", "algo.lem_threshold=0.6"],
    # DQfD's large-margin term on the demonstrations (algo.expert_weight): the controller's
    # action must lead the others there by algo.expert_margin
    "dqfd": [*NOW, "algo.failure_penalty=1.0", "algo.expert_weight=1.0"],
    # ... and on the learner's own states, labelled by the controller (DAgger's labels)
    "dagger_labels": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=1.0",
        "algo.expert_labels=true",
    ],  # fmt: skip
    # ... with the margin weighing 5 and 20 times the TD error: nearer DAgger's majority vote
    "dagger_labels_w5": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=5.0",
        "algo.expert_labels=true",
    ],  # fmt: skip
    "dagger_labels_w20": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=20.0",
        "algo.expert_labels=true",
    ],  # fmt: skip
    "dagger_labels_w100": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=100.0",
        "algo.expert_labels=true",
    ],  # fmt: skip
    # ... at weight 20 with a margin of 1 and 3: one step of the term (alpha * weight = 0.4)
    # is then under the margin, so a minority label no longer flips the state's best action;
    # the table keeps the labels' majority, not the most recent label
    "dagger_labels_w20_m1": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=20.0",
        "algo.expert_margin=1.0",
        "algo.expert_labels=true",
    ],  # fmt: skip
    "dagger_labels_w20_m3": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=20.0",
        "algo.expert_margin=3.0",
        "algo.expert_labels=true",
    ],  # fmt: skip
    # ... at weight 20 with a colder end: training visits what the greedy policy visits
    "dagger_labels_w20_cold": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=20.0",
        "algo.expert_labels=true",
        "algo.temperature_end=0.02",
    ],  # fmt: skip
    # ... at weight 20 from arbitrary starts throughout (no curriculum): the labels come from
    # the states of the evaluation's start distribution, as DAgger's do
    "dagger_labels_w20_nolem": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=20.0",
        "algo.expert_labels=true",
        "algo.lem=false",
    ],  # fmt: skip
    "dagger_labels_w20_cold_nolem": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=20.0",
        "algo.expert_labels=true",
        "algo.temperature_end=0.02",
        "algo.lem=false",
    ],  # fmt: skip
    # ... at weight 20 with DAgger's rounds: every 5000 actions, 10 greedy trials from
    # arbitrary starts, labelled by the controller, learned from and kept in replay
    "dagger_rounds_w20": [
        *NOW,
        "algo.failure_penalty=1.0",
        "algo.expert_weight=20.0",
        "algo.expert_labels=true",
        "algo.dagger_trials=10",
        "algo.dagger_every=5000",
    ],  # fmt: skip
    # a temperature on the scale of the values' gaps (0.001-0.01 at 20k actions)
    "cold": COLD,
    "cold_alpha_0.3": [*COLD, "algo.alpha=0.3"],
    # 200 trials of the true-state controller in a replay of their own (algo.demo_trials)
    "demos": DEMOS,
    "cold_demos": [*COLD, *DEMOS],
    "demos_rel": [*DEMOS, *RELATIVE],
    # 30-action returns: nearer Monte Carlo, whose values aliased states bias less
    "demos_rel_n30": [*DEMOS, *RELATIVE, "algo.n_steps=30"],
    # 100-action returns: Monte Carlo for nearly every trial
    "demos_rel_n100": [*DEMOS, *RELATIVE, "algo.n_steps=100"],
    "demos_rel_n30_in": [*DEMOS, *RELATIVE, "algo.n_steps=30", *BALL_IN],
    "demos_rel_n30_in_g95": [*DEMOS, *RELATIVE, "algo.n_steps=30", *BALL_IN, *G95],
    "demos_rel_n8_in_g95": [*DEMOS, *RELATIVE, *BALL_IN, *G95],
    "actions_demos_rel_n30_in_g95": [
        *DEMOS,
        *RELATIVE,
        "algo.n_steps=30",
        *BALL_IN,
        *G95,
        *ACTIONS,
    ],  # fmt: skip
    # the same learner without the demonstrations
    "rel_n30_in": [*RELATIVE, "algo.n_steps=30", *BALL_IN],
    "actions_demos_rel_n30_in": [*DEMOS, *RELATIVE, "algo.n_steps=30", *BALL_IN, *ACTIONS],
}
MISSIONS = (0.1, 0.2, 0.5, 1.0)


def _train(variant: str, seed: int, actions: int, episodes: int, root: Path) -> Path:
    run = root / f"{variant}_seed{seed}"
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", f"recipe={RECIPE}"]
    cmd += [f"seed={seed}", f"total_frames={actions}", f"eval_every={actions}"]
    cmd += [f"checkpoint_every={actions}", f"eval_episodes={episodes}", "threads=1"]
    cmd += ["logger.progress=false", f"run_dir={run}", *BASE, *VARIANTS[variant]]
    if "algo.states=actions" in VARIANTS[variant]:
        cmd.append(f"algo.construct_frames={actions // 2}")
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{variant} seed {seed} failed:\n{out.stderr[-3000:]}")
    return run


def _probe(run: Path, seed: int, episodes: int) -> dict[str, float]:
    """The final table's LEM level, value gaps and greedy success per mission."""
    from tensordict.nn import TensorDictSequential
    from torchrl.envs import ExplorationType

    from reverie.algos.tabular import (
        BALL_GOAL,
        design_state,
        evaluate_soccer,
        make_soccer_env,
    )
    from reverie.modules.qtable import BoltzmannPolicy, QTable
    from reverie.pipeline.checkpoint import load_checkpoint
    from reverie.pipeline.evaluate import eval_seed
    from reverie.pipeline.recorder import MetricsCSV

    cfg = OmegaConf.load(run / "config.yaml")
    ckpt = load_checkpoint(run)
    # states=actions: the merged states' table, read through the grid's partition
    name = "constructed" if "constructed" in ckpt["tables"] else "main"
    table, visits = ckpt["tables"][name], ckpt["tables"][f"{name}_visits"]
    partition = ckpt.get("partition") if name == "constructed" else None
    seen = table[visits > 0]
    top = seen.topk(2, -1).values
    gap = float((top[:, 0] - top[:, 1]).median())
    temperature = float(cfg.algo.temperature_end)
    rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("train/mission")]
    out = {
        "mission_reached": float(rows[-1]["train/mission"]) if rows else 0.0,
        "states_visited": float((visits > 0).sum()),
        "value_gap": gap,
        "gap_over_temperature": gap / temperature,
        "states": float(table.shape[0]),
    }
    q = QTable(table.shape[0], table.shape[1], in_keys=[BALL_GOAL])
    q.table.data.copy_(table)
    policy = TensorDictSequential(q, BoltzmannPolicy(table.shape[1]))
    design = design_state(str(cfg.algo.design), cfg.env)

    def play(level: float, actor, exploration) -> dict:
        env = make_soccer_env(
            cfg.env,
            (BALL_GOAL,),
            seed=eval_seed(seed) + int(1000 * level),
            max_repeats=int(cfg.algo.max_repeats),
            design=design,
            partition=partition,
            mission=level,
            extra=list(cfg.algo.get("state_transforms") or []),
        )
        torch.manual_seed(seed)
        result = evaluate_soccer(
            env, actor, episodes=episodes, max_steps=int(cfg.eval_max_steps),
            exploration=exploration,
        )  # fmt: skip
        env.close()
        return {"success": 100.0 * result["eval/success_rate"],
                "timeouts": 100.0 * result["eval/timeout_rate"]}  # fmt: skip

    for level in MISSIONS:
        result = play(level, policy, ExplorationType.DETERMINISTIC)
        out[f"success_mission_{level}"] = result["success"]
        out[f"timeouts_mission_{level}"] = result["timeouts"]
    out["success"] = out["success_mission_1.0"]
    # the Boltzmann policy at the schedule's final temperature, as training left it: a
    # memoryless policy on aliased states may do better stochastic than greedy
    sampled = BoltzmannPolicy(
        table.shape[1],
        temperature_init=temperature,
        temperature_end=temperature,
        relative=bool(cfg.algo.get("temperature_relative", False)),
    )
    result = play(1.0, TensorDictSequential(q, sampled), ExplorationType.RANDOM)
    out["success_sampled"], out["timeouts_sampled"] = result["success"], result["timeouts"]
    majority = label_majority(ckpt, table, int(cfg.algo.replay_size))
    if majority is not None:
        # what the table kept of its labels, and what their per-state majority scores
        out["majority_agreement"], voted = majority
        q.table.data.copy_(voted)
        result = play(1.0, policy, ExplorationType.DETERMINISTIC)
        out["success_majority"], out["timeouts_majority"] = result["success"], result["timeouts"]
    return out


def label_majority(
    ckpt: dict, table: torch.Tensor, replay_size: int
) -> tuple[float, torch.Tensor] | None:
    """The controller's labels in a run's replay, voted per state.

    Returns ``None`` where the replay holds no ``expert_action``. Otherwise the share of the
    labelled rows whose state's greedy action in ``table`` is that state's most frequent
    label, and a copy of ``table`` whose greedy action is that label wherever a state has
    one (the other states keep the table's). Playing the copy greedily is DAgger's majority
    vote on the labels the learner collected, the policy the ceiling check's DAgger keeps.
    """
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    saved = ckpt.get("stage_state", {}).get("replay")
    if not saved:
        return None
    replay = ReplayBuffer(storage=LazyTensorStorage(replay_size))  # the run's algo.replay_size
    replay.load_state_dict(saved)
    data = replay[: len(replay)]
    if "expert_action" not in data.keys():
        return None
    label = data["expert_action"].reshape(-1)
    state = data["discrete_state"].reshape(-1)[label >= 0]
    label = label[label >= 0]
    if not label.numel():
        return None
    actions = table.shape[1]
    pair = state * actions + label
    votes = torch.zeros(table.numel()).index_add_(0, pair, torch.ones(len(label))).view_as(table)
    voted = votes.argmax(-1)
    agreement = float((table.argmax(-1)[state] == voted[state]).float().mean())
    out = table.clone()
    has = votes.sum(-1) > 0
    top = table.max(-1).values + 1.0
    out[has, voted[has]] = top[has]
    return agreement, out


def _job(job: tuple[str, int, int, int, str, bool]) -> tuple[str, int, dict, float]:
    variant, seed, actions, episodes, root, reprobe = job
    t0 = time.perf_counter()
    run = Path(root) / f"{variant}_seed{seed}"
    if not reprobe:
        run = _train(variant, seed, actions, episodes, Path(root))
    return variant, seed, _probe(run, seed, episodes), time.perf_counter() - t0


def plot(folders: list[Path], path: Path) -> None:
    """The LEM level each run had opened, against actions: one line per run folder.

    Args:
        folders: parents of run folders named ``VARIANT_seedN`` (the probe's ``--out``).
        path: the PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reverie.pipeline.recorder import MetricsCSV

    fig, ax = plt.subplots(figsize=(7, 4))
    colours: dict[str, str] = {}
    for run in sorted(r for folder in folders for r in folder.glob("*_seed*")):
        variant = run.name.rsplit("_seed", 1)[0]
        rows = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("train/mission")]
        if not rows:
            continue
        colour = colours.setdefault(variant, f"C{len(colours)}")
        x = [int(float(r["frames"])) for r in rows]
        y = [float(r["train/mission"]) for r in rows]
        label = variant if run.name.endswith("_seed0") else None
        ax.step(x, y, where="post", color=colour, alpha=0.8, label=label)
    ax.set_xlabel("actions")
    ax.set_ylabel("LEM mission level opened")
    ax.set_ylim(0, 1)
    ax.legend()
    ax.set_title("qlearn_shoot_lem on wide_near: curriculum progress, per seed")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    """Train the variants' seeds, probe each final table, write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--actions", type=int, default=60000, help="actions per run")
    parser.add_argument("--episodes", type=int, default=40, help="trials per mission level")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="runs/soccer_lem_probe", help="the runs' parent folder")
    parser.add_argument("--name", default="soccer_lem_probe", help="results file stem")
    parser.add_argument(
        "--plot", type=Path, nargs="+", help="only draw NAME.png from these --out folders"
    )
    parser.add_argument(
        "--reprobe",
        action="store_true",
        help="probe the runs already in --out again (no training); replaces their rows",
    )
    args = parser.parse_args()
    path = RESULTS / f"{args.name}.json"
    if args.plot:
        plot(args.plot, RESULTS / f"{args.name}.png")
        return
    kept = json.loads(path.read_text()) if path.exists() else {"runs": {}}
    jobs = [
        (v, s, args.actions, args.episodes, args.out, args.reprobe)
        for v in args.variants
        for s in args.seeds
        if args.reprobe or f"{v}/{s}" not in kept["runs"]
    ]
    with ProcessPoolExecutor(args.jobs) as pool:
        for variant, seed, result, seconds in pool.map(_job, jobs):
            if args.reprobe:  # the training's time stays, where it was recorded
                seconds = kept["runs"].get(f"{variant}/{seed}", {}).get("seconds")
            kept["runs"][f"{variant}/{seed}"] = {
                **result,
                "seconds": None if seconds is None else round(seconds),
            }
            summary: dict = {}
            for key, row in sorted(kept["runs"].items()):
                name = key.split("/")[0]
                for metric, value in row.items():
                    summary.setdefault(name, {}).setdefault(metric, []).append(value)
            command = "python benchmarks/soccer_lem_probe.py " + " ".join(sys.argv[1:])
            if args.reprobe:  # the runs' own command stays
                kept["reprobe_command"], command = command, kept.get("command", command)
            kept.update(
                command=command,
                date=date.today().isoformat(),
                machine=f"{platform.machine()}, {torch.get_num_threads()} threads, "
                f"{args.jobs} jobs",
                budget={"actions": args.actions, "episodes_per_mission": args.episodes},
                variants={v: VARIANTS[v] for v in args.variants},
                summary=summary,
            )
            path.write_text(json.dumps(kept, indent=1))
            print(variant, seed, json.dumps(result), flush=True)
    for name, metrics in kept.get("summary", {}).items():
        cells = [f"{m} {statistics.mean(v):.3g}" for m, v in metrics.items() if m != "seconds"]
        print(name, "; ".join(cells))


if __name__ == "__main__":
    main()
