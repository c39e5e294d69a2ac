"""Builders from config nodes: env, collector, replay buffer, logger, optimiser and loss.

Each builder takes its own config node (``cfg.env``, ``cfg.collector``, ...), so recipes stay
declarative and a user can call any builder from their own code.
"""

from __future__ import annotations

import copy
import functools
import itertools
import os
import queue
import shutil
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector
from torchrl.data import LazyMemmapStorage, ReplayBuffer
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate
from torchrl.weight_update import SharedMemWeightSyncScheme

from reverie import envs
from reverie.modules.encoders import PixelQNetwork
from reverie.pipeline.config import choice

__all__ = [
    "make_env",
    "env_options",
    "env_factory",
    "make_collector",
    "make_ray_collector",
    "WatchedWeightSyncScheme",
    "ray_init_config",
    "make_replay_buffer",
    "buffer_cost",
    "check_buffer_room",
    "make_logger",
    "make_optimizer",
    "optim_group",
    "make_dqn",
    "learner_device",
    "to_learner",
]


def env_options(node: Any) -> dict[str, Any]:
    """A config node (``cfg.env``) as a plain dict, enums as their strings: env keywords.

    Example:
        >>> env_options(OmegaConf.create({"name": "soccer", "fovy": 140}))
        {'name': 'soccer', 'fovy': 140}
    """
    if isinstance(node, DictConfig):
        return OmegaConf.to_container(node, resolve=True, enum_to_str=True)
    return dict(node)


def make_env(
    env_cfg: Any, *, seed: int | None = None, transforms: Sequence[Transform] = ()
) -> EnvBase:
    """Build the env that ``env_cfg`` names, with ``transforms`` appended.

    Args:
        env_cfg: a node with ``name`` and the env's keyword arguments (``cfg.env``).
        seed: the env seed.
        transforms: transforms to append; with none the bare env is returned, since every
            transform costs time on each step.
    """
    kwargs = env_options(env_cfg)
    name = kwargs.pop("name")
    env = envs.make_env(name, seed=seed, **kwargs)
    if transforms:
        env = TransformedEnv(env, Compose(*transforms))
    return env


def _build_env(env_cfg: dict[str, Any], seed: int | None) -> EnvBase:
    return make_env(env_cfg, seed=seed)


def env_factory(env_cfg: Any, seed: int | None = None) -> Callable[[], EnvBase]:
    """Return a picklable function that builds the env, for collector worker processes."""
    return functools.partial(_build_env, env_options(env_cfg), seed)


def make_collector(
    collector_cfg: Any,
    env_fns: Sequence[Callable[[], EnvBase]],
    policy: Callable,
    *,
    total_frames: int,
    init_random_frames: int = 0,
    seed: int = 0,
    stack_workers: bool = False,
) -> BaseCollector:
    """Build torchrl's ``Collector``, ``MultiSyncCollector`` or ``RayCollector``.

    ``backend=local`` gives a ``Collector``, or a ``MultiSyncCollector`` when ``workers > 1``;
    ``backend=ray`` gives :func:`make_ray_collector`'s ``RayCollector``, with ``workers`` actors.

    Args:
        collector_cfg: ``cfg.collector`` (``frames_per_batch``, ``workers``, ``backend``,
            ``ray_address``).
        env_fns: one env builder per worker (the first is used by a single collector).
        policy: the exploration policy.
        total_frames: frames to collect before the iterator stops.
        init_random_frames: frames taken with a uniform random policy first.
        seed: collector seed (each worker's env gets its own offset of it).
        stack_workers: a ``MultiSyncCollector`` stacks its workers' batches on a first
            dimension, ``(workers, ...)``, as ``RayCollector`` does, instead of concatenating
            them; a sequence learner then keeps each worker's frames a stream of their own.
    """
    workers = int(collector_cfg.workers)
    if workers < 1:
        raise ValueError(f"collector.workers must be >= 1, got {workers}.")
    if len(env_fns) < workers:
        raise ValueError(f"Need {workers} env builders, got {len(env_fns)}.")
    if _backend(collector_cfg) == "ray":
        return make_ray_collector(
            collector_cfg,
            env_fns,
            policy,
            total_frames=total_frames,
            init_random_frames=init_random_frames,
            seed=seed,
        )
    common = dict(
        frames_per_batch=int(collector_cfg.frames_per_batch),
        total_frames=int(total_frames),
        init_random_frames=int(init_random_frames) or None,
        # reverie envs carry what their policies need; nothing is appended behind the user
        auto_register_policy_transforms=False,
    )
    if workers == 1:
        collector = Collector(env_fns[0], policy, **common)
    else:
        cat = "stack" if stack_workers else -1
        # a policy without weights (a random one) has nothing to send, as in torchrl
        scheme = WatchedWeightSyncScheme() if isinstance(policy, torch.nn.Module) else None
        collector = MultiSyncCollector(
            list(env_fns[:workers]),
            policy,
            cat_results=cat,
            weight_sync_schemes={"policy": scheme} if scheme is not None else None,
            **common,
        )
        if scheme is not None:
            scheme.watch(collector.procs)
    collector.set_seed(seed)
    return collector


