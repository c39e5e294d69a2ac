"""Bad collector and launcher input (issue 14): one line naming the key, status 2, no folder.

As in ``test_cli_errors.py``, the refusals run in-process through ``reverie.pipeline.cli.main``
with real recipes. "Ray is not installed" is made real the way Python itself spells it: a
``None`` entry in ``sys.modules`` makes ``import ray`` raise ``ImportError``.
"""

from __future__ import annotations

import shutil
import socket
import sys

import pytest

from reverie.pipeline import cli
from tests.pipeline.refusals import refused as _refused


def _closed_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_ray_backend_without_ray_installed_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    run = tmp_path / "run"
    line = _refused(capsys, ["train", "recipe=dqn_crafter_cpu", "collector=ray", f"run_dir={run}"])
    assert "collector.backend=ray needs Ray" in line and "allowed without it: local" in line
    assert not run.exists()


def test_an_unreachable_ray_address_is_refused_before_any_work(tmp_path, capsys):
    pytest.importorskip("ray")
    run = tmp_path / "run"
    address = f"127.0.0.1:{_closed_port()}"
    argv = ["train", "recipe=dqn_crafter_cpu", "collector=ray", f"run_dir={run}"]
    line = _refused(capsys, [*argv, f"collector.ray_address={address}"])
    assert f"collector.ray_address='{address}' cannot be reached" in line
    assert "allowed: null (start a local Ray)" in line
    assert not run.exists()
    line = _refused(capsys, [*argv, "collector.ray_address=nowhere"])
    assert "is not HOST:PORT" in line


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (["recipe=rig_reacher", "collector=ray", "collector.workers=1"], "not allowed for rig"),
        (["recipe=bc_wood", "collector=ray"], "not allowed for bc"),
        (["recipe=dqn_crafter_cpu", "collector=ray", "collector.frames_per_batch=101"], "101"),
        (["recipe=dqn_crafter_cpu", "collector.ray_address=auto"], "read only with"),
    ],
)
def test_ray_collection_where_it_cannot_work_is_refused(tmp_path, capsys, overrides, expected):
    pytest.importorskip("ray")
    run = tmp_path / "run"
    line = _refused(capsys, ["train", *overrides, f"run_dir={run}"])
    assert line.startswith("reverie train: collector.") and expected in line
    assert not run.exists()


@pytest.mark.skipif(shutil.which("srun") is not None, reason="Slurm is here")
def test_a_slurm_sweep_without_slurm_is_refused_before_hydra_makes_a_folder(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    argv = ["train", "-m", "hydra/launcher=submitit_slurm", "recipe=dqn_crafter_cpu"]
    line = _refused(capsys, [*argv, "seed=0,1"])
    assert "hydra/launcher=submitit_slurm needs Slurm" in line and "submitit_local" in line
    assert list(tmp_path.iterdir()) == []


def test_an_unknown_backend_is_stopped_by_the_schema_naming_the_choices(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["train", "recipe=dqn_crafter_cpu", "collector.backend=spark"])
    assert exit_.value.code == cli.USAGE_ERROR
    err = capsys.readouterr().err
    assert "full_key: collector.backend" in err and "expected one of [local, ray]" in err
