"""Collection through Ray (issue 14, item 1): 2 remote workers on a local Ray, real Crafter.

One local Ray with 2 CPUs serves the module (a fixture); the collectors join it, but for one
DQN run that starts a Ray of its own in its own process (``collector.ray_address=null``). The
fixture asks for the loopback address, but Ray 2.60 on Linux resolves ``127.0.0.1`` to the
machine's own address (``services.resolve_ip_for_localhost``).

Checked: the frame count, that each worker plays its own seeded worlds, that trajectory ids do
not collide across workers, that a weight update reaches the workers' policies (the most
reported fault of distributed collectors), that DQN and Dreamer train, stop and resume with
exact frame counts, and that a killed worker stops the run with an error naming it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from reverie.pipeline import builders, cli
from reverie.pipeline.config import CollectorConfig
from reverie.pipeline.recorder import MetricsCSV
from reverie.pipeline.runs import WorkerCrashError, watch_workers

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow

CRAFTER = {"name": "crafter", "size": 32, "length": 30}
DQN_TINY = [
    "recipe=dqn_crafter_cpu",
    "collector=ray",
    "env.size=32",
    "env.length=100",
    "algo.init_random_frames=200",
    "algo.depth=8",
    "algo.hidden=32",
    "algo.updates_per_batch=1",
    "eval_every=0",
    "logger.log_every=200",
    "logger.progress=false",
    "logger.video=false",
    "threads=1",
]


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs and no dashboard; yields its address, shuts it down after."""
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        log_to_driver=False,
    )
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def _dqn_policy(env):
    algo = OmegaConf.load(Path(cli.__file__).parent.parent / "recipes" / "algo" / "dqn.yaml")
    algo.pop("defaults")
    algo.depth, algo.hidden = 8, 32
    return builders.make_dqn(algo, env)[1]


def _ckpt(run: Path) -> dict:
    return torch.load(run / "checkpoints" / "last.pt", weights_only=False)


def test_two_ray_workers_seed_apart_keep_ids_apart_get_new_weights_and_die_named(local_ray):
    env = builders.make_env(CRAFTER, seed=0)
    policy = _dqn_policy(env)
    # channels-last conv weights, as the world model keeps them: gloo sends contiguous ones only
    policy[0].module[0].module.encoder.to(memory_format=torch.channels_last)
    cfg = OmegaConf.structured(CollectorConfig(frames_per_batch=40, workers=2, backend="ray"))
    fns = [builders.env_factory(CRAFTER, seed=i) for i in range(2)]
    collector = builders.make_collector(cfg, fns, policy, total_frames=400, seed=0)
    head = policy[0].module[0].module.head[-1]  # the Q head's last Linear layer
    stream = watch_workers(collector, lambda: "test")
    try:
        batches = [next(stream)]
        # one update: action 5 wins every Q comparison, and no exploration is left
        with torch.no_grad():
            head.weight.zero_()
            head.bias.copy_(torch.arange(17.0) == 5)
        policy[-1].eps.fill_(0.0)
        new_weights = TensorDict.from_module(policy).clone()
        batches += [next(stream), next(stream)]
        remote = collector.get_distant_attr("policy")
        # a worker killed between batches: the next weight send meets its closed connection
        victim = _ray_collector_pids()[-1]
        os.kill(victim, signal.SIGKILL)
        with pytest.raises(
            WorkerCrashError, match=rf"Ray env worker [01] \(actor \w+, pid {victim}"
        ):
            next(stream)
    finally:
        collector.shutdown()
    assert [tuple(b.shape) for b in batches] == [(2, 20)] * 3
    assert sum(b.numel() for b in batches) == 120
    # each worker its own seeded worlds: the two rows start from different frames
    first = batches[0]["pixels"]
    assert not torch.equal(first[0, 0], first[1, 0])
    # trajectory ids: every id belongs to one worker only
    owners: dict[int, set[int]] = {}
    for b in batches:
        for w in range(2):
            for i in b["collector", "traj_ids"][w].unique().tolist():
                owners.setdefault(i, set()).add(w)
    assert all(len(w) == 1 for w in owners.values()), owners
    # 60 frames per worker of episodes that end by 30: two trajectories each, at least
    for worker in (0, 1):
        assert sum(w == {worker} for w in owners.values()) >= 2
    # the first batch was epsilon-random; after the update both workers act greedily on it
    assert not (batches[0]["action"].float().argmax(-1) == 5).all()
    for b in batches[1:]:
        assert (b["action"].float().argmax(-1) == 5).all()
    for worker_policy in remote:
        assert (TensorDict.from_module(worker_policy) == new_weights).all()


