"""Evaluation episodes: returns, Crafter's score and success-rate table, and a video."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from reverie.envs.metrics import ACHIEVEMENTS, achievement_table, crafter_score
from reverie.pipeline.config import choice

__all__ = [
    "evaluate",
    "evaluate_goals",
    "crafter_task_metrics",
    "crafter_evaluation",
    "evaluate_crafter_run",
    "eval_seed",
    "exploration_type",
    "TASKS",
    "write_achievement_table",
]

EVAL_SEED_OFFSET = 1_000_003


def eval_seed(seed: int) -> int:
    """The seed of a run's evaluation envs, shared by every learner and baseline of ``seed``.

    Training envs are seeded ``seed + frames`` at each (re)start; the offset keeps the
    evaluation worlds apart from those of any run shorter than a million frames.
    """
    return seed + EVAL_SEED_OFFSET


EXPLORATIONS = {"random": ExplorationType.RANDOM, "deterministic": ExplorationType.DETERMINISTIC}


def exploration_type(name) -> ExplorationType:
    """The ``ExplorationType`` of an ``eval_exploration`` value: random or deterministic."""
    name = choice(name)
    if name not in EXPLORATIONS:
        raise ValueError(f"Unknown eval_exploration {name!r}; allowed: {', '.join(EXPLORATIONS)}.")
    return EXPLORATIONS[name]


@torch.no_grad()
def evaluate(
    env: EnvBase, policy: TensorDictModuleBase, *, episodes: int, max_steps: int
) -> dict[str, Any]:
    """Run ``episodes`` deterministic episodes of ``policy`` in ``env``.

    Returns:
        A dict with ``metrics`` (``eval/`` scalars), ``frames`` (the first episode's pixels, for a
        video) and, for envs with ``achievements``, ``table`` (per-achievement success rates).
    """
    returns, lengths, unlocks, frames = [], [], [], None
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            ro = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(ro["next", "reward"].sum()))
            lengths.append(ro.numel())
            if frames is None and "pixels" in ro.keys():
                frames = torch.cat([ro["pixels"], ro["next", "pixels"][-1:]])
            if ("next", "achievements") in ro.keys(True):
                unlocks.append(ro["next", "achievements"])
    metrics = {
        "eval/return": sum(returns) / len(returns),
        "eval/episode_length": sum(lengths) / len(lengths),
    }
    out: dict[str, Any] = {"metrics": metrics, "frames": frames, "returns": returns}
    if unlocks:
        table = achievement_table(unlocks)
        metrics["eval/crafter_score"] = crafter_score(table)
        metrics["eval/achievements_unlocked"] = float(sum(r > 0 for r in table.values()))
        out["table"] = table
    return out


def write_achievement_table(
    table: dict[str, float], path: str | os.PathLike, frames: int, episodes: int
) -> Path:
    """Append one row per evaluation to a CSV of per-achievement success rates (percent)."""
    path = Path(path)
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(["frames", "episodes", *ACHIEVEMENTS, "score"])
        writer.writerow(
            [
                frames,
                episodes,
                *(f"{100 * table[a]:.1f}" for a in ACHIEVEMENTS),
                f"{crafter_score(table):.3f}",
            ]
        )
    return path


@torch.no_grad()
def evaluate_goals(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    episodes: int,
    max_steps: int,
    threshold: float,
    seed: int,
    video_episodes: int = 4,
) -> dict[str, Any]:
    """Reach a fixed, seeded set of goals and measure how close the agent ends.

    The env is re-seeded with ``seed`` first, so every evaluation faces the same goals. It must
    write ``achieved_goal`` and ``("goal", "state")`` (the true positions).

    Returns:
        ``metrics`` (``eval/final_distance``, ``eval/success_rate`` within ``threshold``,
        ``eval/final_latent_distance`` where latents exist, ``eval/return``), per-episode
        ``distances``, and ``frames``: the first episodes beside their goal image, for a video.
    """
    env.set_seed(seed)
    dists, latent_dists, returns, clips = [], [], [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for ep in range(episodes):
            ro = env.rollout(max_steps, policy, break_when_any_done=True)
            last = ro[-1]["next"]
            dists.append(float((last["achieved_goal"] - last["goal", "state"]).norm()))
            returns.append(float(ro["next", "reward"].sum()))
            if "latent" in last.keys():
                latent_dists.append(float((last["latent"] - last["goal", "latent"]).norm()))
            if ep < video_episodes and ("goal", "pixels") in ro.keys(True):
                goal = ro[0]["goal", "pixels"].expand_as(ro["next", "pixels"])
                clips.append(torch.cat([ro["next", "pixels"], goal], dim=-2))
    metrics = {
        "eval/final_distance": sum(dists) / len(dists),
        "eval/success_rate": sum(d < threshold for d in dists) / len(dists),
        "eval/return": sum(returns) / len(returns),
    }
    if latent_dists:
        metrics["eval/final_latent_distance"] = sum(latent_dists) / len(latent_dists)
    frames = torch.cat(clips) if clips else None
    return {"metrics": metrics, "distances": dists, "frames": frames}


TASKS = ("circle", "wood", "survival")


def crafter_task_metrics(task: str, episodes: list) -> dict[str, float]:
    """The thesis's per-task metrics over Crafter episodes (rollout tensordicts).

    Every task reports the Crafter score and the per-achievement success rates
    (``eval/success/<name>``, fractions). Besides:

    - ``wood``: ``eval/collect_wood_rate`` and ``eval/wood_per_episode`` (wood collected, counted
      from the inventory's increases);
    - ``circle``: ``eval/loops_per_episode``, completed 3x3 loops;
    - ``survival``: the Crafter score is the metric.
    """
    from reverie.envs.crafter import INVENTORY, STATE_FIELDS
    from reverie.envs.crafter_experts import count_loops

    if task not in TASKS:
        raise ValueError(f"Unknown Crafter task {task!r}; allowed: {TASKS}.")
    if not episodes:
        raise ValueError("crafter_task_metrics needs at least one episode.")
    table = achievement_table([ep["next", "achievements"] for ep in episodes])
    metrics = {"eval/crafter_score": crafter_score(table)}
    metrics.update({f"eval/success/{k}": v for k, v in table.items()})
    n = len(episodes)
    if task == "wood":
        wood = INVENTORY.index("wood")
        collected = []
        for ep in episodes:
            counts = torch.cat([ep[:1]["inventory"], ep["next", "inventory"]])[:, wood]
            collected.append(float(counts.diff().clamp_min(0).sum()))
        metrics["eval/collect_wood_rate"] = table["collect_wood"]
        metrics["eval/wood_per_episode"] = sum(collected) / n
    if task == "circle":
        pos = [STATE_FIELDS.index("pos_x"), STATE_FIELDS.index("pos_y")]
        loops = [
            count_loops(torch.cat([ep[:1]["state"], ep["next", "state"]])[:, pos])
            for ep in episodes
        ]
        metrics["eval/loops_per_episode"] = sum(loops) / n
    return metrics


@torch.no_grad()
def crafter_evaluation(
    env: EnvBase,
    policy,
    task: str,
    *,
    episodes: int,
    max_steps: int,
    exploration="random",
    greedy: bool = True,
    seed: int | None = None,
    before_episode=None,
) -> tuple[dict[str, float], list]:
    """Evaluate ``policy`` on a Crafter task, sampled (as DreamerV3 evaluates) and greedy.

    The episodes run under ``exploration``; with ``greedy`` and a sampled primary evaluation,
    the same worlds are played again with the policy's mode, and those metrics are added under
    names ending in ``_greedy`` (``eval/collect_wood_rate_greedy``). Reseeding ``env`` with
    ``seed`` before each pass gives every evaluation, and every method, the same worlds.

    Args:
        env: a Crafter env (unbatched).
        policy: the policy to evaluate; any torchrl policy, :class:`RandomPolicy` included.
        task: ``circle``, ``wood`` or ``survival`` (see :func:`crafter_task_metrics`).
        episodes: episodes per pass.
        max_steps: step cap of an episode.
        exploration: ``random`` or ``deterministic`` (an ``eval_exploration`` value).
        greedy: also evaluate the mode, when ``exploration`` samples.
        seed: reseed ``env`` with it before each pass; ``None`` leaves the env's stream as is.
        before_episode: called before each episode (e.g. to reset a recurrent policy).

    Returns:
        The metrics (per-achievement success rates of the primary pass included, plus
        ``eval/return``) and the primary pass's episodes.

    Example:
        >>> from torchrl.envs.utils import RandomPolicy
        >>> from reverie.envs import make_env
        >>> from reverie.pipeline.evaluate import crafter_evaluation
        >>> env = make_env("crafter", size=32, length=20, seed=0)
        >>> metrics, eps = crafter_evaluation(env, RandomPolicy(env.action_spec), "wood",
        ...                                   episodes=2, max_steps=20, greedy=False, seed=1)
        >>> len(eps), "eval/collect_wood_rate" in metrics
        (2, True)
    """
    primary = exploration_type(exploration)

    def play(kind: ExplorationType) -> list:
        if seed is not None:
            env.set_seed(seed)
        out = []
        with set_exploration_type(kind):
            for _ in range(episodes):
                if before_episode is not None:
                    before_episode()
                out.append(env.rollout(max_steps, policy, break_when_any_done=True))
        return out

    played = play(primary)
    metrics = crafter_task_metrics(task, played)
    metrics["eval/return"] = float(sum(ep["next", "reward"].sum() for ep in played) / episodes)
    if greedy and primary != ExplorationType.DETERMINISTIC:
        mode = play(ExplorationType.DETERMINISTIC)
        extra = crafter_task_metrics(task, mode)
        extra["eval/return"] = float(sum(ep["next", "reward"].sum() for ep in mode) / episodes)
        metrics.update({f"{k}_greedy": v for k, v in extra.items() if "/success/" not in k})
    return metrics, played


def evaluate_crafter_run(cfg, env: EnvBase, policy, *, before_episode=None):
    """:func:`crafter_evaluation` under a run's own settings.

    Reads ``cfg.eval_episodes``, ``cfg.eval_max_steps``, ``cfg.algo.task``,
    ``cfg.algo.eval_exploration`` and ``cfg.algo.eval_greedy``, and plays the run's seeded
    evaluation worlds (:func:`eval_seed`), the same for every learner and baseline.
    """
    algo = cfg.algo
    return crafter_evaluation(
        env,
        policy,
        choice(algo.task),
        episodes=cfg.eval_episodes,
        max_steps=cfg.eval_max_steps,
        exploration=algo.eval_exploration,
        greedy=algo.eval_greedy,
        seed=eval_seed(cfg.seed),
        before_episode=before_episode,
    )
