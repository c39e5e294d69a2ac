"""Crafter as a native TorchRL env, with a lean step that matches ``crafter.Env.step`` exactly.

Crafter's own ``Env.step`` spends most of its time drawing the 9x7 local view one tile at a
time, and computes a semantic map that nobody here reads; ``Env.reset`` evaluates the world's
noise fields one point at a time from Python. :class:`_FastCrafter` drives the same
``crafter.Env`` objects (world, player, random state) through crafter's own update and lighting
code, but draws the tiles from a per-material texture atlas, caches the inventory strip,
evaluates the noise fields on the whole grid at once and skips the semantic map. Pixels,
rewards, dones, achievements and the random streams stay identical to crafter's;
``tests/envs/test_crafter.py`` checks it.
"""

from __future__ import annotations

import operator

import crafter
import numpy as np
import opensimplex
import torch
from crafter import constants, engine, objects, worldgen
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from reverie.envs.metrics import ACHIEVEMENTS

__all__ = ["ACTIONS", "INVENTORY", "STATE_FIELDS", "CrafterEnv", "creation_order"]

ACTIONS: tuple[str, ...] = tuple(constants.actions)
INVENTORY: tuple[str, ...] = tuple(constants.items)
# layout of the ``state`` vector, one name per entry
STATE_FIELDS: tuple[str, ...] = (
    "pos_x",
    "pos_y",
    "facing_x",
    "facing_y",
    *INVENTORY,
    "daylight",
    "sleeping",
)
if tuple(constants.achievements) != ACHIEVEMENTS:  # pragma: no cover - guards a crafter upgrade
    raise ImportError("reverie.envs.metrics.ACHIEVEMENTS no longer matches crafter's order.")

_ACHIEVEMENT_INDEX = {name: i for i, name in enumerate(ACHIEVEMENTS)}
_WALKABLE = frozenset(constants.walkable)
_ITEM_CACHE_SIZE = 4096


try:  # numba is what makes opensimplex fast; without it crafter's own worldgen is used
    import numba
    from opensimplex.internals import _noise3

    @numba.njit(cache=True)
    def _noise_grid(xs, ys, z, perm, perm_grad_index3):  # pragma: no cover - compiled
        out = np.empty((xs.size, ys.size))
        for i in range(xs.size):
            for j in range(ys.size):
                out[i, j] = _noise3(xs[i], ys[j], z, perm, perm_grad_index3)
        return out

except ImportError:  # pragma: no cover - numba is a pinned dependency
    _noise_grid = None


def creation_order(world: engine.World, objs: set) -> list:
    """The objects of one of crafter's chunk sets, oldest first.

    Crafter keeps each chunk's creatures in a ``set``, whose order follows ``id()``, and
    despawns ``creatures[random.randint(n)]`` from it: the same seed then gives different
    worlds from one process to the next. Handing ``_balance_chunk`` this list instead makes
    the despawn choice depend on the seed only.

    Args:
        world: the crafter world the objects live in.
        objs: one value of ``world.chunks``.

    Returns:
        The objects sorted by their index in ``world._objects`` (their order of creation).
    """
    return sorted(objs, key=lambda obj: world._obj_map[obj.pos[0], obj.pos[1]])


