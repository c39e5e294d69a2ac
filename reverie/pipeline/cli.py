"""The ``reverie`` command line.

- ``reverie train recipe=NAME key=value ...`` composes ``recipes/config.yaml`` with
  ``recipes/recipe/NAME.yaml`` and the overrides, checks them against the schemas, and runs.
  Hydra's own flags work: ``--config-dir DIR`` adds a folder of your recipes, ``-m`` sweeps,
  ``--cfg job`` prints the composed config.
- ``reverie recipes [--config-dir DIR]`` lists the recipes, one line each.
- ``reverie eval RUN_DIR [checkpoint=...] [episodes=N] [KEY=VALUE ...]`` evaluates a run's
  checkpoint with its family's own evaluation (:mod:`reverie.pipeline.evaluate_run`).

A user's error (a bad value, a missing file, a run folder with no checkpoint) prints one line
to stderr and exits with code 2, and leaves no run folder behind; ``HYDRA_FULL_ERROR=1`` shows
its traceback instead. Any other failure keeps Hydra's report, with its traceback, and code 1.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import sys
import time
from datetime import datetime
from importlib import resources
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

__all__ = ["main", "list_recipes", "compose_run_config", "validate", "refuse", "USER_ERRORS"]

USAGE = """usage: reverie COMMAND [ARGS]

commands:
  train recipe=NAME [key=value ...]   train a recipe (Hydra overrides; --config-dir DIR, -m)
  recipes [--config-dir DIR]          list the recipes
  demos task=wood|circle|survival episodes=N [out=DIR size=64 length=500 seed=0]
                                      record scripted Crafter demonstrations (TensorDict memmap)
  eval RUN_DIR [checkpoint=PATH|FRAMES] [episodes=N] [video=true|false] [KEY=VALUE ...]
                                      evaluate a run's checkpoint with its family's metrics
                                      and a video; KEY: eval_max_steps, seed, eval_exploration,
                                      eval_greedy (dreamer, bc), success_threshold (rig)
  eval RUN_DIR goal_image=PATH [episodes=N]
                                      reach a goal given as an image file with a trained RIG run
"""
EVAL_USAGE = "eval RUN_DIR [checkpoint=PATH|FRAMES] [episodes=N] [KEY=VALUE ...]"

# the learner families and their training loops
FAMILIES = {
    "dqn": "reverie.algos.dqn:train_dqn",
    "rig": "reverie.algos.rig:train_rig",
    "bc": "reverie.algos.bc:train_bc",
    "dreamer": "reverie.algos.dreamer:train_dreamer",
    "qlearn": "reverie.algos.tabular:train_qlearn",
}


#: the errors a user's input raises: their messages name the bad value and what is allowed
USER_ERRORS = (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError)
#: exit status of a refused command (argparse's and most CLIs' for a usage error)
USAGE_ERROR = 2
# the run folder and the topmost of its folders this command is about to create
_NEW_FOLDERS: dict[str, Path | None] = {}
_STARTED = {"task": False}


def _first_missing(path: Path) -> Path | None:
    """The topmost folder of ``path`` that does not exist yet (``None``: it exists)."""
    path = path.absolute()
    if path.exists():
        return None
    while not path.parent.exists():
        path = path.parent
    return path


def _run_dir(resume: str | None, run_dir: str | None) -> str:
    if resume is not None:
        chosen = str(resume)
    elif run_dir is not None:
        chosen = str(run_dir)
    else:
        chosen = datetime.now().strftime("runs/%Y-%m-%d/%H-%M-%S")
    # Hydra creates the folder once this resolves; a refused run removes what it made
    _NEW_FOLDERS.setdefault(chosen, _first_missing(Path(chosen)))
    return chosen


def refuse(command: str, error: Exception | str) -> None:
    """End a command refused for a user's error: one line on stderr, exit status 2."""
    print(f"reverie{' ' + command if command else ''}: {error}", file=sys.stderr)
    sys.exit(USAGE_ERROR)


