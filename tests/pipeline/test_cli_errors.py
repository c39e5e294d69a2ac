"""A user's error ends the CLI with one line on stderr and exit status 2, and leaves no folder.

The refusals run in-process through ``reverie.pipeline.cli.main``, with real recipes and a real
Crafter env: the bad value is caught where the code meets it, not mocked.
"""

from __future__ import annotations

import pytest
import torch

from reverie.pipeline import cli
from tests.pipeline.refusals import refused as _refused


def test_a_bad_env_value_is_one_line_and_creates_no_run_folder(tmp_path, capsys):
    run = tmp_path / "new" / "nested" / "run"
    line = _refused(capsys, ["train", "recipe=dqn_crafter_cpu", "env.size=-5", f"run_dir={run}"])
    assert line.startswith("reverie train: ") and "-5" in line and "18" in line
    assert "Traceback" not in line
    # nothing the command made is left: not the run folder, not its new parents
    assert list(tmp_path.iterdir()) == []


def test_a_folder_that_existed_before_the_refused_run_stays(tmp_path, capsys):
    run = tmp_path / "mine"
    run.mkdir()
    (run / "notes.txt").write_text("kept")
    _refused(capsys, ["train", "recipe=dqn_crafter_cpu", "env.size=-5", f"run_dir={run}"])
    assert (run / "notes.txt").read_text() == "kept"


def test_resume_of_a_missing_folder_is_refused_and_creates_nothing(tmp_path, capsys):
    missing = tmp_path / "no_such_run"
    line = _refused(capsys, ["train", f"resume={missing}"])
    assert "has no checkpoint" in line and str(missing) in line
    assert not missing.exists()


def test_resume_of_a_damaged_checkpoint_is_one_line_and_keeps_the_file(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"not a checkpoint")
    line = _refused(capsys, ["train", "recipe=dqn_crafter_cpu", f"resume={run}"])
    assert "cannot be read" in line and "previous.pt" in line
    assert (run / "checkpoints" / "last.pt").read_bytes() == b"not a checkpoint"


def test_hydra_full_error_shows_the_exception_instead(tmp_path, monkeypatch):
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(ValueError, match="has no checkpoint"):
        cli.main(["train", f"resume={tmp_path / 'missing'}"])


def test_an_unknown_recipe_exits_with_the_usage_status(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["train", "recipe=no_such_recipe"])
    assert exit_.value.code == cli.USAGE_ERROR
    assert "no_such_recipe" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["no_such_command"], "unknown command 'no_such_command'"),
        (["eval"], "give the run folder first"),
        (["eval", "RUN", "goal_image=x.png", "colour=red"], "allowed options are goal_image"),
        (["demos", "task=wood", "episodes=many"], "invalid literal"),
        (["demos", "task=juggling", "episodes=1"], "allowed: "),
    ],
)
def test_the_other_commands_refuse_in_one_line(tmp_path, capsys, monkeypatch, argv, expected):
    monkeypatch.chdir(tmp_path)
    line = _refused(capsys, argv)
    assert expected in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is here")
def test_a_gpu_asked_for_where_there_is_none_is_refused_before_any_work(tmp_path, capsys):
    run = tmp_path / "run"
    line = _refused(capsys, ["train", "recipe=dqn_crafter_cpu", "device=cuda", f"run_dir={run}"])
    assert "device='cuda' asks for a GPU" in line
    assert not run.exists()
