"""The replay buffer's cost is said before the work, and a disk too small refuses the run."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from reverie.pipeline import builders, cli


@pytest.fixture(scope="module")
def crafter():
    env = builders.make_env({"name": "crafter", "size": 32}, seed=0)
    yield env
    env.close()


def test_the_estimate_is_the_memory_mapped_storage_a_real_rollout_fills(crafter, tmp_path):
    size = 500
    estimate = builders.buffer_cost(crafter.fake_tensordict(), size)
    rb = builders.make_replay_buffer(
        OmegaConf.create({"size": size, "prefetch": 0}), tmp_path, batch_size=4
    )
    rb.extend(crafter.rollout(4))
    files = [f for f in (tmp_path / "buffer").rglob("*") if f.is_file()]
    laid_out = sum(f.stat().st_size for f in files)
    # the storage's files hold every row it will hold; only their metadata is extra
    assert laid_out == pytest.approx(estimate, rel=0.01)
    # pixels and next pixels, uint8, dominate a row
    assert estimate >= size * 2 * 32 * 32 * 3


def test_the_cost_is_printed_and_a_disk_too_small_refuses(crafter, tmp_path, capsys):
    out = builders.check_buffer_room(crafter.fake_tensordict(), 1000, tmp_path / "buffer")
    line = capsys.readouterr().out
    assert "replay buffer: 1000 transitions" in line and "on disk" in line
    assert out["bytes"] == builders.buffer_cost(crafter.fake_tensordict(), 1000)
    assert 0 < out["needed"] <= out["bytes"]
    with pytest.raises(ValueError, match=r"buffer.size=10000000000000 needs .* free"):
        builders.check_buffer_room(crafter.fake_tensordict(), 10**13, tmp_path / "buffer")


def test_the_cli_refuses_a_buffer_the_disk_cannot_hold_and_leaves_nothing(tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["train", "recipe=dqn_crafter_cpu", "buffer.size=10000000000000", f"run_dir={run}"]
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == cli.USAGE_ERROR
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "buffer.size=10000000000000" in err[0]
    assert not run.exists()