def _discard(run_dir: Path) -> None:
    """Remove the folders this command created for ``run_dir``, unless a checkpoint is in them."""
    from reverie.pipeline.checkpoint import has_checkpoint

    made = _NEW_FOLDERS.get(str(run_dir))
    if made is not None and made.exists() and not has_checkpoint(run_dir):
        shutil.rmtree(made, ignore_errors=True)


def _register() -> None:
    from reverie.pipeline.config import register_schemas

    register_schemas()
    if not OmegaConf.has_resolver("reverie_run_dir"):
        OmegaConf.register_new_resolver("reverie_run_dir", _run_dir, use_cache=True)


def compose_run_config(overrides: list[str]) -> DictConfig:
    """The run config of ``overrides``, composed as ``reverie train`` composes it.

    For scripts that build a recipe's parts themselves (the benchmarks): the schemas and the
    packaged recipes are registered, nothing is validated or run.

    Example:
        >>> compose_run_config(["recipe=rig_reacher", "algo.utd=4"]).algo.utd
        4.0
    """
    from hydra import compose, initialize_config_module

    from reverie.pipeline.config import legacy_overrides

    _register()
    overrides, _ = legacy_overrides(list(overrides))  # the optimiser keys nodes replaced
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        return compose("config", overrides=overrides)


def _describe(path: Path) -> str:
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("#") and "@package" not in line:
            return line.lstrip("# ").strip()
    return ""


def list_recipes(config_dirs: list[str] = ()) -> dict[str, str]:
    """Map each recipe name to its one-line description (the recipe file's first comment).

    Args:
        config_dirs: extra folders holding a ``recipe/`` subfolder of user recipes.
    """
    folders = [Path(str(resources.files("reverie.recipes") / "recipe"))]
    folders += [Path(d) / "recipe" for d in config_dirs]
    found = {}
    for folder in folders:
        for path in sorted(folder.glob("*.yaml")):
            found[path.stem] = _describe(path)
    return found


def validate(cfg: DictConfig) -> None:
    """Checks the schemas cannot express; raises ``ValueError`` naming the key."""
    from reverie.envs import ENVS, env_kwargs

    positive = ["total_frames", "collector.frames_per_batch", "collector.workers", "buffer.size"]
    positive += ["eval_episodes", "eval_max_steps", "algo.batch_size"]
    for key in positive:
        value = OmegaConf.select(cfg, key)
        if value is not None and value <= 0:
            raise ValueError(f"{key} must be positive, got {value}.")
    for key in ["eval_every", "checkpoint_every", "logger.log_every", "algo.init_random_frames"]:
        value = OmegaConf.select(cfg, key)
        if value is not None and value < 0:
            raise ValueError(f"{key} must be >= 0, got {value}.")
    if cfg.algo.name not in FAMILIES:
        raise ValueError(f"algo.name={cfg.algo.name!r} is unknown; allowed: {sorted(FAMILIES)}.")
    from reverie.pipeline.builders import learner_device

    learner_device(str(cfg.device))  # a GPU asked for where torch sees none: refused up front
    if cfg.env.name not in ENVS:
        raise ValueError(f"env.name={cfg.env.name!r} is unknown; allowed: {sorted(ENVS)}.")
    unknown = sorted(set(cfg.env) - {"name"} - set(env_kwargs(cfg.env.name)))
    if unknown:
        raise ValueError(
            f"env.{unknown[0]} is not a keyword of env {cfg.env.name!r}; "
            f"allowed: {env_kwargs(cfg.env.name)}."
        )
    if cfg.env.name == "crafter":
        from reverie.envs.crafter import REWARDS

        if cfg.env.get("reward", "crafter") not in REWARDS:
            raise ValueError(
                f"env.reward={cfg.env.reward!r} is unknown; allowed: crafter (crafter's "
                f"reward) or an achievement, {', '.join(REWARDS[1:])}."
            )
    if cfg.algo.name == "rig" and cfg.collector.workers != 1:
        raise ValueError(
            f"collector.workers must be 1 for rig (its transforms hold the live VAE), "
            f"got {cfg.collector.workers}."
        )
    _validate_collector(cfg)
    from reverie.pipeline.config import BCConfig, DQNConfig

    if cfg.algo.name == "dqn":
        DQNConfig.check(cfg.algo)
    if cfg.algo.name == "bc":
        BCConfig.check(cfg.algo)
    if cfg.algo.name == "rig":
        _validate_rig(cfg)
    if cfg.algo.name == "dreamer":
        _validate_dreamer(cfg)
    if cfg.algo.name == "qlearn":
        _validate_qlearn(cfg)
    from reverie.pipeline.checkpoint import has_checkpoint

    if cfg.resume is not None and not has_checkpoint(cfg.resume):
        ckpt = Path(cfg.resume) / "checkpoints" / "last.pt"
        raise ValueError(f"resume={cfg.resume!r} has no checkpoint ({ckpt} is missing).")


