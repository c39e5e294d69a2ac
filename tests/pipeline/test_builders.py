from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import RandomPolicy

from reverie._shim import buffer_state, reopen_buffer
from reverie.pipeline import builders, cli
from reverie.pipeline.config import OptimConfig
from reverie.pipeline.runs import WorkerCrashError, close_collector, sync_weights, watch_workers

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


@pytest.mark.slow
def test_a_worker_killed_between_batches_is_named_by_the_next_weight_sync():
    # torchrl's wait for the workers' acknowledgements has no end: a dead worker held the run
    crafter = {"name": "crafter", "size": 32, "length": 30}
    env = builders.make_env(crafter, seed=0)
    algo = OmegaConf.load(Path(cli.__file__).parent.parent / "recipes" / "algo" / "dqn.yaml")
    algo.pop("defaults")
    algo.depth, algo.hidden = 8, 32
    policy = builders.make_dqn(algo, env)[1]
    cfg = OmegaConf.create({"frames_per_batch": 40, "workers": 2})
    fns = [builders.env_factory(crafter, seed=i) for i in range(2)]
    collector = builders.make_collector(cfg, fns, policy, total_frames=400, seed=0)
    try:
        stream = watch_workers(collector, lambda: "at the test's batch 1")
        next(stream)
        sync_weights(collector, lambda: "at the test's batch 1")  # both alive: acknowledged
        victim = collector.procs[1]
        os.kill(victim.pid, signal.SIGKILL)
        victim.join(30)
        start = time.monotonic()
        with pytest.raises(WorkerCrashError) as err:
            sync_weights(collector, lambda: "at the test's batch 1")
        assert time.monotonic() - start < 30
        assert f"env worker 1 (pid {victim.pid}, killed by signal 9)" in str(err.value)
        assert str(err.value).endswith("at the test's batch 1")
        assert not collector.procs[0].is_alive()  # the other one is stopped, not orphaned
    finally:
        close_collector(collector)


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
        cfg = OmegaConf.structured(OptimConfig(name=name, lr=0.1))
        assert builders.make_optimizer(cfg, params).defaults["lr"] == 0.1
    bad = OmegaConf.create({**OmegaConf.to_container(cfg), "name": "rmsprop"})
    with pytest.raises(ValueError, match="rmsprop"):
        builders.make_optimizer(bad, params)


def test_wandb_offline_unless_mode_set(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    cfg = OmegaConf.create({"backend": "wandb", "project": "reverie-test"})
    logger = builders.make_logger(cfg, tmp_path, exp_name="t", config={"a": 1})
    import os

    assert os.environ["WANDB_MODE"] == "offline"
    logger.log_scalar("train/x", 1.0, step=1)
    logger.experiment.finish()
    assert list((tmp_path / "wandb").glob("offline-run-*"))
