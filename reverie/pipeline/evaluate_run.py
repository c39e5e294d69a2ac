"""``reverie eval RUN_DIR``: evaluate a run folder's checkpoint with its family's own evaluation.

Each family's evaluator rebuilds the networks with the loop's own builders, loads the checkpoint
and calls the loop's own evaluation function, under the run's ``config.yaml`` with the given
overrides: the metrics carry the names the loop logs under ``eval/``. :func:`evaluate_run`
writes them, with the settings used, to ``RUN_DIR/eval/<frames>_<time>.json``, and the first
episodes to an mp4 beside it where the family renders (the tabular family does not).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from reverie.pipeline import builders
from reverie.pipeline.checkpoint import (
    CHECKPOINT_NAME,
    PREVIOUS_NAME,
    UnsafeCheckpointError,
    _load,
    _why,
    has_checkpoint,
    load_checkpoint,
)
from reverie.pipeline.config import choice, load_run_config
from reverie.pipeline.evaluate import eval_seed, evaluate, exploration_type

__all__ = [
    "OPTIONS",
    "SETTINGS",
    "EVALUATORS",
    "parse_options",
    "choose_checkpoint",
    "evaluate_run",
]

#: every option of ``reverie eval`` and what it takes
OPTIONS = {
    "goal_image": "PATH (rig)",
    "checkpoint": "PATH|FRAMES",
    "episodes": "N",
    "video": "true|false",
    "eval_max_steps": "N",
    "eval_exploration": "random|deterministic",
    "eval_greedy": "true|false",
    "success_threshold": "X",
    "seed": "N",
}
#: the evaluation settings each family reads from its run's config, and so takes overrides of
SETTINGS = {
    "dqn": ("eval_max_steps", "seed"),
    "dreamer": ("eval_max_steps", "eval_exploration", "eval_greedy", "seed"),
    "bc": ("eval_max_steps", "eval_exploration", "eval_greedy", "seed"),
    "qlearn": ("eval_max_steps", "eval_exploration", "eval_greedy", "seed"),
    "rig": ("eval_max_steps", "success_threshold", "seed"),
}
_COMMON = ("checkpoint", "episodes", "video")
# the options a goal image's evaluation takes (rig.reach_goal_image)
_GOAL_IMAGE = ("goal_image", "checkpoint", "episodes", "eval_max_steps", "seed")
# where each setting lives in a run's config
_CONFIG_KEYS = {
    "episodes": "eval_episodes",
    "eval_max_steps": "eval_max_steps",
    "eval_exploration": "algo.eval_exploration",
    "eval_greedy": "algo.eval_greedy",
    "success_threshold": "algo.success_threshold",
    "seed": "seed",
}


def _positive_int(key: str, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"{key} must be a positive integer, got {text!r}.")
    return value


def _bool(key: str, text: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise ValueError(f"{key} must be true or false, got {text!r}.")
    return text.lower() == "true"


def parse_options(raw: Mapping[str, str]) -> dict[str, Any]:
    """Check the ``KEY=VALUE`` options of ``reverie eval`` and convert their values.

    Raises:
        ValueError: an unknown key (the message lists the allowed ones) or a bad value.
    """
    unknown = sorted(set(raw) - set(OPTIONS))
    if unknown:
        allowed = ", ".join(f"{k}={v}" for k, v in OPTIONS.items())
        raise ValueError(f"allowed options are {allowed}; got {unknown}.")
    out: dict[str, Any] = {}
    for key, text in raw.items():
        if key in ("episodes", "eval_max_steps"):
            out[key] = _positive_int(key, text)
        elif key in ("video", "eval_greedy"):
            out[key] = _bool(key, text)
        elif key == "seed":
            try:
                out[key] = int(text)
            except ValueError:
                raise ValueError(f"seed must be an integer, got {text!r}.") from None
        elif key == "success_threshold":
            try:
                out[key] = float(text)
            except ValueError:
                out[key] = -1.0
            if not out[key] > 0:
                raise ValueError(f"success_threshold must be a number > 0, got {text!r}.")
        elif key == "eval_exploration":
            exploration_type(text)  # refuses what is neither random nor deterministic
            out[key] = text
        else:
            out[key] = text
    return out


def _read(path: Path, which: str) -> dict[str, Any]:
    try:
        return _load(path)
    except UnsafeCheckpointError:
        raise
    except Exception as err:  # torch.load raises many types for bytes that are no checkpoint
        raise ValueError(f"checkpoint={which}: {path} cannot be read ({_why(err)}).") from None


def choose_checkpoint(run_dir: Path, which: str | None = None) -> tuple[dict[str, Any], Path]:
    """The checkpoint to evaluate and its file, loaded without running any code it carries.

    Args:
        run_dir: the run folder.
        which: ``None`` for the last checkpoint (``previous.pt`` if ``last.pt`` is damaged);
            a file (a path, or a name in ``RUN_DIR/checkpoints``); or a frame count, matched
            against the frames of the run's checkpoints.

    Raises:
        FileNotFoundError: no checkpoint, or none that ``which`` names.
        ValueError: the chosen file cannot be read.
    """
    folder = run_dir / "checkpoints"
    if which is None:
        if not has_checkpoint(run_dir):
            raise FileNotFoundError(
                f"{run_dir} has no checkpoint to evaluate ({folder / CHECKPOINT_NAME} is missing)."
            )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            state = load_checkpoint(run_dir)
        for warning in caught:  # said again, here: the fallback is the user's business
            warnings.warn(str(warning.message), stacklevel=2)
        fell_back = any(PREVIOUS_NAME in str(w.message) for w in caught)
        return state, folder / (PREVIOUS_NAME if fell_back else CHECKPOINT_NAME)
    for path in (Path(which), folder / which):
        if path.is_file():
            return _read(path, which), path
    files = sorted(folder.glob("*.pt")) if folder.is_dir() else []
    if not which.isdigit():
        raise FileNotFoundError(
            f"checkpoint={which!r} is neither a file nor a frame count; {run_dir}'s checkpoints "
            f"are {[p.name for p in files] or 'none'}."
        )
    held = {}
    for path in files:
        state = _read(path, which)
        if int(state.get("frames", -1)) == int(which):
            return state, path
        held[path.name] = state.get("frames")
    raise FileNotFoundError(
        f"checkpoint={which}: no checkpoint of {run_dir} holds {which} frames; "
        f"they hold {held or 'nothing (there are none)'}."
    )


def _entry(ckpt: Mapping[str, Any], key: str, family: str) -> Any:
    if key not in ckpt:
        raise ValueError(
            f"the checkpoint has no {key!r}, which a {family} run's has: is it another run's? "
            f"It holds {sorted(ckpt)}."
        )
    return ckpt[key]


def _load_into(module: torch.nn.Module, ckpt: Mapping[str, Any], key: str, family: str) -> None:
    """Load the checkpoint's ``key`` into ``module``; one clear error if it does not fit."""
    try:
        module.load_state_dict(_entry(ckpt, key, family))
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0]
        raise ValueError(
            f"the checkpoint's {key!r} does not fit this run's networks (is it another run's?): "
            f"{first}"
        ) from None


