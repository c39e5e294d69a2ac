"""The private-TorchRL helpers of ``reverie._shim``."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from reverie._shim import zero_unfilled
from reverie.pipeline.checkpoint import save_checkpoint


def test_rows_past_the_length_are_zeroed_so_a_checkpoint_of_the_buffer_is_kept(tmp_path):
    rb = ReplayBuffer(storage=LazyTensorStorage(10))
    rb.extend(TensorDict(reward=torch.arange(3.0).reshape(3, 1), batch_size=[3]))
    # what torch.empty may leave in rows never written: here, put there on purpose
    rb.storage._storage["reward"][3:] = float("nan")
    try:
        save_checkpoint({"replay": rb.state_dict()}, tmp_path)
    except FloatingPointError as err:  # the guard refuses the leftover NaN
        assert "holds NaN or inf" in str(err)
    else:
        raise AssertionError("the non-finite guard let leftover NaN rows through")
    zero_unfilled(rb)
    stored = rb.storage._storage["reward"]
    assert torch.equal(stored[:3].reshape(-1), torch.arange(3.0))
    assert torch.equal(stored[3:], torch.zeros(7, 1))
    save_checkpoint({"replay": rb.state_dict()}, tmp_path)  # now written
    assert (tmp_path / "checkpoints" / "last.pt").exists()