class WatchedWeightSyncScheme(SharedMemWeightSyncScheme):
    """torchrl's shared-memory weight sync, whose wait for the workers' replies watches them.

    After an update the learner waits for every worker's acknowledgement, and torchrl's wait
    has no end: a worker killed meanwhile (by the OOM killer, say) would hold the run forever.
    Here the wait polls each reply once a second and, once :meth:`watch` has been given the
    collector's worker processes, raises ``RuntimeError`` as soon as one of them has died;
    :func:`~reverie.pipeline.runs.sync_weights` turns that into an error naming the worker.
    """

    def __init__(self, *args, poll_s: float = 1.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.poll_s = poll_s
        self._procs: Sequence[Any] = ()

    def watch(self, procs: Sequence[Any]) -> None:
        """Watch ``procs`` (the collector's worker processes) while waiting for replies."""
        self._procs = procs

    def __getstate__(self) -> dict[str, Any]:
        # torchrl's own state (it drops what cannot travel), less the processes: they stay here
        return {**super().__getstate__(), "_procs": ()}

    def _wait_for_ack(self, worker_ids: int | Sequence[int] | None = None, timeout=None) -> None:
        if not self._procs:
            return super()._wait_for_ack(worker_ids, timeout)
        if worker_ids is None:
            targets = list(self._ack_queues)
        elif isinstance(worker_ids, int):
            targets = [worker_ids]
        else:
            targets = list(worker_ids)
        for index in targets:
            while True:
                try:
                    self._ack_queues[index].get(timeout=self.poll_s)
                    break
                except queue.Empty:
                    dead = [
                        f"{i} (exit code {p.exitcode})"
                        for i, p in enumerate(self._procs)
                        if p.exitcode not in (None, 0)
                    ]
                    if dead:
                        raise RuntimeError(
                            f"env worker {', '.join(dead)} died before acknowledging new weights"
                        ) from None


def _backend(collector_cfg: Any) -> str:
    backend = collector_cfg.get("backend", "local") if hasattr(collector_cfg, "get") else "local"
    return choice(backend) if backend else "local"


def ray_init_config(collector_cfg: Any) -> dict[str, Any]:
    """The ``ray.init`` keywords for ``collector.ray_address``.

    ``null`` starts a local Ray with a CPU per worker at least (so that more workers than cores
    still get scheduled, as local processes would) and no dashboard; ``auto`` or ``HOST:PORT``
    joins a running cluster. Used only when Ray is not running yet in this process: a running
    one is joined as it is. (Ray 2.60 on Linux binds even a local instance to the machine's
    own address, not the loopback: it resolves ``127.0.0.1`` to that address itself.)
    """
    address = collector_cfg.get("ray_address")
    if address is None:
        return {
            "address": "local",
            "num_cpus": max(int(collector_cfg.workers), os.cpu_count() or 1),
            "include_dashboard": False,
            # the actors' output is only their names, one line per line of the collector's repr
            "log_to_driver": False,
        }
    return {"address": str(address)}


class _WorkerBatches:
    """Post-process a synchronous ``RayCollector`` batch, stacked ``(workers, ...)``.

    Each Ray actor runs its own ``Collector``, whose trajectory ids start at 0, so two
    workers' ids would collide: worker ``w``'s id ``i`` becomes ``i * workers + w``. One worker's
    batch loses the stacking dimension, so it has a local ``Collector``'s layout.
    """

    def __init__(self, workers: int):
        self.workers = workers

    def __call__(self, data):
        key = ("collector", "traj_ids")
        if key in data.keys(include_nested=True):
            ids = data.get(key)
            worker = torch.arange(self.workers, device=ids.device)
            worker = worker.reshape(-1, *([1] * (ids.ndim - 1)))
            data.set(key, ids * self.workers + worker)
        return data[0] if self.workers == 1 else data


def _contiguous(module: torch.nn.Module) -> torch.nn.Module:
    """A CPU copy of ``module`` whose parameters and buffers are all contiguous."""
    module = copy.deepcopy(module).to("cpu")
    for tensor in itertools.chain(module.parameters(), module.buffers()):
        if not tensor.is_contiguous():
            tensor.data = tensor.data.contiguous()
    return module


@functools.cache
def _ray_collector_class() -> type:
    from torchrl.collectors.distributed import RayCollector

    class LearnerRayCollector(RayCollector):
        """A ``RayCollector`` that sends the learner's live policy to every worker per batch.

        The weights go out just before each batch is asked for, inside the iteration, so a
        worker that dies meanwhile surfaces where :func:`~reverie.pipeline.runs.watch_workers`
        sees it. A loop's own ``update_policy_weights_()`` (no weights given) therefore sends
        nothing more; :meth:`send_weights` sends at once. torchrl's Ray weight sync moves
        tensors over gloo, which takes contiguous tensors only, and the world model keeps its
        conv weights channels-last: the actors are built from a contiguous CPU copy of the
        policy, and each send takes the learner policy's weights, made contiguous where they
        are not.
        """

        def __init__(self, *args, learner_policy: torch.nn.Module, **kwargs):
            super().__init__(*args, **kwargs)
            self.learner_policy = learner_policy
            # the workers' actor ids, by index, for naming a dead one after shutdown forgot them
            self.actor_ids = [actor._actor_id.hex() for actor in self.remote_collectors]

        def send_weights(self) -> None:
            """Send the learner policy's weights to every worker now.

            A worker that died surfaces here as gloo's "Connection closed by peer"; Ray's own
            error for that actor, which names it, is raised instead.
            """
            weights = TensorDict.from_module(self.learner_policy).data
            try:
                super().update_policy_weights_(weights.apply(lambda t: t.contiguous()))
            except Exception as err:
                import ray

                for actor in self.remote_collectors:
                    try:
                        ray.get(actor.__ray_ready__.remote(), timeout=30)
                    except ray.exceptions.RayActorError as dead:
                        raise dead from err
                raise

        def update_policy_weights_(self, policy_or_weights=None, **kwargs) -> None:
            if policy_or_weights is None and not kwargs:
                return None  # the next batch is asked for with the weights of this moment
            return super().update_policy_weights_(policy_or_weights, **kwargs)

        def iterator(self):
            batches = super().iterator()
            while True:
                self.send_weights()
                try:
                    data = next(batches)
                except StopIteration:
                    return
                yield data

    return LearnerRayCollector


def make_ray_collector(
    collector_cfg: Any,
    env_fns: Sequence[Callable[[], EnvBase]],
    policy: Callable,
    *,
    total_frames: int,
    init_random_frames: int = 0,
    seed: int = 0,
) -> BaseCollector:
    """Build torchrl's ``RayCollector``: ``collector.workers`` Ray actors, each a ``Collector``.

    Collection is synchronous: each batch holds ``frames_per_batch / workers`` frames of every
    worker, stacked ``(workers, frames)`` (one worker: ``(frames,)``), with trajectory ids
    unique across workers. The policy's weights (parameters and buffers, so an annealed
    epsilon too) are sent to every worker before each batch is asked for, so a batch is
    collected with the weights of the updates before it. Ray is started as
    :func:`ray_init_config` says, unless this process runs one already; the collector's
    ``shutdown`` stops a Ray it started. The actors get a contiguous CPU copy of ``policy``
    (``LearnerRayCollector``), and each send takes ``policy``'s own weights.

    Args: as :func:`make_collector`'s.
    """
    import ray

    workers = int(collector_cfg.workers)
    frames_per_batch = int(collector_cfg.frames_per_batch)
    if frames_per_batch % workers:
        raise ValueError(
            f"collector.frames_per_batch ({frames_per_batch}) must be a multiple of "
            f"collector.workers ({workers}) with collector.backend=ray."
        )
    address = collector_cfg.get("ray_address")
    if address is not None and not ray.is_initialized():
        ray.init(**ray_init_config(collector_cfg))  # joined here, so that its CPUs can be read
    if ray.is_initialized():
        # an actor asks one CPU: with fewer in the cluster, one would wait forever, silently
        cpus = ray.cluster_resources().get("CPU", 0)
        if cpus < workers:
            raise ValueError(
                f"collector.workers={workers} needs a CPU per Ray actor, and the Ray this "
                f"process is connected to has {cpus:g} in all; allowed: at most {cpus:g}."
            )
    collector = _ray_collector_class()(
        list(env_fns[:workers]),
        _contiguous(policy),
        learner_policy=policy,
        frames_per_batch=frames_per_batch,
        total_frames=int(total_frames),
        init_random_frames=int(init_random_frames),
        collector_class=Collector,
        collector_kwargs={"auto_register_policy_transforms": False},
        sync=True,
        ray_init_config=ray_init_config(collector_cfg),
        # one CPU per actor and no memory reservation: torchrl's default asks 2 GiB each
        remote_configs={"num_cpus": 1},
        update_after_each_batch=False,  # LearnerRayCollector sends them itself, per batch
        postproc=_WorkerBatches(workers),
    )
    collector.set_seed(seed)
    return collector


def make_replay_buffer(
    buffer_cfg: Any, run_dir: str | os.PathLike, *, batch_size: int, sampler: Any = None
):
    """A replay buffer whose storage is memory-mapped in ``run_dir/buffer``.

    Pixels stay uint8 on disk, so resident memory stays bounded by the page cache, and a resumed
    run finds its transitions where it left them.

    Args:
        buffer_cfg: ``cfg.buffer`` (``size``, ``prefetch``).
        run_dir: the run folder.
        batch_size: rows per sample.
        sampler: a torchrl sampler; ``None``: uniform over rows.
    """
    storage = LazyMemmapStorage(
        int(buffer_cfg.size), scratch_dir=Path(run_dir) / "buffer", existsok=True
    )
    return ReplayBuffer(
        storage=storage,
        sampler=sampler,
        batch_size=batch_size,
        prefetch=buffer_cfg.prefetch or None,
    )


def buffer_cost(template, size: int) -> int:
    """Bytes that ``size`` rows like ``template`` (one transition's tensordict) take in storage.

    Every leaf counts at its dtype's size, as a memory-mapped storage lays it out: pixels stay
    uint8, and a next observation is stored beside the observation.
    """
    row = sum(t.numel() * t.element_size() for t in template.values(True, True))
    return int(row) * int(size)


def _gb(n: float) -> str:
    return f"{n / 1e9:.2f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


def _on_disk(directory: Path) -> int:
    """Bytes the files under ``directory`` occupy on disk (sparse files count what is written)."""
    if not directory.exists():
        return 0
    return sum(f.stat().st_blocks * 512 for f in directory.rglob("*") if f.is_file())


def check_buffer_room(template, size: int, directory: str | os.PathLike) -> dict[str, int]:
    """Say what the replay buffer will cost, and refuse when the disk cannot hold it.

    Prints one line: the buffer's size on disk (``size`` rows like ``template``) and the memory
    it may take (a memory-mapped file is paged in as it is sampled, up to its whole size).

    Args:
        template: one transition as the buffer stores it, e.g. ``env.fake_tensordict()``.
        size: the buffer's capacity in rows (``cfg.buffer.size``).
        directory: where its files go (``run_dir/buffer``); a resumed run's files count as
            already written.

    Returns:
        ``bytes`` (the whole buffer), ``needed`` (what is not on disk yet) and ``free``.

    Raises:
        ValueError: the free space of ``directory``'s disk is below what is still needed.
    """
    directory = Path(directory)
    total = buffer_cost(template, size)
    needed = max(total - _on_disk(directory), 0)
    existing = directory
    while not existing.exists():
        existing = existing.parent
    free = shutil.disk_usage(existing).free
    if needed > free:
        raise ValueError(
            f"buffer.size={size} needs {_gb(total)} on disk in {directory} "
            f"({_gb(needed)} still to write), but only {_gb(free)} are free there; "
            f"lower buffer.size or choose a run_dir on a larger disk."
        )
    print(
        f"replay buffer: {size} transitions x {total // max(size, 1)} bytes = {_gb(total)} on "
        f"disk in {directory} ({_gb(free)} free); memory-mapped, it takes up to {_gb(total)} "
        f"of page cache as it is sampled",
        flush=True,
    )
    return {"bytes": total, "needed": needed, "free": free}


def make_logger(
    logger_cfg: Any,
    run_dir: str | os.PathLike,
    *,
    exp_name: str,
    config: dict[str, Any] | None = None,
    wandb_id: str | None = None,
):
    """Build a torchrl logger (csv, wandb or tensorboard) writing inside ``run_dir``.

    wandb runs offline unless ``WANDB_MODE`` is set in the environment.
    """
    from torchrl.record.loggers import CSVLogger, TensorboardLogger, WandbLogger

    backend = choice(logger_cfg.backend)
    run_dir = Path(run_dir)
    if backend == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(run_dir / "logs"), video_format="mp4")
    if backend == "tensorboard":
        return TensorboardLogger(exp_name=exp_name, log_dir=str(run_dir / "logs"))
    if backend == "wandb":
        os.environ.setdefault("WANDB_MODE", "offline")
        return WandbLogger(
            exp_name=exp_name,
            save_dir=str(run_dir),
            project=logger_cfg.project,
            id=wandb_id,
            config=config,
            log_env_packages=False,
        )
    raise ValueError(f"Unknown logger backend {backend!r}; allowed: csv, wandb, tensorboard.")