def _first_frames(episode) -> torch.Tensor:
    """An episode's frames for a video: its first observation, then every next one."""
    return torch.cat([episode["pixels"], episode["next", "pixels"][-1:]])


def _dqn(cfg: DictConfig, ckpt: dict) -> dict[str, Any]:
    env = builders.make_env(cfg.env, seed=eval_seed(cfg.seed))
    actor, policy, _, _ = builders.make_dqn(cfg.algo, env)
    _load_into(policy, ckpt, "policy", "dqn")
    result = evaluate(env, actor, episodes=cfg.eval_episodes, max_steps=cfg.eval_max_steps)
    env.close()
    out = {"metrics": result["metrics"], "frames": result["frames"]}
    out["per_episode"] = {"eval/return": result["returns"]}
    if "table" in result:
        out["achievements"] = result["table"]
    return out


def _crafter_out(metrics: dict[str, float], episodes: list, frames) -> dict[str, Any]:
    returns = [float(ep["next", "reward"].sum()) for ep in episodes]
    return {"metrics": metrics, "frames": frames, "per_episode": {"eval/return": returns}}


def _dreamer(cfg: DictConfig, ckpt: dict) -> dict[str, Any]:
    from reverie.algos.dreamer import build_dreamer, make_eval_env
    from reverie.modules.world_model import WorldModelPolicy
    from reverie.pipeline.evaluate import evaluate_crafter_run

    env = make_eval_env(cfg)
    parts = build_dreamer(cfg.algo, env.action_spec, image_size=cfg.env.size)
    _load_into(parts.world_model, ckpt, "world_model", "dreamer")
    _load_into(parts.behaviour, ckpt, "behaviour", "dreamer")  # the actor is in it
    policy = WorldModelPolicy(parts.world_model, parts.actor)
    with torch.no_grad():
        metrics, episodes = evaluate_crafter_run(
            cfg, env, policy, before_episode=policy.reset_state
        )
    env.close()
    return _crafter_out(metrics, episodes, _first_frames(episodes[0]))