# the families whose collector may run its workers as Ray actors, and why the others may not
_NO_RAY = {
    "rig": "its env transforms hold the live VAE, which Ray actors would copy once",
    "qlearn": "the table learns online, inside each batch",
    "bc": "it learns from recorded demonstrations and collects no frames",
}


def _validate_collector(cfg: DictConfig) -> None:
    from reverie.pipeline.config import CollectorBackend, choice

    collector = cfg.collector
    backend = choice(collector.backend)
    if collector.backend != CollectorBackend.ray:
        if collector.ray_address is not None:
            raise ValueError(
                f"collector.ray_address={collector.ray_address!r} is read only with "
                f"collector.backend=ray, got backend={backend}; allowed here: null."
            )
        return
    if cfg.algo.name in _NO_RAY:
        raise ValueError(
            f"collector.backend=ray is not allowed for {cfg.algo.name} "
            f"({_NO_RAY[cfg.algo.name]}); allowed: local."
        )
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ValueError(
            "collector.backend=ray needs Ray, which is not installed "
            "(pip install 'reverie[distributed]'); allowed without it: local."
        ) from None
    if collector.frames_per_batch % collector.workers:
        raise ValueError(
            f"collector.frames_per_batch ({collector.frames_per_batch}) must be a multiple of "
            f"collector.workers ({collector.workers}) with collector.backend=ray."
        )
    if collector.ray_address is not None:
        _check_ray_address(str(collector.ray_address))


def _check_ray_address(address: str, timeout: float = 5.0) -> None:
    """Refuse a ``collector.ray_address`` where no Ray answers, before any work starts."""
    import socket

    allowed = "allowed: null (start a local Ray), auto (the Ray this machine runs) or HOST:PORT"
    target = address
    if address == "auto":
        # Ray's own lookup: RAY_ADDRESS, then the cluster that `ray start` left on this machine
        from ray._private.services import canonicalize_bootstrap_address_or_die

        try:
            target = canonicalize_bootstrap_address_or_die("auto")
        except ConnectionError:
            raise ValueError(
                f"collector.ray_address=auto finds no running Ray on this machine; {allowed}."
            ) from None
    host, _, port = target.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"collector.ray_address={address!r} is not HOST:PORT; {allowed}.")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        raise ValueError(
            f"collector.ray_address={address!r} cannot be reached ({target}: "
            f"{err.strerror or err}); {allowed} of a running Ray head."
        ) from None


def _launchers(args: list[str]) -> list[str]:
    """The Hydra launchers a ``reverie train`` command line asks for, itself or in its recipe."""
    found = [a.split("=", 1)[1] for a in args if a.lstrip("+~").startswith("hydra/launcher=")]
    recipe = next((a.split("=", 1)[1] for a in args if a.startswith("recipe=")), None)
    dirs = [args[i + 1] for i, a in enumerate(args) if a == "--config-dir" and i + 1 < len(args)]
    folders = [Path(str(resources.files("reverie.recipes")))] + [Path(d) for d in dirs]
    for folder in folders if recipe else []:
        path = folder / "recipe" / f"{recipe}.yaml"
        if path.exists():
            found += re.findall(r"hydra/launcher:\s*([\w-]+)", path.read_text())
    return found


def _check_launcher(args: list[str]) -> None:
    """Refuse a sweep through the Slurm launcher where Slurm is not installed.

    Hydra only meets it once it launches, with a traceback and a ``multirun/`` folder left
    behind; this runs before Hydra does anything.
    """
    sweep = any(a in ("-m", "--multirun") or a == "hydra.mode=MULTIRUN" for a in args)
    if sweep and "submitit_slurm" in _launchers(args) and shutil.which("srun") is None:
        raise ValueError(
            "hydra/launcher=submitit_slurm needs Slurm, and this machine has no srun on its "
            "PATH; allowed here: basic (the default), joblib or submitit_local."
        )