def optim_group(optim_cfg: Any, params: Iterable[torch.nn.Parameter], **extra) -> dict:
    """A parameter group with the hyperparameters of ``optim_cfg`` (an ``OptimConfig`` node).

    Several groups make one torch optimiser whose groups each follow their own node (Dreamer's
    actor and critic); ``extra`` overrides the node (e.g. another ``lr`` for some parameters).
    """
    group = {"params": list(params), "lr": float(optim_cfg.lr), **extra}
    if choice(optim_cfg.name) != "sgd":
        group.update(eps=float(optim_cfg.eps), betas=tuple(float(b) for b in optim_cfg.betas))
    group.setdefault("weight_decay", float(optim_cfg.weight_decay))
    return group


def make_optimizer(
    optim_cfg: Any,
    params: Iterable[torch.nn.Parameter] | list[dict],
    *,
    group_clips: list[float | None] | None = None,
    **options,
) -> torch.optim.Optimizer:
    """Build the optimiser that ``optim_cfg`` names (adam, adamw or sgd), clipping included.

    ``params`` are parameters, or groups from :func:`optim_group`, which override the node's
    values per group; ``options`` go to the torch optimiser (e.g. ``fused=True``). Every
    ``step()`` first clips the gradient norm of all the parameters at ``optim_cfg.grad_clip``
    (a step pre-hook, so no loop clips by hand), or each group's at its entry of
    ``group_clips`` where the groups come from nodes of their own (``None``: no clip). The
    norms before clipping are kept as ``optim.grad_norms`` (one tensor per set, in group
    order; ``None`` where the set has no clip), so a loop can log how often the clip acts.

    Example:
        >>> from reverie.pipeline.config import OptimConfig
        >>> weight = torch.nn.Parameter(torch.zeros(2))
        >>> optim = make_optimizer(OptimConfig(lr=0.1, grad_clip=1.0), [weight])
        >>> weight.grad = torch.tensor([30.0, 40.0])
        >>> optim.step()
        >>> round(float(weight.grad.norm()), 3)  # clipped to 1 before the step
        1.0
        >>> [round(float(n), 3) for n in optim.grad_norms]  # the norm the clip saw
        [50.0]
    """
    name = choice(optim_cfg.name)
    kinds = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW, "sgd": torch.optim.SGD}
    if name not in kinds:
        raise ValueError(f"Unknown optimiser {name!r}; allowed: adam, adamw, sgd.")
    params = list(params)
    groups = params if params and isinstance(params[0], dict) else [optim_group(optim_cfg, params)]
    # the node's values are also the defaults, which a group may override
    defaults = {k: v for k, v in optim_group(optim_cfg, []).items() if k != "params"}
    optim = kinds[name](groups, **defaults, **options)
    if group_clips is not None and len(group_clips) != len(optim.param_groups):
        raise ValueError(
            f"group_clips has {len(group_clips)} entries for {len(optim.param_groups)} groups."
        )
    clips = group_clips if group_clips is not None else [optim_cfg.grad_clip]

    def clip(optimizer, args, kwargs) -> None:
        if group_clips is None:
            sets = [[p for g in optimizer.param_groups for p in g["params"]]]
        else:
            sets = [g["params"] for g in optimizer.param_groups]
        optimizer.grad_norms = [
            None if norm is None else torch.nn.utils.clip_grad_norm_(members, float(norm))
            for members, norm in zip(sets, clips, strict=True)
        ]

    if any(c is not None for c in clips):
        optim.register_step_pre_hook(clip)
    return optim


