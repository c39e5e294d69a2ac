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
from PIL import Image, ImageEnhance
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from reverie.envs.metrics import ACHIEVEMENTS

__all__ = ["ACTIONS", "INVENTORY", "REWARDS", "STATE_FIELDS", "CrafterEnv", "creation_order"]

ACTIONS: tuple[str, ...] = tuple(constants.actions)
INVENTORY: tuple[str, ...] = tuple(constants.items)
# what ``reward`` may name: crafter's own reward, or a task's (one achievement, every repetition)
REWARDS: tuple[str, ...] = ("crafter", *ACHIEVEMENTS)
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

    @numba.njit(cache=True)
    def _light(canvas, night, daylight, out):  # pragma: no cover - compiled
        # LocalView._tint(night, (0, 16, 64), 0.5), then the day/night mix, then the uint8
        # cast of Env.render: the same float64 operations in the same order as numpy's
        tint = (0.0, 8.0, 32.0)  # 0.5 * (0, 16, 64)
        for i in range(canvas.shape[0]):
            for j in range(canvas.shape[1]):
                for k in range(3):
                    mixed = 0.5 * night[i, j, k] + tint[k]
                    out[i, j, k] = np.uint8(daylight * canvas[i, j, k] + (1 - daylight) * mixed)

except ImportError:  # pragma: no cover - numba is a pinned dependency
    _noise_grid = _light = None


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