def _validate_rig(cfg: DictConfig) -> None:
    from reverie.pipeline.config import RIGConfig

    RIGConfig.check(cfg.algo)


def _validate_dreamer(cfg: DictConfig) -> None:
    from reverie.pipeline.config import DreamerConfig

    algo = cfg.algo
    DreamerConfig.check(algo)
    if cfg.env.name != "crafter":
        raise ValueError(f"env.name must be crafter for dreamer, got {cfg.env.name!r}.")
    if cfg.env.size % 16:
        raise ValueError(f"env.size must be a multiple of 16 for dreamer, got {cfg.env.size}.")
    from reverie.algos.dreamer import replay_streams

    streams = replay_streams(cfg)  # one per env of each worker
    named = f"collector.workers x env.num_envs ({streams})"
    if cfg.buffer.size < algo.batch_length * streams or cfg.buffer.size % streams:
        raise ValueError(
            f"buffer.size ({cfg.buffer.size}) must be a multiple of {named} "
            f"holding one sequence of algo.batch_length ({algo.batch_length}) per stream."
        )
    if cfg.collector.frames_per_batch % streams:
        raise ValueError(
            f"collector.frames_per_batch ({cfg.collector.frames_per_batch}) must be a multiple "
            f"of {named}."
        )


def _validate_qlearn(cfg: DictConfig) -> None:
    algo = cfg.algo
    if cfg.env.name != "soccer_shoot":
        raise ValueError(f"env.name must be soccer_shoot for qlearn, got {cfg.env.name!r}.")
    if cfg.collector.workers != 1:
        raise ValueError(
            f"collector.workers must be 1 for qlearn (the table learns online), "
            f"got {cfg.collector.workers}."
        )
    from reverie.pipeline.config import Coordination, QLearnConfig, StateSpace, choice

    QLearnConfig.check(algo)

    coordination = choice(algo.coordination)
    coordinated = algo.coordination != Coordination.none
    if coordinated and not cfg.env.keeper:
        raise ValueError(f"algo.coordination={coordination} needs env.keeper=true.")
    if algo.states == StateSpace.actions and not 0 < algo.construct_frames < cfg.total_frames:
        raise ValueError(
            f"algo.construct_frames must be in (0, total_frames={cfg.total_frames}), "
            f"got {algo.construct_frames}."
        )
    if coordinated:
        needed = (algo.goal_frames if algo.goal_run is None else 0) + (
            algo.keeper_frames if algo.keeper_run is None else 0
        )
        if cfg.total_frames < needed:
            raise ValueError(
                f"total_frames ({cfg.total_frames}) must cover algo.goal_frames and "
                f"algo.keeper_frames ({needed}) when their tables are learned in the run."
            )
        from reverie.pipeline.checkpoint import has_checkpoint

        for key in ("goal_run", "keeper_run"):
            run = algo[key]
            if run is not None and not has_checkpoint(run):
                raise ValueError(f"algo.{key}={run!r} has no checkpoint.")


def _train(cfg: DictConfig) -> dict:
    import importlib

    from hydra.core.hydra_config import HydraConfig

    _STARTED["task"] = True
    run_dir = Path(cfg.resume or cfg.run_dir or HydraConfig.get().runtime.output_dir)
    started = time.time()
    try:
        validate(cfg)
        run_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
        module, fn = FAMILIES[cfg.algo.name].split(":")
        summary = getattr(importlib.import_module(module), fn)(cfg, run_dir)
    except USER_ERRORS as err:
        # once this command has written a checkpoint, an error is the run's, not the input's
        last = run_dir / "checkpoints" / "last.pt"
        trained = last.exists() and last.stat().st_mtime >= started
        if trained or os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        _discard(run_dir)
        refuse("train", err)
    print(f"run folder: {summary['run_dir']}")
    print(f"learning curve: {summary['report']}")
    for video in summary["videos"][-1:]:
        print(f"evaluation video: {video}")
    for key, value in summary["eval"].items():
        print(f"{key}: {value:.3f}")
    return summary