def _bc(cfg: DictConfig, ckpt: dict) -> dict[str, Any]:
    from reverie.algos.bc import make_bc_policy
    from reverie.pipeline.evaluate import evaluate_crafter_run

    policy = make_bc_policy(cfg)
    _load_into(policy, ckpt, "policy", "bc")
    env = builders.make_env(cfg.env, seed=eval_seed(cfg.seed))
    with torch.no_grad():
        metrics, episodes = evaluate_crafter_run(cfg, env, policy)
    env.close()
    return _crafter_out(metrics, episodes, _first_frames(episodes[0]))


def _rig(cfg: DictConfig, ckpt: dict) -> dict[str, Any]:
    from torchrl.envs.utils import RandomPolicy

    from reverie.algos.rig import build_rig_agent, build_td3, build_vae, evaluate_rig_run

    algo = cfg.algo
    vae = build_vae(cfg)
    if vae is not None:
        _load_into(vae, ckpt, "vae", "rig")
    env, obs_keys, _ = build_rig_agent(cfg, vae, seed=eval_seed(cfg.seed), eval_mode=True)
    if algo.random_policy:
        policy = RandomPolicy(env.full_action_spec["action"])
    else:
        policy = build_td3(algo, env, obs_keys).actor
        _load_into(policy, ckpt, "actor", "rig")
    result = evaluate_rig_run(cfg, env, policy)
    env.close()
    out = {"metrics": result["metrics"], "frames": result["frames"]}
    out["per_episode"] = {"eval/final_distance": result["distances"]}
    return out


def _qlearn(cfg: DictConfig, ckpt: dict) -> dict[str, Any]:
    from tensordict.nn import TensorDictSequential

    from reverie.algos.tabular import (
        BALL_GOAL,
        _behaviour,
        design_state,
        evaluate_qlearn,
        final_boltzmann,
        make_soccer_env,
        plan_stages,
    )

    algo = cfg.algo
    stages = {stage.name: stage for stage in plan_stages(cfg)}
    final = list(stages.values())[-1]
    tables = _entry(ckpt, "tables", "qlearn")
    partition = ckpt.get("partition")
    stage = stages.get(ckpt.get("stage_state", {}).get("stage"), final)
    name = algo.get("design", "grid")
    design = design_state(choice(name), cfg.env)
    if stage is not final and stage.name in ("goal", "keeper"):
        # as the loop evaluates: the goal table plays the final task alone until a coordinated
        # behaviour exists
        if "goal" not in tables or final.keys == ("keeper",):
            raise ValueError(
                f"the checkpoint is in the {stage.name!r} stage, with no goal table to evaluate "
                "yet; train further or choose a later checkpoint."
            )
        stage, keys, occluded = stages.get("goal", final), (BALL_GOAL,), False
    else:
        keys, occluded = final.keys, final.name == "learn"
    env = make_soccer_env(
        cfg.env,
        keys,
        seed=eval_seed(cfg.seed),
        max_repeats=int(algo.max_repeats),
        occluded=occluded,
        partition=partition if final.name == "constructed" else None,
        design=design,
        extra=list(algo.get("state_transforms") or []),
    )
    num_actions = env.action_spec.shape[-1]
    stage_partition = partition if stage.name == "constructed" else None
    value = _behaviour(stage, tables, num_actions, algo, stage_partition, design)[0]
    policy = TensorDictSequential(value, final_boltzmann(algo, num_actions))
    metrics = evaluate_qlearn(
        env, policy, algo, episodes=cfg.eval_episodes, max_steps=cfg.eval_max_steps
    )
    env.close()
    return {"metrics": metrics, "frames": None, "stage": stage.name}


#: each family's evaluator: (run config with overrides, checkpoint) -> metrics and frames
EVALUATORS: dict[str, Callable[[DictConfig, dict], dict[str, Any]]] = {
    "dqn": _dqn,
    "dreamer": _dreamer,
    "bc": _bc,
    "qlearn": _qlearn,
    "rig": _rig,
}
# why a family writes no video
_NO_VIDEO = {"qlearn": "qlearn runs are rendering-free: no video"}