class CrafterEnv(EnvBase):
    """Crafter (Hafner, 2021) as a TorchRL env, one world or a batch of them.

    Each step yields:

    - ``pixels``: uint8 ``(size, size, 3)``, crafter's own render;
    - ``reward``: float ``(1,)``, crafter's reward (health change / 10, +1 per new achievement);
      or, with ``reward`` set to an achievement's name, a task's reward: +1 every time that
      achievement's count rises (``"collect_wood"``: one per wood collected), nothing else;
    - ``terminated``: the player died; ``truncated``: the time limit ``length`` was reached
      alive; ``done``: either;
    - ``achievements``: bool ``(22,)`` in :data:`~reverie.envs.metrics.ACHIEVEMENTS` order, the
      achievements unlocked for the first time of the episode on this step (all ``False``
      after a reset), so that ``any`` over an episode gives its unlocks;
    - ``inventory``: int64 ``(16,)`` counts in :data:`INVENTORY` order;
    - ``state``: float32 ``(22,)``, the true low-dimensional state laid out as
      :data:`STATE_FIELDS` (position, facing, inventory, daylight, sleeping), for oracles and
      evaluation.

    The action is one-hot over crafter's 17 actions (:data:`ACTIONS`). With ``num_envs=N``
    the env steps ``N`` worlds in turn and has batch size ``[N]``; partial resets through
    ``"_reset"`` (as collectors send them) reset only the flagged worlds. Stepping and
    resetting reproduce ``crafter.Env`` frame for frame, only faster (see the module
    docstring); one deviation is deliberate: crafter picks which creature to despawn from a
    ``set`` ordered by memory address, and this env from the creatures in creation order
    (:func:`creation_order`), so that a seed fixes the whole episode.

    Args:
        size: side of the square frames, in pixels (at least 18, crafter's smallest).
        length: time limit in steps (``None``: no limit).
        seed: seed of the first world; world ``i`` of a batch uses ``seed + i``. ``None``
            draws one.
        num_envs: ``None`` for an unbatched env, or the number of worlds to batch.
        reward: ``"crafter"`` for crafter's reward, or the name of an achievement in
            :data:`~reverie.envs.metrics.ACHIEVEMENTS` whose every repetition scores 1.
            Crafter's own reward pays each achievement once per episode, which a frame does
            not show; a task's reward pays every repetition, so it depends on the frame and
            the action only.
        device: where the output tensors live.

    Example:
        >>> env = CrafterEnv(size=64, length=100, seed=0, num_envs=2)
        >>> td = env.rollout(3)
        >>> td["next", "pixels"].shape, td["next", "achievements"].shape
        (torch.Size([2, 3, 64, 64, 3]), torch.Size([2, 3, 22]))
    """

    def __init__(
        self,
        *,
        size: int = 64,
        length: int | None = 10000,
        seed: int | None = None,
        num_envs: int | None = None,
        reward: str = "crafter",
        device: torch.device | str = "cpu",
    ):
        if reward not in REWARDS:
            raise ValueError(f"Unknown Crafter reward {reward!r}. Allowed: {', '.join(REWARDS)}.")
        if size < 18:
            raise ValueError(f"Crafter cannot render frames smaller than 18 pixels, got {size}.")
        if num_envs is not None and num_envs < 1:
            raise ValueError(f"num_envs must be None or a positive int, got {num_envs}.")
        super().__init__(
            device=device, batch_size=torch.Size([] if num_envs is None else [num_envs])
        )
        self.size, self.length, self.num_envs = size, length, num_envs
        self.reward = reward
        self._n = 1 if num_envs is None else num_envs
        self._worlds = [
            _FastCrafter(crafter.Env(size=size, length=length, seed=0)) for _ in range(self._n)
        ]
        self._pixels = np.zeros((self._n, size, size, 3), np.uint8)  # the latest frames
        self._make_specs()
        self._set_seed(seed)

    @property
    def crafter_envs(self) -> list[crafter.Env]:
        """The underlying ``crafter.Env`` objects, one per world (for tests and oracles)."""
        return [world.env for world in self._worlds]

    def _make_specs(self) -> None:
        bs, n = self.batch_size, len(ACHIEVEMENTS)
        flag = Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=self.device)
        self.observation_spec = Composite(
            pixels=Bounded(
                0, 255, shape=(*bs, self.size, self.size, 3), dtype=torch.uint8, device=self.device
            ),
            achievements=Categorical(2, shape=(*bs, n), dtype=torch.bool, device=self.device),
            inventory=Bounded(
                0, 9, shape=(*bs, len(INVENTORY)), dtype=torch.int64, device=self.device
            ),
            state=Unbounded(shape=(*bs, len(STATE_FIELDS)), device=self.device),
            shape=bs,
            device=self.device,
        )
        self.action_spec = OneHot(len(ACTIONS), shape=(*bs, len(ACTIONS)), device=self.device)
        self.reward_spec = Unbounded(shape=(*bs, 1), device=self.device)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=bs, device=self.device
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0] >> 1)
        for i, world in enumerate(self._worlds):
            # crafter seeds episode k of a world with hash((seed, k))
            world.env._seed, world.env._episode = int(seed) + i, 0

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            rows = range(self._n)
        else:
            rows = mask.reshape(self._n, -1).any(-1).nonzero().flatten().tolist()
        pixels = self._pixels.copy()
        for i in rows:
            self._worlds[i].reset(pixels[i])
        self._pixels = pixels
        false = np.zeros((self._n, 1), bool)
        return self._output(pixels, np.zeros((self._n, len(ACHIEVEMENTS)), bool), false, false)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(self._n, -1)
        if action.dtype == torch.bool:
            action = action.view(torch.uint8)  # argmax has no bool kernel
        actions = action.argmax(-1).tolist()
        active = tensordict.get("_step", None)
        active = None if active is None else active.reshape(self._n).tolist()
        n = self._n
        pixels = np.empty((n, self.size, self.size, 3), np.uint8)
        reward = np.zeros((n, 1), np.float32)
        dead, over = np.zeros((n, 1), bool), np.zeros((n, 1), bool)
        unlocked = np.zeros((n, len(ACHIEVEMENTS)), bool)
        for i, (world, action) in enumerate(zip(self._worlds, actions)):
            if active is not None and not active[i]:
                pixels[i] = self._pixels[i]
                continue
            if self.reward == "crafter":
                reward[i, 0], dead[i, 0], over[i, 0], names = world.step(action, pixels[i])
            else:
                before = world.env._player.achievements[self.reward]
                _, dead[i, 0], over[i, 0], names = world.step(action, pixels[i])
                reward[i, 0] = world.env._player.achievements[self.reward] - before
            for name in names:
                unlocked[i, _ACHIEVEMENT_INDEX[name]] = True
        self._pixels = pixels
        return self._output(pixels, unlocked, dead, over & ~dead, reward)

    def _output(self, pixels, unlocked, terminated, truncated, reward=None) -> TensorDictBase:
        rows = []
        for world in self._worlds:
            player = world.env._player
            rows.append(
                [
                    *player.pos.tolist(),
                    *player.facing,
                    *player.inventory.values(),
                    world.env._world.daylight,
                    player.sleeping,
                ]
            )
        state = np.array(rows, np.float32)
        inventory = state[:, 4:-2].astype(np.int64)
        out = {
            "pixels": pixels,
            "achievements": unlocked,
            "inventory": inventory,
            "state": state,
            "terminated": terminated,
            "truncated": truncated,
            "done": terminated | truncated,
        }
        if reward is not None:
            out["reward"] = reward
        if self.num_envs is None:
            out = {key: torch.from_numpy(value[0]) for key, value in out.items()}
        else:
            out = {key: torch.from_numpy(value) for key, value in out.items()}
        return TensorDict(out, batch_size=self.batch_size, device=self.device)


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
        canvas[...] = 0
        items = self._item_view()
        (bx, by), (w, h) = self.border, items.shape[:2]
        h0 = self.env._local_view._grid[1] * self.unit[1]  # the local view sits above the items
        self._local_view(canvas[bx : bx + w, by : by + h0])
        canvas[bx : bx + w, by + h0 : by + h0 + h] = items

    def _local_view(self, out: np.ndarray) -> None:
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
        if _light is None or player.sleeping:
            canvas = view._light(canvas, world.daylight)
            if player.sleeping:
                canvas = view._sleep(canvas)
            out[...] = canvas
            return
        # LocalView._light up to its last two (float64, per-pixel) lines, which _light fuses
        night = canvas
        if world.daylight < 0.5:
            night = view._noise(night, 2 * (0.5 - world.daylight), 0.5)
        night = np.asarray(ImageEnhance.Color(Image.fromarray(night.astype(np.uint8))).enhance(0.4))
        _light(canvas, night, float(world.daylight), out)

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