def _hydra_train(args: list[str]) -> None:
    import hydra

    from reverie.pipeline.config import legacy_overrides

    args, notes = legacy_overrides(args)
    for note in notes:  # a run started before the optimiser nodes resumes with its command
        print(f"reverie train: {note}", file=sys.stderr)
    try:
        _check_launcher(args)
    except USER_ERRORS as err:
        refuse("train", err)
    _register()
    # PyOpenGL announces at INFO that an optional module is missing, on every run
    logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)
    task = hydra.main(config_path="pkg://reverie.recipes", config_name="config", version_base="1.3")
    argv = sys.argv
    sys.argv = ["reverie-train", *args]
    _STARTED["task"] = False
    try:
        task(_train)()
    except SystemExit as exit_:
        # Hydra ends a config it cannot compose (an unknown recipe, a mistyped value) with 1,
        # after its message; that is a user's error too
        if exit_.code == 1 and not _STARTED["task"]:
            sys.exit(USAGE_ERROR)
        raise
    finally:
        sys.argv = argv


def _demos(args: list[str]) -> None:
    allowed = {"task": str, "episodes": int, "out": str, "size": int, "length": int, "seed": int}
    options = dict(a.split("=", 1) for a in args if "=" in a)
    unknown = sorted(set(options) - set(allowed))
    if unknown or "task" not in options or len(options) != len(args):
        refuse(
            "demos",
            f"allowed options are {', '.join(f'{k}=' for k in allowed)} "
            f"(task required); got {unknown or args}.",
        )
    try:
        kw = {k: allowed[k](v) for k, v in options.items()}
    except ValueError as err:
        refuse("demos", err)
    from reverie.data.demos import record_demos

    out = kw.pop("out", f"demos/{kw['task']}")
    task, episodes = kw.pop("task"), kw.pop("episodes", 16)
    try:
        data = record_demos(task, episodes, out, **kw)
    except USER_ERRORS as err:
        refuse("demos", err)
    print(f"{episodes} {task} episodes, {data.shape[0]} transitions: {out}")


def _eval(args: list[str]) -> None:
    if not args or "=" in args[0]:
        refuse("eval", f"give the run folder first: reverie {EVAL_USAGE}.")
    run_dir, loose = Path(args[0]), [a for a in args[1:] if "=" not in a]
    if loose:
        refuse("eval", f"options are KEY=VALUE, after the run folder; got {loose}.")
    from reverie.pipeline.evaluate_run import evaluate_run, parse_options

    try:
        options = parse_options(dict(a.split("=", 1) for a in args[1:]))
        out = evaluate_run(run_dir, options)
    except USER_ERRORS as err:
        refuse("eval", err)
    print(
        f"{out['family']} run, {out['checkpoint']} ({out['frames']} frames), "
        f"{out['episodes']} episodes"
    )
    if "goal_image" in out:
        print(f"final latent distance: {out['metrics']['eval/final_latent_distance']:.3f}")
        for i, pos in enumerate(out["final_achieved_goal"]):
            print(f"episode {i}: final achieved position {[round(x, 4) for x in pos]}")
    else:
        for key, value in out["metrics"].items():
            if "/success/" not in key:  # the per-achievement rates are in the file
                print(f"{key}: {value:.3f}")
    print(f"metrics file: {out['json']}")
    print(f"video: {out.get('video') or out['no_video']}")


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``reverie`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return
    command, args = argv[0], argv[1:]
    if command == "train":
        _hydra_train(args)
    elif command == "eval":
        _eval(args)
    elif command == "demos":
        _demos(args)
    elif command == "recipes":
        dirs = [
            args[i + 1] for i, a in enumerate(args) if a == "--config-dir" and i + 1 < len(args)
        ]
        for name, text in list_recipes(dirs).items():
            print(f"{name:28s} {text}")
    else:
        refuse(
            "", f"unknown command {command!r}; allowed: train, recipes, eval, demos (reverie help)."
        )


if __name__ == "__main__":
    main()
