"""Scripted Crafter experts for the thesis's tasks (Dreamer + AIL demonstrations).

The experts read the true world through :attr:`reverie.envs.crafter.CrafterEnv.crafter_envs`
(they are oracles that produce demonstrations; no learner sees what they see) and write a
one-hot ``action`` like any TorchRL policy: ``td = expert(td)``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

from reverie.envs.crafter import ACTIONS, CrafterEnv

__all__ = ["CircleExpert", "SurvivalExpert", "WoodExpert", "count_loops", "LOOP_MOVES"]

_MOVES = {"move_left": (-1, 0), "move_right": (1, 0), "move_up": (0, -1), "move_down": (0, 1)}
_WALKABLE = ("grass", "sand", "path")
# The perimeter of a 3x3 square, clockwise from its top-left corner: 8 moves back to the start.
LOOP_MOVES: tuple[str, ...] = (
    ("move_right",) * 2 + ("move_down",) * 2 + ("move_left",) * 2 + ("move_up",) * 2
)


def _one_hot(name: str) -> torch.Tensor:
    out = torch.zeros(len(ACTIONS), dtype=torch.bool)
    out[ACTIONS.index(name)] = True
    return out


class _Expert:
    """Shared plumbing: the world of one crafter instance and writing the action."""

    def __init__(self, env: CrafterEnv, *, seed: int = 0):
        if env.num_envs is not None:
            raise ValueError("Scripted experts drive an unbatched CrafterEnv (num_envs=None).")
        self.env = env
        self.rng = np.random.default_rng(seed)

    @property
    def _world(self):
        return self.env.crafter_envs[0]._world

    @property
    def _player(self):
        return self.env.crafter_envs[0]._player

    def _free(self, pos) -> bool:
        material, obj = self._world[pos]
        return material in _WALKABLE and obj is None

    def act(self) -> str:
        """The name of the next action."""
        raise NotImplementedError

    def _approach(self, is_target) -> str | None:
        """Face an adjacent target tile, or step along the shortest free path towards one.

        ``is_target(pos)`` tells whether a tile is a target. Returns ``"do"`` when the player
        already faces one, and None when no target is reachable.
        """
        player, world = self._player, self._world
        pos = (int(player.pos[0]), int(player.pos[1]))
        ahead = (pos[0] + int(player.facing[0]), pos[1] + int(player.facing[1]))
        if is_target(ahead):
            return "do"
        for name, (dx, dy) in _MOVES.items():
            if is_target((pos[0] + dx, pos[1] + dy)):
                return name  # blocked by the target: the move only turns the player to face it
        first: dict[tuple[int, int], str | None] = {pos: None}
        queue = deque([pos])
        while queue:
            cur = queue.popleft()
            for name, (dx, dy) in _MOVES.items():
                nxt = (cur[0] + dx, cur[1] + dy)
                if nxt in first or world[nxt][0] is None:
                    continue
                if is_target(nxt):
                    return first[cur] or name
                if self._free(nxt):
                    first[nxt] = first[cur] or name
                    queue.append(nxt)
        return None

    def _material(self, name: str):
        return lambda pos: self._world[pos][0] == name

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the expert's one-hot action into ``tensordict``."""
        tensordict.set("action", _one_hot(self.act()))
        return tensordict


class WoodExpert(_Expert):
    """Walk to the nearest tree by breadth-first search over walkable tiles and collect wood.

    Args:
        env: the unbatched CrafterEnv it acts in.
        seed: seeds the random moves it makes when no tree is reachable.
    """

    def act(self) -> str:
        """Face a tree and ``do``, or take the next step of the shortest path to one."""
        step = self._approach(self._material("tree"))
        return step if step is not None else str(self.rng.choice(list(_MOVES)))


class CircleExpert(_Expert):
    """Walk the perimeter of a 3x3 square again and again (the thesis's Circle task).

    When a loop is blocked it takes random moves until the square ahead is free.

    Args:
        env: the unbatched CrafterEnv it acts in.
        seed: seeds the random moves.
    """

    def __init__(self, env: CrafterEnv, *, seed: int = 0):
        super().__init__(env, seed=seed)
        self._step = 0

    def _loop_is_free(self, start: Sequence[int]) -> bool:
        x, y = int(start[0]), int(start[1])
        for name in LOOP_MOVES:
            dx, dy = _MOVES[name]
            x, y = x + dx, y + dy
            if (x, y) != tuple(int(v) for v in self._player.pos) and not self._free((x, y)):
                return False
        return True

    def act(self) -> str:
        """The next move of the loop, or a random move to find room for one."""
        if self._step % len(LOOP_MOVES) == 0 and not self._loop_is_free(self._player.pos):
            return str(self.rng.choice(list(_MOVES)))
        name = LOOP_MOVES[self._step % len(LOOP_MOVES)]
        self._step += 1
        return name


