"""Expert demonstrations for Crafter: record scripted experts, load them, load human data.

Demonstrations are TorchRL transitions (``pixels``, ``action``, ``("next", ...)``) with an
``episode`` index and an ``is_first`` flag, stored as a TensorDict memory-mapped folder.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from reverie.envs.crafter import ACTIONS, CrafterEnv
from reverie.envs.crafter_experts import CircleExpert, SurvivalExpert, WoodExpert
from reverie.envs.metrics import ACHIEVEMENTS
from reverie.pipeline.config import choice

__all__ = [
    "EXPERTS",
    "run_demonstrations",
    "record_demos",
    "load_demos",
    "load_crafter_episode",
    "load_crafter_dir",
]

# task -> scripted expert
EXPERTS = {"circle": CircleExpert, "survival": SurvivalExpert, "wood": WoodExpert}


def record_demos(
    task: str,
    episodes: int,
    directory: str | os.PathLike,
    *,
    size: int = 64,
    length: int = 500,
    seed: int = 0,
) -> TensorDict:
    """Roll out the scripted expert of ``task`` and save the transitions as a memmap folder.

    Args:
        task: a key of :data:`EXPERTS`.
        episodes: how many episodes.
        directory: where the TensorDict memmap goes (created; must not hold a dataset yet).
        size: image size.
        length: episode time limit.
        seed: seeds the worlds (episode ``i`` uses ``seed + i``) and the expert.
    """
    if task not in EXPERTS:
        raise ValueError(f"Unknown demonstration task {task!r}; allowed: {sorted(EXPERTS)}.")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}.")
    directory = Path(directory)
    if (directory / "meta.json").exists():
        raise FileExistsError(f"{directory} already holds a dataset; choose another folder.")
    parts = []
    for i in range(episodes):
        env = CrafterEnv(size=size, length=length, seed=seed + i)
        ro = env.rollout(length, EXPERTS[task](env, seed=seed + i), break_when_any_done=True)
        env.close()
        ro.set("episode", torch.full(ro.shape, i, dtype=torch.int64))
        first = torch.zeros(*ro.shape, 1, dtype=torch.bool)
        first[0] = True
        ro.set("is_first", first)
        parts.append(ro)
    data = torch.cat(parts)
    data.memmap(directory)
    return data


def load_demos(directory: str | os.PathLike) -> TensorDict:
    """Load a folder written by :func:`record_demos`."""
    directory = Path(directory)
    if not (directory / "meta.json").exists():
        raise FileNotFoundError(f"{directory} holds no demonstration dataset (no meta.json).")
    return TensorDict.load_memmap(directory)


_REQUIRED = ("image", "action", "reward", "done")


def load_crafter_episode(path: str | os.PathLike, *, episode: int = 0) -> TensorDict:
    """Load one episode in the Crafter dataset format (crafter's ``EpisodeRecorder`` .npz).

    The file holds arrays of ``T + 1`` entries: ``image`` (uint8 H x W x 3, the first one is the
    reset observation), ``action`` (int), ``reward``, ``done``, optionally ``discount`` and the
    cumulative ``achievement_<name>`` counts. Malformed files raise ``ValueError`` naming the
    file and what is wrong.
    """
    path = Path(path)
    try:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except Exception as err:  # np.load raises several types for a broken archive
        raise ValueError(f"{path}: not a readable .npz episode ({err}).") from err
    missing = [k for k in _REQUIRED if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing {missing}; a Crafter episode needs {list(_REQUIRED)}.")
    image = arrays["image"]
    if image.dtype != np.uint8 or image.ndim != 4 or image.shape[-1] != 3:
        raise ValueError(
            f"{path}: 'image' must be uint8 (T, H, W, 3), got {image.dtype} {image.shape}."
        )
    steps = image.shape[0] - 1
    if steps < 1:
        raise ValueError(f"{path}: an episode needs at least 2 images, got {image.shape[0]}.")
    for key in _REQUIRED[1:]:
        if arrays[key].shape[0] != steps + 1:
            raise ValueError(
                f"{path}: '{key}' has {arrays[key].shape[0]} entries, 'image' has {steps + 1}."
            )
    action = arrays["action"][1:].astype(np.int64)
    if action.ndim != 1 or action.min() < 0 or action.max() >= len(ACTIONS):
        raise ValueError(f"{path}: 'action' must be integers in [0, {len(ACTIONS)}).")
    done = torch.as_tensor(arrays["done"][1:].astype(bool)).unsqueeze(-1)
    discount = arrays.get("discount")
    terminated = (
        done & torch.as_tensor(discount[1:] == 0).unsqueeze(-1) if discount is not None else done
    )
    counts = np.stack(
        [arrays.get(f"achievement_{a}", np.zeros(steps + 1)) for a in ACHIEVEMENTS], -1
    )
    unlocked = torch.as_tensor((counts[1:] >= 1) & (counts[:-1] < 1))
    pixels = torch.as_tensor(image)
    first = torch.zeros(steps, 1, dtype=torch.bool)
    first[0] = True
    return TensorDict(
        {
            "pixels": pixels[:-1],
            "action": torch.nn.functional.one_hot(torch.as_tensor(action), len(ACTIONS)).bool(),
            "is_first": first,
            "episode": torch.full((steps,), episode, dtype=torch.int64),
            "next": {
                "pixels": pixels[1:],
                "reward": torch.as_tensor(arrays["reward"][1:], dtype=torch.float32).unsqueeze(-1),
                "done": done,
                "terminated": terminated,
                "truncated": done & ~terminated,
                "achievements": unlocked,
            },
        },
        batch_size=[steps],
    )


def load_crafter_dir(directory: str | os.PathLike) -> TensorDict:
    """Load every ``*.npz`` episode of a folder (sorted by name) into one TensorDict."""
    files = sorted(Path(directory).glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"No .npz episodes in {directory}.")
    return torch.cat([load_crafter_episode(f, episode=i) for i, f in enumerate(files)])


def run_demonstrations(cfg, run_dir: str | os.PathLike) -> TensorDict:
    """The demonstrations of a run: ``cfg.algo.demos`` if set, else recorded into the run.

    ``cfg.algo.demos`` may hold a dataset of :func:`record_demos` or crafter ``.npz`` episodes.
    Without it the task's scripted expert records ``cfg.algo.demo_episodes`` episodes into
    ``run_dir/demos`` once; a resumed run loads them from there.
    """
    algo = cfg.algo
    task = choice(algo.task)
    if algo.demos is not None:
        folder = Path(algo.demos)
        if (folder / "meta.json").exists():
            return load_demos(folder)
        return load_crafter_dir(folder)
    folder = Path(run_dir) / "demos"
    if (folder / "meta.json").exists():
        return load_demos(folder)
    return record_demos(
        task,
        algo.demo_episodes,
        folder,
        size=cfg.env.size,
        length=algo.demo_length,
        seed=cfg.seed + 10_000,
    )