class _FastCrafter:
    """Reset, step and render one ``crafter.Env`` exactly as crafter does, minus the waste.

    Every method mirrors the crafter method named in its docstring, line for line where the
    order of random draws matters; only pure, side-effect-free computations are replaced.
    """

    def __init__(self, env: crafter.Env):
        self.env = env
        self.unit = env._size // env._view  # per-axis tile size in pixels
        self.border = (env._size - self.unit * env._view) // 2
        self._atlas = None  # material id -> (unit, unit, 3) tile, last row: outside the map
        self._items: dict[tuple[int, ...], np.ndarray] = {}

    # -- reset ---------------------------------------------------------------------------------

    def reset(self, out: np.ndarray) -> None:
        """``crafter.Env.reset``, rendering the first frame into ``out`` (H, W, 3)."""
        env = self.env
        center = (env._world.area[0] // 2, env._world.area[1] // 2)
        env._episode += 1
        env._step = 0
        env._world.reset(seed=hash((env._seed, env._episode)) % (2**31 - 1))
        env._update_time()
        env._player = objects.Player(env._world, center)
        env._last_health = env._player.health
        env._world.add(env._player)
        env._unlocked = set()
        if _noise_grid is None:
            worldgen.generate_world(env._world, env._player)
        else:
            _generate_world(env._world, env._player)
        self.render(out)

    # -- step ----------------------------------------------------------------------------------

    def step(self, action: int, out: np.ndarray) -> tuple[float, bool, bool, set[str]]:
        """``crafter.Env.step`` without the semantic map and the info dict.

        Returns:
            ``(reward, dead, over, unlocked)``; the frame is rendered into ``out``.
        """
        env = self.env
        env._step += 1
        env._update_time()
        player = env._player
        player.action = ACTIONS[action]
        radius = 2 * max(env._view)
        for obj in env._world.objects:
            # the player moves during its own update, so read its position every time
            px, py = player.pos.tolist()
            ox, oy = obj.pos.tolist()
            if abs(ox - px) + abs(oy - py) < radius:
                obj.update()
        if env._step % 10 == 0:
            for chunk, objs in env._world.chunks.items():
                env._balance_chunk(chunk, creation_order(env._world, objs))
        self.render(out)
        reward = (player.health - env._last_health) / 10
        env._last_health = player.health
        unlocked = {
            name
            for name, count in player.achievements.items()
            if count > 0 and name not in env._unlocked
        }
        if unlocked:
            env._unlocked |= unlocked
            reward += 1.0
        dead = player.health <= 0
        over = bool(env._length and env._step >= env._length)
        return reward, dead, over, unlocked

    # -- render --------------------------------------------------------------------------------

    def render(self, out: np.ndarray) -> None:
        """``crafter.Env.render`` at the env's size, written into ``out`` (H, W, 3)."""
        canvas = out.transpose(1, 0, 2)  # crafter draws in (x, y) order
        local = self._local_view()
        items = self._item_view()
        (bx, by), (w, h), ih = self.border, local.shape[:2], items.shape[1]
        canvas[...] = 0
        canvas[bx : bx + w, by : by + h] = local
        canvas[bx : bx + w, by + h : by + h + ih] = items

    def _local_view(self) -> np.ndarray:
        """``engine.LocalView.__call__``: tiles from an atlas, objects and light as crafter."""
        env = self.env
        view, world, player = env._local_view, env._world, env._player
        (gx, gy), (ox, oy), (ux, uy) = view._grid, view._offset, self.unit
        atlas = self._tile_atlas()
        x0, y0 = int(player.pos[0]) - ox, int(player.pos[1]) - oy
        xa, ya = max(x0, 0), max(y0, 0)
        xb, yb = min(x0 + gx, world.area[0]), min(y0 + gy, world.area[1])
        ids = np.full((gx, gy), len(atlas) - 1, np.intp)
        ids[xa - x0 : xb - x0, ya - y0 : yb - y0] = world._mat_map[xa:xb, ya:yb]
        canvas = atlas[ids].transpose(0, 2, 1, 3, 4).reshape(gx * ux, gy * uy, 3)
        # objects sit on distinct cells, so their draw order does not matter
        window = world._obj_map[xa:xb, ya:yb]
        for i, j in zip(*np.nonzero(window)):
            obj = world._objects[window[i, j]]
            texture = env._textures.get(obj.texture, self.unit)
            pos = np.array(((i + xa - x0) * ux, (j + ya - y0) * uy))
            engine._draw_alpha(canvas, pos, texture)
        canvas = view._light(canvas, world.daylight)
        if player.sleeping:
            canvas = view._sleep(canvas)
        return canvas

    def _tile_atlas(self) -> np.ndarray:
        names = self.env._world._mat_names
        if self._atlas is None or len(self._atlas) != len(names) + 1:
            textures = self.env._textures
            tiles = [textures.get(names[i], self.unit)[..., :3] for i in range(len(names))]
            tiles.append(np.full_like(tiles[0], 127))  # LocalView's background
            self._atlas = np.stack(tiles)
        return self._atlas

    def _item_view(self) -> np.ndarray:
        """``engine.ItemView.__call__``, cached on the inventory counts."""
        inventory = self.env._player.inventory
        key = tuple(inventory.values())
        canvas = self._items.get(key)
        if canvas is None:
            if len(self._items) >= _ITEM_CACHE_SIZE:
                self._items.clear()
            canvas = self._items[key] = self.env._item_view(inventory, self.unit)
        return canvas


def _generate_world(world: engine.World, player: objects.Player) -> None:
    """``crafter.worldgen.generate_world`` with the noise fields evaluated on the whole grid.

    The branch structure below is ``worldgen._set_material`` / ``_set_object``; the world's
    random draws happen in the same order and under the same conditions.
    """
    simplex = opensimplex.OpenSimplex(seed=world.random.randint(0, 2**31 - 1))
    perm, grad = simplex._perm, simplex._perm_grad_index3
    w, h = world.area
    xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)

    def noise(z, sizes, normalize=True, fx=None, fy=None):
        sizes = sizes if isinstance(sizes, dict) else {sizes: 1}
        gx, gy = (xs if fx is None else fx), (ys if fy is None else fy)
        value = 0
        for size, weight in sizes.items():
            value = value + weight * _noise_grid(gx / size, gy / size, float(z), perm, grad)
        if normalize:
            value = value / sum(sizes.values())
        return value

    px, py = player.pos
    start = 4 - np.sqrt((xs[:, None] - px) ** 2 + (ys[None, :] - py) ** 2)
    start = start + 2 * noise(8, 3)
    start = 1 / (1 + np.exp(-start))
    water = noise(3, {15: 1, 5: 0.15}, False) + 0.1
    water = water - 2 * start
    mountain = noise(0, {15: 1, 5: 0.3})
    mountain = mountain - (4 * start + 0.3 * water)
    cave = (noise(6, 7) > 0.15) & (mountain > 0.3)
    htunnel = noise(7, 3, fx=2 * xs, fy=ys / 5) > 0.4
    vtunnel = noise(7, 3, fx=xs / 5, fy=2 * ys) > 0.4
    coal = noise(1, 8) > 0
    iron = noise(2, 6) > 0.4
    lava = (mountain > 0.3) & (noise(6, 5) > 0.35)
    sand = (0.25 < water) & (water <= 0.35) & (noise(4, 9) > -0.2)
    tree = noise(5, 7) > 0

    ids = world._mat_ids
    grass = start > 0.5
    rock = ~grass & (mountain > 0.15)
    tunnels = rock & ~cave & (htunnel | vtunnel)
    mat = np.full((w, h), ids["grass"], np.uint8)
    mat[rock] = ids["stone"]
    mat[rock & (cave | tunnels)] = ids["path"]
    lowland = ~grass & ~rock
    mat[lowland & sand] = ids["sand"]
    mat[lowland & ~sand & (water > 0.3)] = ids["water"]

    # only these cells draw random numbers; visit them in crafter's (x, then y) order
    ore = rock & ~cave & ~tunnels
    forest = lowland & ~sand & ~(water > 0.3) & tree
    cells = ore | forest
    draws = _Draws(world.random, 3 * int(ore.sum()) + int(forest.sum()))
    draw = draws.draw
    out = []
    for f, c, i, d, v in zip(
        *(m[cells].tolist() for m in (forest, coal, iron, mountain > 0.18, lava))
    ):
        if f:
            out.append(ids["tree"] if draw() > 0.8 else ids["grass"])
        elif c and draw() > 0.85:
            out.append(ids["coal"])
        elif i and draw() > 0.75:
            out.append(ids["iron"])
        elif d and draw() > 0.994:
            out.append(ids["diamond"])
        else:
            out.append(ids["lava"] if v else ids["stone"])
    draws.close()
    mat[cells] = out
    world._mat_map[:] = mat

    cells = np.isin(mat, [ids[m] for m in _WALKABLE])
    dist2 = (np.arange(w)[:, None] - int(px)) ** 2 + (np.arange(h)[None, :] - int(py)) ** 2
    is_grass = mat == ids["grass"]
    is_tunnel = (mat == ids["path"]) & tunnels
    draws = _Draws(world.random, 3 * int(cells.sum()))
    draw = draws.draw
    for x, y, d2, g, t in zip(
        *(m.tolist() for m in np.nonzero(cells)),
        *(m[cells].tolist() for m in (dist2, is_grass, is_tunnel)),
    ):
        if d2 > 9 and g and draw() > 0.985:
            world.add(objects.Cow(world, (x, y)))
        elif d2 > 100 and draw() > 0.993:
            world.add(objects.Zombie(world, (x, y), player))
        elif t and draw() > 0.95:
            world.add(objects.Skeleton(world, (x, y), player))
    draws.close()


class _Draws:
    """At most ``n`` successive ``random.uniform()`` draws, fetched in one call.

    ``RandomState.uniform()`` is ``0.0 + 1.0 * next_double``: the same number, and the same
    advance of the stream, as one element of ``random_sample(n)``. :meth:`close` rewinds the
    stream and advances it by exactly the number of draws taken, leaving the state that
    scalar calls would have left.
    """

    def __init__(self, random: np.random.RandomState, n: int):
        self._random, self._n = random, n
        self._state = random.get_state()
        self._left = iter(random.random_sample(n).tolist())
        self.draw = self._left.__next__

    def close(self) -> None:
        """Rewind the stream to just after the draws taken."""
        self._random.set_state(self._state)
        self._random.random_sample(self._n - operator.length_hint(self._left))