def test_dqn_on_its_own_local_ray_stops_then_resumes_on_a_joined_one_with_exact_frames(
    tmp_path, local_ray
):
    run = tmp_path / "run"
    common = [*DQN_TINY, "checkpoint_every=200", "buffer.size=2000", "total_frames=600"]
    # a process of its own, where no Ray runs yet: collector.ray_address=null starts one;
    # Ctrl-C once it has a checkpoint, as a user stopping the run would
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", *common, f"run_dir={run}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not (run / "checkpoints" / "last.pt").exists():
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.time() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    assert "Started a local Ray instance" in err
    stopped = _ckpt(run)
    assert 200 <= stopped["frames"] < 600 and stopped["frames"] % 100 == 0
    assert stopped["buffer"]["len"] == stopped["frames"]

    # resumed in another process that joins the module's Ray by its address
    cmd = [*cmd[:-1], f"collector.ray_address={local_ray}", f"resume={run}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Connected to Ray cluster" in out.stderr and "Started a local" not in out.stderr
    resumed = _ckpt(run)
    assert resumed["frames"] == 600 and resumed["buffer"]["len"] == 600
    rows = MetricsCSV(run / "metrics.csv").rows
    # a log row every 200 frames across the stop, none twice, none missing
    assert [int(r["frames"]) for r in rows if r.get("train/epsilon")] == [200, 400, 600]
    assert any(r.get("loss/dqn") not in (None, "") for r in rows)


def test_more_workers_than_the_cluster_has_cpus_are_refused_before_any_actor(local_ray):
    cfg = OmegaConf.structured(CollectorConfig(frames_per_batch=30, workers=3, backend="ray"))
    fns = [builders.env_factory(CRAFTER, seed=i) for i in range(3)]
    with pytest.raises(ValueError, match=r"collector.workers=3 needs a CPU .* has 2 in all"):
        builders.make_collector(cfg, fns, None, total_frames=30)


def test_ray_init_config_starts_a_local_ray_big_enough_or_joins_the_address():
    config = builders.ray_init_config(OmegaConf.create({"workers": 64, "ray_address": None}))
    assert config["address"] == "local" and config["num_cpus"] == max(64, os.cpu_count())
    assert not config["include_dashboard"]
    auto = OmegaConf.create({"workers": 2, "ray_address": "auto"})
    assert builders.ray_init_config(auto) == {"address": "auto"}


def test_dreamer_through_two_ray_workers_trains_and_resumes(tmp_path, local_ray):
    run = tmp_path / "run"
    # two Ray actors of 2 envs each, every env with its own model state in the tensordict:
    # four replay streams
    common = [
        "recipe=dreamer_crafter",
        "collector=ray",
        "collector.workers=2",
        "collector.frames_per_batch=64",
        "env.num_envs=2",
        "env.size=32",
        "env.length=100",
        "algo.size=tiny",
        "algo.batch_size=2",
        "algo.batch_length=16",
        "algo.init_random_frames=128",
        "algo.horizon=4",
        "buffer.size=1000",
        "eval_episodes=1",
        "eval_max_steps=30",
        "eval_every=0",
        "logger.log_every=64",
        "logger.progress=false",
        "logger.video=false",
    ]
    cli.main(["train", *common, "total_frames=192", f"run_dir={run}"])
    assert _ckpt(run)["frames"] == 192
    cli.main(["train", *common, "total_frames=256", f"resume={run}"])
    ckpt = _ckpt(run)
    assert ckpt["frames"] == 256 and ckpt["buffer"]["len"] == 256
    rows = MetricsCSV(run / "metrics.csv").rows
    assert [int(r["frames"]) for r in rows if r.get("loss/actor")] == [128, 192, 256]
    # time-major rows, t * 4 + stream: each stream's episode starts at t = 0 and goes on
    starts = TensorDict.load_memmap(run / "buffer")["is_init"][:192].reshape(48, 4)
    assert starts[0].all() and not starts[1:].any()


def _ray_collector_pids() -> list[int]:
    """The processes of this Ray's collector actors (Ray titles them ``ray::Collector...``)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(
                b"ray::Collector"
            ):
                pids.append(int(proc.name))
        except OSError:  # a process that ended while it was read
            continue
    return sorted(pids)
