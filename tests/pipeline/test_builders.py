from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import RandomPolicy

from reverie._shim import buffer_state, reopen_buffer
from reverie.pipeline import builders

DMC = OmegaConf.create({"name": "dmc", "domain": "reacher", "task": "easy", "size": 32})


@pytest.mark.slow
def test_single_and_multi_process_collectors():
    env = builders.make_env(DMC, seed=0)
    policy = RandomPolicy(env.full_action_spec)
    for workers in (1, 2):
        cfg = OmegaConf.create({"frames_per_batch": 40, "workers": workers})
        fns = [builders.env_factory(DMC, seed=i) for i in range(workers)]
        collector = builders.make_collector(cfg, fns, policy, total_frames=80, seed=0)
        batches = list(collector)
        collector.shutdown()
        assert [b.numel() for b in batches] == [40, 40]
        assert batches[0]["pixels"].dtype == torch.uint8
        assert batches[0]["pixels"].shape[-3:] == (32, 32, 3)


def test_collector_rejects_bad_worker_count():
    cfg = OmegaConf.create({"frames_per_batch": 10, "workers": 0})
    with pytest.raises(ValueError, match="collector.workers"):
        builders.make_collector(cfg, [], None, total_frames=10)


def test_replay_buffer_reopens_its_memmap(tmp_path):
    cfg = OmegaConf.create({"size": 50, "prefetch": 0})
    rb = builders.make_replay_buffer(cfg, tmp_path, batch_size=4)
    data = TensorDict(
        pixels=torch.arange(30, dtype=torch.uint8).view(30, 1, 1, 1).expand(30, 8, 8, 3).clone(),
        batch_size=[30],
    )
    rb.extend(data)
    state = buffer_state(rb)
    assert state == {"len": 30, "cursor": 30, "write_count": 30}
    again = builders.make_replay_buffer(cfg, tmp_path, batch_size=4)
    reopen_buffer(again, tmp_path / "buffer", state)
    assert len(again) == 30
    assert torch.equal(again.storage[:30]["pixels"], data["pixels"])
    again.extend(data[:5])
    assert len(again) == 35
    with pytest.raises(FileNotFoundError, match="No replay buffer"):
        reopen_buffer(again, tmp_path / "nothing", state)


def test_optimizer_builder():
    params = [torch.nn.Parameter(torch.zeros(2))]
    for name in ("adam", "adamw", "sgd"):
        cfg = OmegaConf.create({"name": name, "lr": 0.1, "eps": 1e-8, "weight_decay": 0.0})
        assert builders.make_optimizer(cfg, params).defaults["lr"] == 0.1
    with pytest.raises(ValueError, match="rmsprop"):
        builders.make_optimizer(OmegaConf.create({"name": "rmsprop", "lr": 0.1}), params)


def test_wandb_offline_unless_mode_set(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    cfg = OmegaConf.create({"backend": "wandb", "project": "reverie-test"})
    logger = builders.make_logger(cfg, tmp_path, exp_name="t", config={"a": 1})
    import os

    assert os.environ["WANDB_MODE"] == "offline"
    logger.log_scalar("train/x", 1.0, step=1)
    logger.experiment.finish()
    assert list((tmp_path / "wandb").glob("offline-run-*"))
