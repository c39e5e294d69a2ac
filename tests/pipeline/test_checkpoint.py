from __future__ import annotations

import threading

import pytest
import torch

from reverie.pipeline.checkpoint import load_checkpoint, save_checkpoint


def test_round_trip(tmp_path):
    save_checkpoint({"frames": 7, "w": torch.arange(3)}, tmp_path)
    ckpt = load_checkpoint(tmp_path)
    assert ckpt["frames"] == 7 and torch.equal(ckpt["w"], torch.arange(3))


def test_failed_save_keeps_previous_and_leaves_no_temp(tmp_path):
    save_checkpoint({"frames": 1}, tmp_path)
    with pytest.raises(TypeError, match="entry /bad is a _thread.lock"):
        save_checkpoint({"frames": 2, "bad": threading.Lock()}, tmp_path)
    assert load_checkpoint(tmp_path)["frames"] == 1
    assert [p.name for p in (tmp_path / "checkpoints").iterdir()] == ["last.pt"]


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="No checkpoint"):
        load_checkpoint(tmp_path)


class _Payload:
    """Pickles to a call that creates a file: what a hostile ``last.pt`` could carry."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_checkpoint_carrying_code_is_refused_and_its_code_never_runs(tmp_path):
    from reverie.pipeline.checkpoint import UnsafeCheckpointError

    marker = tmp_path / "payload_ran"
    folder = tmp_path / "run" / "checkpoints"
    folder.mkdir(parents=True)
    torch.save({"frames": 3, "w": torch.ones(2), "x": _Payload(marker)}, folder / "last.pt")
    with pytest.raises(UnsafeCheckpointError, match="Refusing to load .*last.pt.*could run code"):
        load_checkpoint(tmp_path / "run")
    assert not marker.exists()
    # the payload is real: an unsafe load runs it
    torch.load(folder / "last.pt", weights_only=False)
    assert marker.exists()
