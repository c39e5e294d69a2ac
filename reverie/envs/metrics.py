"""Crafter's evaluation metrics: the score and the per-achievement success-rate table."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import torch

__all__ = ["ACHIEVEMENTS", "crafter_score", "achievement_table"]

# crafter's own order (sorted names, as crafter.constants.achievements lists them)
ACHIEVEMENTS: tuple[str, ...] = (
    "collect_coal",
    "collect_diamond",
    "collect_drink",
    "collect_iron",
    "collect_sapling",
    "collect_stone",
    "collect_wood",
    "defeat_skeleton",
    "defeat_zombie",
    "eat_cow",
    "eat_plant",
    "make_iron_pickaxe",
    "make_iron_sword",
    "make_stone_pickaxe",
    "make_stone_sword",
    "make_wood_pickaxe",
    "make_wood_sword",
    "place_furnace",
    "place_plant",
    "place_stone",
    "place_table",
    "wake_up",
)


def crafter_score(success_rates: Mapping[str, float] | Sequence[float] | torch.Tensor) -> float:
    """Crafter's score: ``exp(mean(ln(1 + p))) - 1`` with ``p`` in percent.

    Args:
        success_rates: the 22 success rates, as fractions in [0, 1], either in
            :data:`ACHIEVEMENTS` order or as a mapping from achievement name to rate.

    Returns:
        The score, in percent (0 to 100).

    Example:
        >>> crafter_score([0.0] * 22)
        0.0
    """
    if isinstance(success_rates, Mapping):
        unknown = sorted(set(success_rates) - set(ACHIEVEMENTS))
        if unknown:
            raise ValueError(f"Unknown achievements {unknown}; allowed: {list(ACHIEVEMENTS)}")
        rates = [float(success_rates.get(name, 0.0)) for name in ACHIEVEMENTS]
    else:
        rates = [float(r) for r in torch.as_tensor(success_rates).flatten().tolist()]
    if len(rates) != len(ACHIEVEMENTS):
        raise ValueError(f"Expected {len(ACHIEVEMENTS)} success rates, got {len(rates)}.")
    bad = [r for r in rates if not 0.0 <= r <= 1.0]
    if bad:
        raise ValueError(f"Success rates must be fractions in [0, 1], got {bad}.")
    return math.exp(sum(math.log(1.0 + 100.0 * r) for r in rates) / len(rates)) - 1.0


def achievement_table(episodes: Iterable[torch.Tensor]) -> dict[str, float]:
    """Turn a run's episodes into the per-achievement success-rate table.

    Args:
        episodes: one tensor per episode, either the per-step unlocks ``bool[T, 22]`` (the
            ``achievements`` key of a rollout) or the per-episode flags ``bool[22]``.

    Returns:
        A dict from achievement name to the fraction of episodes that unlocked it at least once.
    """
    unlocked = []
    for ep in episodes:
        ep = torch.as_tensor(ep).bool()
        if ep.ndim == 0 or ep.shape[-1] != len(ACHIEVEMENTS):
            raise ValueError(
                f"Episode achievements must end in {len(ACHIEVEMENTS)}, got {ep.shape}."
            )
        unlocked.append(ep.reshape(-1, len(ACHIEVEMENTS)).any(0))
    if not unlocked:
        raise ValueError("achievement_table needs at least one episode.")
    rates = torch.stack(unlocked).float().mean(0)
    return {name: float(rate) for name, rate in zip(ACHIEVEMENTS, rates)}