class SurvivalExpert(_Expert):
    """Survive and climb Crafter's first tech steps (the thesis's Survival task).

    In order of urgency: fight an adjacent zombie, sleep when energy is low, drink when thirsty,
    eat a cow when hungry;
    otherwise collect wood, place a table, make a wood pickaxe and a wood sword, then collect
    stone, and keep collecting wood.

    Args:
        env: the unbatched CrafterEnv it acts in.
        seed: seeds the random moves it makes when nothing useful is reachable.
        low: the level (out of 9) of food, drink or energy that triggers eating, drinking or
            sleeping.
    """

    def __init__(self, env: CrafterEnv, *, seed: int = 0, low: int = 4):
        super().__init__(env, seed=seed)
        self.low = low

    def _cow(self, pos) -> bool:
        obj = self._world[pos][1]
        return obj is not None and type(obj).__name__ == "Cow"

    def _zombie(self, pos) -> bool:
        obj = self._world[pos][1]
        return obj is not None and type(obj).__name__ == "Zombie"

    def _zombie_within(self, distance: int) -> bool:
        player = self._player
        return any(
            type(obj).__name__ == "Zombie" and player.distance(obj) <= distance
            for obj in self._world.objects
        )

    def _safe_random_move(self) -> str:
        pos = (int(self._player.pos[0]), int(self._player.pos[1]))
        safe = [n for n, (dx, dy) in _MOVES.items() if self._free((pos[0] + dx, pos[1] + dy))]
        return str(self.rng.choice(safe or list(_MOVES)))

    def _near(self, material: str) -> bool:
        nearby, _ = self._world.nearby(self._player.pos, 1)
        return material in nearby

    def act(self) -> str:
        """The most urgent useful action."""
        player = self._player
        inv = player.inventory
        if player.sleeping:
            return "noop"
        pos = (int(player.pos[0]), int(player.pos[1]))
        for name, (dx, dy) in _MOVES.items():
            if self._zombie((pos[0] + dx, pos[1] + dy)):  # fight what is next to us first
                ahead = (pos[0] + int(player.facing[0]), pos[1] + int(player.facing[1]))
                return "do" if self._zombie(ahead) else name
        if inv["energy"] < self.low and not self._zombie_within(6):
            return (
                "sleep"  # a zombie hits a sleeper for 7 of 9 health: sleep only when none is near
            )
        plan = []
        if inv["drink"] < self.low:
            plan.append(self._material("water"))
        if inv["food"] < self.low:
            plan.append(self._cow)
        if not inv["wood_pickaxe"] or not inv["wood_sword"]:
            if self._near("table") and inv["wood"] >= 1:
                return "make_wood_pickaxe" if not inv["wood_pickaxe"] else "make_wood_sword"
            if inv["wood"] >= 4 and not self._near("table"):
                ahead = player.pos + player.facing
                if self._free(tuple(int(v) for v in ahead)):
                    return "place_table"
                plan.append(lambda pos: self._free(pos))  # turn towards free ground
            plan.append(self._material("tree"))
        else:
            plan += [self._material("stone"), self._material("tree")]
        for target in plan:
            step = self._approach(target)
            if step is not None:
                return step
        return self._safe_random_move()


def count_loops(positions: torch.Tensor | np.ndarray) -> int:
    """Count completed 3x3 loops in a trajectory of player positions ``(T, 2)``.

    A loop is 8 consecutive moves, each of one tile, around the perimeter of a 3x3 square in
    either direction, ending where they started; loops do not overlap.
    """
    pos = np.asarray(positions, dtype=np.int64)
    moves = np.diff(pos, axis=0)
    step = moves[np.abs(moves).sum(1) > 0]  # stand-still steps (noop, turning, blocked) skipped
    count, i = 0, 0
    while i + 8 <= len(step):
        window = step[i : i + 8]
        sides = [tuple(w) for w in window]
        runs = [sides[j] for j in range(0, 8, 2)]
        pairs_equal = all(sides[j] == sides[j + 1] for j in range(0, 8, 2))
        turns = all(
            runs[k][0] * runs[k + 1][0] + runs[k][1] * runs[k + 1][1] == 0 for k in range(3)
        )
        closed = window.sum(0).tolist() == [0, 0]
        if pairs_equal and turns and closed and len(set(runs)) == 4:
            count += 1
            i += 8
        else:
            i += 1
    return count
