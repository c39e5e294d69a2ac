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
    with pytest.raises(
        UnsafeCheckpointError, match="Refusing to load .*last.pt: it holds io.open.*could run code"
    ):
        load_checkpoint(tmp_path / "run")
    assert not marker.exists()
    # the payload is real: an unsafe load runs it
    torch.load(folder / "last.pt", weights_only=False)
    assert marker.exists()


def test_the_replaced_checkpoint_is_kept_and_a_damaged_last_falls_back_to_it(tmp_path):
    from reverie.pipeline.checkpoint import has_checkpoint

    save_checkpoint({"frames": 100, "w": torch.zeros(3)}, tmp_path)
    save_checkpoint({"frames": 200, "w": torch.ones(3)}, tmp_path)
    folder = tmp_path / "checkpoints"
    assert sorted(p.name for p in folder.iterdir()) == ["last.pt", "previous.pt"]
    assert load_checkpoint(tmp_path)["frames"] == 200
    # a truncated last.pt (a broken copy): the previous one, with a warning naming its frames
    data = (folder / "last.pt").read_bytes()
    (folder / "last.pt").write_bytes(data[: len(data) // 2])
    with pytest.warns(UserWarning, match="last.pt cannot be read.*at 100 frames"):
        ckpt = load_checkpoint(tmp_path)
    assert ckpt["frames"] == 100 and torch.equal(ckpt["w"], torch.zeros(3))
    # a crash between the two renames of a save leaves only previous.pt
    (folder / "last.pt").unlink()
    assert has_checkpoint(tmp_path)
    with pytest.warns(UserWarning, match="last.pt is missing.*at 100 frames"):
        assert load_checkpoint(tmp_path)["frames"] == 100
    # both damaged: a clear error, not torch's zip message
    (folder / "last.pt").write_bytes(b"not a checkpoint")
    (folder / "previous.pt").write_bytes(b"nor this")
    with pytest.raises(ValueError, match="last.pt cannot be read.*previous.pt cannot be read"):
        load_checkpoint(tmp_path)


def test_a_payload_in_last_is_refused_not_passed_over_for_previous(tmp_path):
    from reverie.pipeline.checkpoint import UnsafeCheckpointError

    save_checkpoint({"frames": 1}, tmp_path)
    save_checkpoint({"frames": 2}, tmp_path)
    marker = tmp_path / "payload_ran"
    torch.save({"frames": 3, "x": _Payload(marker)}, tmp_path / "checkpoints" / "last.pt")
    with pytest.raises(UnsafeCheckpointError):
        load_checkpoint(tmp_path)
    assert not marker.exists()