def _plain(value: Any) -> Any:
    """JSON's view of a value: a non-finite float is null (JSON has no NaN)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, torch.Tensor):
        return _plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _stem(folder: Path, frames: int) -> str:
    stem = f"{frames}_{datetime.now():%Y-%m-%d_%H-%M-%S}"
    name, n = stem, 1
    while (folder / f"{name}.json").exists():
        n += 1
        name = f"{stem}_{n}"
    return name


def _family_check(family: str, options: Mapping[str, Any]) -> None:
    if "goal_image" in options:
        if family != "rig":
            raise ValueError(f"goal_image= is for rig runs; this run's family is {family}.")
        extra = sorted(set(options) - set(_GOAL_IMAGE))
        if extra:
            allowed = ", ".join(f"{k}=" for k in _GOAL_IMAGE)
            raise ValueError(f"with goal_image=, the allowed options are {allowed}; got {extra}.")
        return
    allowed = (*_COMMON, *SETTINGS[family])
    extra = sorted(set(options) - set(allowed))
    if extra:
        raise ValueError(
            f"{', '.join(extra)} is not an evaluation setting of a {family} run; allowed for "
            f"{family}: {', '.join(f'{k}=' for k in allowed)}."
        )


def evaluate_run(run_dir: str | Path, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate a run folder's checkpoint as its family's loop evaluates, and save the result.

    Args:
        run_dir: the run folder (with ``config.yaml`` and ``checkpoints/``).
        options: :func:`parse_options`'s output: ``checkpoint``, ``episodes``, ``video``, the
            family's :data:`SETTINGS` overrides, or ``goal_image`` for a RIG run (then
            :func:`~reverie.algos.rig.reach_goal_image` runs).

    Returns:
        What the JSON file holds (``family``, ``checkpoint``, ``frames``, ``episodes``,
        ``settings``, ``metrics``, and ``video`` or ``no_video``), plus ``json``: its path.

    Raises:
        ValueError, FileNotFoundError: not a run folder, no (such) checkpoint, an option the
            family does not take, a checkpoint that does not fit the run.
    """
    run_dir, options = Path(run_dir), dict(options or {})
    if not (run_dir / "config.yaml").is_file():
        raise FileNotFoundError(f"{run_dir} is not a run folder (no config.yaml).")
    cfg = load_run_config(run_dir)
    family = str(OmegaConf.select(cfg, "algo.name"))
    if family not in EVALUATORS:
        raise ValueError(
            f"{run_dir}'s algo.name={family!r} is no family; allowed: {sorted(SETTINGS)}."
        )
    _family_check(family, options)
    ckpt, path = choose_checkpoint(run_dir, options.get("checkpoint"))
    episodes_key = "algo.eval_goals" if family == "rig" else "eval_episodes"
    for key in ("episodes", *SETTINGS[family]):
        if key in options:
            target = episodes_key if key == "episodes" else _CONFIG_KEYS[key]
            OmegaConf.update(cfg, target, options[key], force_add=True)
    torch.manual_seed(eval_seed(cfg.seed))  # sampled actions draw the same at every call
    folder = run_dir / "eval"
    frames = int(ckpt.get("frames", 0))
    stem = _stem(folder, frames)
    record: dict[str, Any] = {"family": family, "checkpoint": str(path), "frames": frames}
    if "goal_image" in options:
        from reverie.algos.rig import reach_goal_image

        episodes = int(options.get("episodes", 1))
        out = reach_goal_image(
            run_dir, options["goal_image"], episodes=episodes, cfg=cfg, ckpt=ckpt
        )
        record.update(episodes=episodes, goal_image=str(options["goal_image"]))
        record["settings"] = {"eval_max_steps": cfg.eval_max_steps, "seed": cfg.seed}
        record["metrics"] = {"eval/final_latent_distance": out["final_latent_distance"]}
        record.update(final_achieved_goal=out["final_achieved_goal"], video=out["video"])
    else:
        result = EVALUATORS[family](cfg, ckpt)
        record["episodes"] = int(OmegaConf.select(cfg, episodes_key))
        record["settings"] = {
            key: OmegaConf.select(cfg, _CONFIG_KEYS[key]) for key in SETTINGS[family]
        }
        record["metrics"] = result["metrics"]
        record.update(
            {k: result[k] for k in ("per_episode", "achievements", "stage") if k in result}
        )
        if not options.get("video", True):
            record["no_video"] = "none asked (video=false)"
        elif result["frames"] is None:
            record["no_video"] = _NO_VIDEO.get(family, "the evaluation rendered no frames")
        else:
            from reverie.pipeline.recorder import write_video

            record["video"] = str(write_video(result["frames"], folder / f"{stem}.mp4"))
    target = folder / f"{stem}.json"
    folder.mkdir(exist_ok=True)  # only once the evaluation went through
    target.write_text(json.dumps(_plain(record), indent=2) + "\n")
    return {**record, "json": str(target)}
