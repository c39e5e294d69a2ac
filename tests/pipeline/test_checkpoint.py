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
    with pytest.raises(TypeError, match="pickle"):
        save_checkpoint({"frames": 2, "bad": threading.Lock()}, tmp_path)
    assert load_checkpoint(tmp_path)["frames"] == 1
    assert [p.name for p in (tmp_path / "checkpoints").iterdir()] == ["last.pt"]


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="No checkpoint"):
        load_checkpoint(tmp_path)
