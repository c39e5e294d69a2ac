"""Smoke runs of the tabular soccer recipes and of dqn_shoot through the CLI."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from reverie.pipeline.recorder import MetricsCSV

pytestmark = pytest.mark.slow

TINY = [
    "eval_episodes=2",
    "eval_max_steps=10",
    "collector.frames_per_batch=10",
    "logger.log_every=20",
    "logger.progress=false",
    "env.time_limit=60",
]


def _train(*args, ok: bool = True):
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", *TINY, *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if ok:
        assert out.returncode == 0, out.stderr[-3000:]
    return out


def _train_here(*args) -> None:
    """Compose, check and run a tabular recipe in this process (no CLI start-up)."""
    from reverie.algos.tabular import train_qlearn
    from reverie.pipeline.cli import compose_run_config, validate

    cfg = compose_run_config([*TINY, *args])
    validate(cfg)
    train_qlearn(cfg, cfg.run_dir)


def _ckpt(run):
    return torch.load(run / "checkpoints" / "last.pt", weights_only=False)


def test_qlearn_shoot_trains_evaluates_and_resumes(tmp_path):
    run = tmp_path / "run"
    common = ["recipe=qlearn_shoot", "eval_every=40", "checkpoint_every=20"]
    out = _train(*common, "total_frames=40", f"run_dir={run}")
    assert "eval/success_rate" in out.stdout
    first = _ckpt(run)
    # the wide_near design: 11484 ball-goal states (see tabular.DESIGNS)
    assert first["frames"] == 40 and first["tables"]["main"].shape == (11484, 9)
    assert first["tables"]["main_visits"].sum() == 40
    # n-step windows: the last n - 1 = 7 transitions wait, in the checkpoint, for their window
    assert first["stage_state"]["replay"]["_storage"]["_len"] == 40 - 7
    assert first["stage_state"]["held"]["batch_size"] == [7]  # plain data, no TensorDict
    _train(*common, "total_frames=80", f"resume={run}")
    ckpt = _ckpt(run)
    assert ckpt["frames"] == 80
    # the replay buffer came back with the checkpoint and kept filling
    assert ckpt["stage_state"]["replay"]["_storage"]["_len"] == 80 - 7
    assert ckpt["stage_state"]["boltzmann"]["steps"] == 80  # the schedule carried on
    assert ckpt["tables"]["main_visits"].sum() == 80
    rows = MetricsCSV(run / "metrics.csv").rows
    logged = [int(r["frames"]) for r in rows if r.get("train/temperature")]
    assert logged == [20, 40, 60, 80]
    evals = [r for r in rows if r.get("eval/success_rate") not in (None, "")]
    assert [int(r["frames"]) for r in evals] == [40, 80]
    assert 0.0 <= float(evals[-1]["eval/success_rate"]) <= 1.0
    assert (run / "report.png").stat().st_size > 0


def test_qlearn_keeper_learn_runs_its_three_stages(tmp_path):
    run = tmp_path / "run"
    _train(
        "recipe=qlearn_keeper_learn",
        "algo.goal_frames=30",
        "algo.keeper_frames=20",
        "total_frames=70",
        "eval_every=0",
        "checkpoint_every=0",
        f"run_dir={run}",
    )
    tables = _ckpt(run)["tables"]
    assert tables["goal"].shape == (11484, 9) and tables["keeper"].shape == (11, 9)
    # the combined state: ball-goal states with "occluded" (11745) x keeper states (11)
    assert tables["learn"].shape == (11745 * 11, 9)
    assert tables["learn_visits"].sum() == 20
    rows = MetricsCSV(run / "metrics.csv").rows
    assert {r["train/stage"] for r in rows if r.get("train/stage")} == {"0.0", "1.0", "2.0"}
    assert any(r.get("eval/steps_between_collisions") not in (None, "") for r in rows)


def test_qlearn_keeper_sum_reuses_earlier_runs(tmp_path):
    goal, keeper, run = tmp_path / "goal", tmp_path / "keeper", tmp_path / "sum"
    _train_here("recipe=qlearn_shoot", "total_frames=20", "eval_every=0", f"run_dir={goal}")
    _train_here("recipe=qlearn_avoid", "total_frames=20", "eval_every=0", f"run_dir={keeper}")
    out = _train(
        "recipe=qlearn_keeper_sum",
        f"algo.goal_run={goal}",
        f"algo.keeper_run={keeper}",
        "total_frames=10",
        f"run_dir={run}",
    )
    assert "eval/steps_between_collisions" in out.stdout
    assert torch.equal(_ckpt(run)["tables"]["goal"], _ckpt(goal)["tables"]["main"])


def test_qlearn_shoot_grid_keeps_the_papers_grid(tmp_path):
    # the reference recipe: 319 states on the 64 x 48, 58-degree camera
    run = tmp_path / "run"
    _train("recipe=qlearn_shoot_grid", "total_frames=20", "eval_every=0", f"run_dir={run}")
    ckpt = _ckpt(run)
    assert ckpt["tables"]["main"].shape == (319, 9)
    assert ckpt["config"]["env"]["width"] == 64 and ckpt["config"]["algo"]["design"] == "grid"


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        (["recipe=qlearn_keeper_sum", "env.keeper=false"], "env.keeper"),
        (["recipe=qlearn_shoot", "algo.alpha=0"], "algo.alpha"),
        (["recipe=qlearn_shoot", "algo.replay_batch=0"], "algo.replay_batch"),
        (["recipe=qlearn_shoot", "algo.design=fine"], "algo.design"),
        (["recipe=qlearn_shoot_lem", "algo.lem_start=0.5", "algo.lem_end=0.2"], "lem_end=0.2"),
    ],
)
def test_qlearn_checks_its_config_before_running(tmp_path, capsys, overrides, says):
    # in-process through the CLI's own entry: stopped before a run folder, naming the key
    from reverie.pipeline import cli

    run = tmp_path / "run"
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        cli.main(["train", *TINY, *overrides, f"run_dir={run}"])
    assert exit_.value.code != 0 and says in capsys.readouterr().err
    assert not run.exists()


def test_dqn_shoot_learns_from_48x64_pixels(tmp_path):
    run = tmp_path / "run"
    _train(
        "recipe=dqn_shoot",
        "total_frames=200",
        "algo.init_random_frames=100",
        "algo.depth=8",
        "algo.hidden=32",
        "algo.updates_per_batch=1",
        "buffer.size=400",
        "eval_every=200",
        "checkpoint_every=200",
        "logger.video=false",
        f"run_dir={run}",
    )
    ckpt = _ckpt(run)
    assert ckpt["frames"] == 200 and ckpt["buffer"]["len"] == 200
    rows = MetricsCSV(run / "metrics.csv").rows
    assert any(r.get("loss/dqn") not in (None, "") for r in rows)


def test_qlearn_with_windows_longer_than_a_batch(tmp_path):
    # 16-step windows over batches of 10 actions: the first batch has no complete window yet
    run = tmp_path / "run"
    _train("recipe=qlearn_shoot", "algo.n_steps=16", "total_frames=30", f"run_dir={run}")
    ckpt = _ckpt(run)
    assert ckpt["stage_state"]["replay"]["_storage"]["_len"] == 30 - 15
    assert ckpt["stage_state"]["held"]["batch_size"] == [15]


def test_the_controller_demonstrates_in_the_learners_own_state_and_actions():
    from omegaconf import OmegaConf

    from reverie.algos.tabular import BALL_GOAL, demonstrations, design_state, make_soccer_env

    env_cfg = OmegaConf.load(
        __import__("importlib.resources").resources.files("reverie.recipes")
        / "env"
        / "soccer_shoot_wide.yaml"
    )
    env_cfg = {k: v for k, v in OmegaConf.to_container(env_cfg).items() if k != "defaults"}
    design = design_state("wide_near", env_cfg)
    env = make_soccer_env(env_cfg, (BALL_GOAL,), seed=0, max_repeats=30, design=design)
    data, scored = demonstrations(env, 6, seed=0, gamma=0.8, n_steps=8)
    env.close()
    # the true-state controller scores from starts spread from the goal mouth to anywhere
    assert scored >= 4
    # one row per action the controller took, in the learner's terms: a discrete state, a
    # one-hot primitive repeated until the state changed, an n-step return of <= 8 actions
    assert data["action"].sum(-1).eq(1).all() and data["next", "repeats"].ge(1).all()
    assert int(data[BALL_GOAL].max()) < 11484
    steps = data["steps_to_next_obs"].reshape(-1)
    assert steps.ge(1).all() and steps.le(8).all()
    assert float(data["next", "reward"].max()) > 0  # goals are in the returns


def test_demonstrations_reach_the_table(tmp_path):
    common = ["recipe=qlearn_shoot", "total_frames=40", "eval_every=0", "checkpoint_every=40"]
    common += ["env.time_limit=300"]  # trials long enough for the controller to score
    tables = {}
    for trials in (0, 8):
        run = tmp_path / f"demos{trials}"
        _train_here(*common, f"algo.demo_trials={trials}", f"run_dir={run}")
        tables[trials] = _ckpt(run)["tables"]["main"]
    # 40 exploring actions seldom score; the controller's 8 trials put value where it pushed
    valued = {k: int((t > 0).sum()) for k, t in tables.items()}
    assert valued[8] >= 10 and valued[8] > 5 * valued[0], valued
    rows = MetricsCSV(tmp_path / "demos8" / "metrics.csv").rows
    shown = [r for r in rows if r.get("train/demo_transitions") not in (None, "")]
    assert float(shown[0]["train/demo_transitions"]) > 8


def test_handed_over_trials_reach_the_log_and_a_bad_share_is_refused(tmp_path):
    run = tmp_path / "run"
    args = ["recipe=qlearn_shoot", "total_frames=40", "eval_every=0", "checkpoint_every=40"]
    _train_here(*args, "algo.handover_share=1.0", "algo.handover_actions=2", f"run_dir={run}")
    shares = [
        float(r["train/handover_share"])
        for r in MetricsCSV(run / "metrics.csv").rows
        if r.get("train/handover_share") not in (None, "")
    ]
    assert shares and max(shares) > 0.3  # every trial is handed over by its third action
    from reverie.pipeline.cli import compose_run_config, validate

    bad = compose_run_config(["recipe=qlearn_shoot", "algo.handover_share=1.5"])
    with pytest.raises(ValueError, match=r"algo.handover_share must be in \[0, 1\], got 1.5"):
        validate(bad)


def test_the_expert_labels_are_the_controllers_choice_and_its_margin_reaches_the_table(tmp_path):
    from omegaconf import OmegaConf

    from reverie.algos.tabular import BALL_GOAL, design_state, expert_labels, make_soccer_env
    from reverie.envs.soccer_controller import ShootController

    cfg = OmegaConf.load(
        __import__("importlib.resources").resources.files("reverie.recipes")
        / "env"
        / "soccer_shoot_wide.yaml"
    )
    cfg = {k: v for k, v in OmegaConf.to_container(cfg).items() if k != "defaults"}
    env = make_soccer_env(
        {**cfg, "mission": 1.0}, (BALL_GOAL,), seed=0, max_repeats=30,
        design=design_state("wide_near", cfg),
    )  # fmt: skip
    data = env.rollout(40, break_when_any_done=False)
    env.close()
    # the label of each action is what the true-state controller picks at its first step
    wanted = ShootController()(data.clone())["action"].float().argmax(-1)
    assert torch.equal(expert_labels(data), wanted)
    assert len(set(wanted.tolist())) > 1  # the starts differ: not one constant label
    # in the loop, the margin on the learner's own labelled states moves the table
    tables = {}
    for weight in (0.0, 1.0):
        run = tmp_path / f"w{weight}"
        labels = ["algo.expert_labels=true"] if weight else []
        args = ["recipe=qlearn_shoot", "total_frames=60", "eval_every=0", "checkpoint_every=60"]
        _train_here(*args, f"algo.expert_weight={weight}", *labels, "seed=1", f"run_dir={run}")
        tables[weight] = _ckpt(run)["tables"]["main"]
    assert not torch.equal(tables[0.0], tables[1.0])
    rows = MetricsCSV(tmp_path / "w1.0" / "metrics.csv").rows
    assert any(r.get("loss/expert") not in (None, "") for r in rows)
    from reverie.pipeline.cli import compose_run_config, validate

    bad = compose_run_config(["recipe=qlearn_shoot", "algo.expert_labels=true"])
    with pytest.raises(ValueError, match="algo.expert_labels=true labels"):
        validate(bad)


def test_dagger_rounds_play_greedy_labelled_trials_and_count_them(tmp_path):
    run = tmp_path / "run"
    args = ["recipe=qlearn_shoot", "total_frames=60", "eval_every=0", "checkpoint_every=60"]
    rounds = ["algo.dagger_trials=2", "algo.dagger_every=20", "algo.expert_weight=5"]
    _train_here(*args, *rounds, f"run_dir={run}")
    rows = MetricsCSV(run / "metrics.csv").rows
    counted = [float(r["train/dagger_actions"]) for r in rows if r.get("train/dagger_actions")]
    # three rounds (at 20, 40 and 60 actions) of two trials, each at least one action long
    assert counted and counted[-1] >= 6
    assert _ckpt(run)["dagger_actions"] == counted[-1]  # a resumed run counts on from there
    replay = _ckpt(run)["stage_state"]["replay"]["_storage"]["_len"]
    assert replay > 60 - 7  # the labelled greedy transitions joined the collector's
    from reverie.pipeline.cli import compose_run_config, validate

    bad = compose_run_config(["recipe=qlearn_shoot", "algo.dagger_trials=3"])
    with pytest.raises(ValueError, match="algo.dagger_trials=3 labels greedy trials"):
        validate(bad)


def test_a_negative_demo_budget_is_refused():
    from hydra import compose, initialize_config_module

    from reverie.pipeline.cli import _register, validate

    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        cfg = compose("config", overrides=["recipe=qlearn_shoot", "algo.demo_trials=-1"])
    with pytest.raises(ValueError, match="algo.demo_trials must be >= 0, got -1"):
        validate(cfg)


def test_qlearn_sampled_evaluation_logs_greedy_beside(tmp_path):
    run = tmp_path / "run"
    sampled = ["algo.eval_exploration=random", "algo.temperature_relative=true"]
    _train("recipe=qlearn_shoot", "total_frames=20", "eval_every=20", *sampled, f"run_dir={run}")
    evals = [r for r in MetricsCSV(run / "metrics.csv").rows if r.get("eval/success_rate")]
    assert [int(r["frames"]) for r in evals] == [20]
    for key in ("eval/success_rate_greedy", "eval/timeout_rate_greedy", "eval/return_greedy"):
        assert evals[0].get(key) not in (None, ""), key
    bad = _train("recipe=qlearn_shoot", "algo.eval_exploration=sometimes", ok=False)
    assert bad.returncode == 2 and "eval_exploration" in bad.stderr


def test_a_learn_stage_left_without_frames_resumes_with_a_larger_budget(tmp_path):
    # regression: the keeper stage's schedule and held windows were saved under the learn
    # stage's name, and the resumed learn stage failed to load them (KeyError)
    run = tmp_path / "run"
    common = ["recipe=qlearn_keeper_learn", "algo.goal_frames=30", "algo.keeper_frames=20"]
    _train_here(*common, "total_frames=50", "eval_every=0", f"run_dir={run}")
    first = _ckpt(run)
    assert first["frames"] == 50 and first["stage_state"]["stage"] == "learn"
    assert "boltzmann" not in first["stage_state"] and first["stage_state"]["held"] is None
    _train(*common, "total_frames=70", "eval_every=0", f"resume={run}")
    ckpt = _ckpt(run)
    assert ckpt["frames"] == 70 and ckpt["tables"]["learn_visits"].sum() == 20
    assert ckpt["stage_state"]["boltzmann"]["steps"] == 20