def make_dqn(algo_cfg: Any, env: EnvBase):
    """Build DQN's pieces for a pixel env with one-hot actions.

    Returns:
        ``(actor, policy, loss, target_updater)``: the greedy ``QValueActor``, the
        epsilon-greedy exploration policy around it, torchrl's ``DQNLoss`` and its
        ``SoftUpdate``.
    """
    spec = env.full_action_spec["action"]
    pixels = env.observation_spec["pixels"]
    net = PixelQNetwork(
        num_actions=spec.shape[-1],
        size=tuple(pixels.shape[-3:-1]),  # (height, width): the soccer camera is 48x64
        depth=algo_cfg.depth,
        hidden=algo_cfg.hidden,
    )
    actor = QValueActor(net, in_keys=["pixels"], spec=spec)
    greedy = EGreedyModule(
        spec,
        eps_init=float(algo_cfg.eps_init),
        eps_end=float(algo_cfg.eps_end),
        annealing_num_steps=int(algo_cfg.eps_frames),
    )
    policy = TensorDictSequential(actor, greedy)
    loss_fn = choice(algo_cfg.loss_function)
    loss = DQNLoss(
        actor,
        loss_function=loss_fn,
        delay_value=True,
        double_dqn=algo_cfg.double_dqn,
        action_space=spec,
    )
    loss.make_value_estimator(gamma=algo_cfg.gamma)
    updater = SoftUpdate(loss, tau=algo_cfg.tau)
    return actor, policy, loss, updater


def learner_device(name: str) -> torch.device:
    """The device the learner trains on (``cfg.device``); a clear error for an absent GPU."""
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise ValueError(f"device={name!r} is not a torch device (cpu, cuda, cuda:1).") from err
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={name!r} asks for a GPU, but torch sees none here; use cpu.")
    return device


def to_learner(batch, device: torch.device):
    """Move a replay sample to the learner: pinned and non-blocking when it goes to a GPU.

    Replay stays in its (CPU, memory-mapped) storage; only the sampled batch travels.
    """
    if device.type != "cuda":
        return batch if batch.device == device else batch.to(device)
    return batch.pin_memory().to(device, non_blocking=True)
