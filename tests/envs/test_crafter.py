from __future__ import annotations

import crafter
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy, check_env_specs

from reverie.envs import env_kwargs, make_env
from reverie.envs.crafter import ACTIONS, INVENTORY, STATE_FIELDS, CrafterEnv, creation_order
from reverie.envs.metrics import ACHIEVEMENTS

NOOP, DO = ACTIONS.index("noop"), ACTIONS.index("do")


class ReferenceCrafter(crafter.Env):
    """crafter.Env itself; only its despawn choice walks a chunk's creatures oldest first.

    Unpatched, crafter picks from a set ordered by memory address, so that two crafter.Env
    with one seed already disagree with each other (see ``creation_order``).
    """

    def _balance_chunk(self, chunk, objs):
        super()._balance_chunk(chunk, creation_order(self._world, objs))


def one_hot(action: int, batch: tuple[int, ...] = ()) -> torch.Tensor:
    out = torch.zeros(*batch, len(ACTIONS), dtype=torch.bool)
    out[..., action] = True
    return out


def step(env: CrafterEnv, action: int) -> TensorDict:
    td = TensorDict({"action": one_hot(action, tuple(env.batch_size))}, env.batch_size)
    return env.step(td)["next"]


def frames(seed: int, actions: list[int]) -> torch.Tensor:
    env = CrafterEnv(seed=seed)
    out = [env.reset()["pixels"]]
    out += [step(env, a)["pixels"] for a in actions]
    return torch.stack(out)


@pytest.mark.parametrize("num_envs", [None, 2])
def test_check_env_specs(num_envs):
    env = CrafterEnv(size=32, length=20, seed=0, num_envs=num_envs)
    check_env_specs(env)
    assert env.batch_size == (() if num_envs is None else (num_envs,))


@pytest.mark.parametrize("size", [64, 32])
def test_keys_dtypes_and_shapes(size):
    env = CrafterEnv(size=size, length=20, seed=0)
    reset = env.reset()
    nxt = step(env, NOOP)
    for td in (reset, nxt):
        assert td["pixels"].dtype == torch.uint8 and td["pixels"].shape == (size, size, 3)
        assert td["achievements"].dtype == torch.bool
        assert td["achievements"].shape == (len(ACHIEVEMENTS),)
        assert td["inventory"].dtype == torch.int64 and td["inventory"].shape == (len(INVENTORY),)
        assert td["state"].dtype == torch.float32 and td["state"].shape == (len(STATE_FIELDS),)
        assert td["pixels"].float().std() > 0  # a real image, not a blank buffer
    assert not reset["achievements"].any()
    assert nxt["reward"].shape == (1,) and nxt["reward"].dtype == torch.float32
    assert env.action_spec.shape == (17,)


def test_state_and_inventory_match_the_player():
    env = CrafterEnv(size=32, seed=3)
    env.reset()
    td = step(env, ACTIONS.index("move_left"))
    player = env.crafter_envs[0]._player
    state = dict(zip(STATE_FIELDS, td["state"].tolist()))
    assert (state["pos_x"], state["pos_y"]) == tuple(player.pos.tolist())
    assert (state["facing_x"], state["facing_y"]) == (-1, 0)
    assert td["inventory"].tolist() == [player.inventory[name] for name in INVENTORY]
    assert state["health"] == player.health
    assert state["daylight"] == pytest.approx(env.crafter_envs[0]._world.daylight)


def test_same_seed_same_frames_other_seed_differs():
    actions = torch.randint(len(ACTIONS), (50,), generator=torch.Generator().manual_seed(0))
    actions = actions.tolist()
    first, again, other = frames(7, actions), frames(7, actions), frames(8, actions)
    assert torch.equal(first, again)
    assert not torch.equal(first, other)


def test_set_seed_restarts_the_episode_sequence():
    env = CrafterEnv(size=32, seed=5)
    first = env.reset()["pixels"]
    second = env.reset()["pixels"]  # next episode: another world
    assert not torch.equal(first, second)
    env.set_seed(5)
    assert torch.equal(env.reset()["pixels"], first)


def test_truncated_at_length():
    env = CrafterEnv(size=32, length=5, seed=0)
    env.reset()
    for _ in range(4):
        td = step(env, NOOP)
        assert not td["done"].any() and not td["truncated"].any()
    td = step(env, NOOP)
    assert td["truncated"].all() and td["done"].all() and not td["terminated"].any()


def test_terminated_on_death():
    env = CrafterEnv(size=32, length=100, seed=0)
    env.reset()
    env.crafter_envs[0]._player.health = 0
    td = step(env, NOOP)
    assert td["terminated"].all() and td["done"].all() and not td["truncated"].any()
    assert td["reward"].item() == pytest.approx(-0.9)  # health 9 -> 0, over 10


def test_collect_wood_unlocks_the_achievement():
    env = CrafterEnv(size=32, seed=0)
    env.reset()
    world, player = env.crafter_envs[0]._world, env.crafter_envs[0]._player
    target = player.pos + np.array(player.facing)
    assert world[target][1] is None  # no creature in the way
    world[target] = "tree"
    td = step(env, DO)
    unlocked = dict(zip(ACHIEVEMENTS, td["achievements"].tolist()))
    assert unlocked.pop("collect_wood") and not any(unlocked.values())
    assert td["reward"].item() == pytest.approx(1.0)
    assert td["inventory"][INVENTORY.index("wood")] == 1
    world[target] = "tree"
    again = step(env, DO)  # a second wood is no new achievement
    assert not again["achievements"].any() and again["reward"].item() == pytest.approx(0.0)
    assert not env.reset()["achievements"].any()


def test_reset_builds_crafters_world():
    for seed in range(3):
        ref, env = ReferenceCrafter(seed=seed), CrafterEnv(seed=seed)
        obs = ref.reset()
        assert np.array_equal(env.reset()["pixels"].numpy(), obs)
        a, b = ref._world, env.crafter_envs[0]._world
        assert np.array_equal(a._mat_map, b._mat_map)
        assert [(type(o), o.pos.tolist()) for o in a.objects] == [
            (type(o), o.pos.tolist()) for o in b.objects
        ]
        sa, sb = a.random.get_state(), b.random.get_state()
        assert np.array_equal(sa[1], sb[1]) and sa[2] == sb[2]


def test_step_matches_crafter_env_step():
    seed, steps = 1, 300
    ref, env = ReferenceCrafter(seed=seed, length=10000), CrafterEnv(seed=seed, length=10000)
    ours = env.crafter_envs[0]

    def reset():
        obs, td = ref.reset(), env.reset()
        assert np.array_equal(td["pixels"].numpy(), obs)
        ref._step = ours._step = 180  # start near dusk, so that night frames are compared too
        return set()

    seen = reset()
    rng = np.random.default_rng(seed)
    nights = sleeps = episodes = 0
    for _ in range(steps):
        action = int(rng.integers(len(ACTIONS)))
        obs, reward, done, info = ref.step(action)
        td = step(env, action)
        assert np.array_equal(td["pixels"].numpy(), obs)
        assert td["reward"].item() == np.float32(reward)
        assert td["done"].item() == done
        assert td["terminated"].item() == (info["discount"] == 0)
        new = {name for name, count in info["achievements"].items() if count > 0} - seen
        seen |= new
        assert {n for n, on in zip(ACHIEVEMENTS, td["achievements"].tolist()) if on} == new
        assert td["inventory"].tolist() == list(info["inventory"].values())
        nights += ref._world.daylight < 0.5
        sleeps += ref._player.sleeping
        if done:
            episodes += 1
            seen = reset()
    assert nights > 0 and sleeps > 0 and episodes > 0  # the test went through all of these


def test_batched_partial_reset():
    env = CrafterEnv(size=32, length=100, seed=0, num_envs=2)
    env.reset()
    td = step(env, ACTIONS.index("move_right"))
    worlds = env.crafter_envs
    before = td["pixels"].clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    out = env.reset(td)
    assert worlds[0]._step == 0 and worlds[0]._episode == 2
    assert worlds[1]._step == 1 and worlds[1]._episode == 1
    assert torch.equal(out["pixels"][1], before[1])
    assert not torch.equal(out["pixels"][0], before[0])
    assert not out["achievements"].any() and not out["done"].any()


def test_batched_worlds_have_their_own_seeds():
    env = CrafterEnv(size=32, seed=0, num_envs=2)
    pixels = env.reset()["pixels"]
    assert not torch.equal(pixels[0], pixels[1])
    assert torch.equal(pixels[1], CrafterEnv(size=32, seed=1).reset()["pixels"])


def test_collector_resets_finished_worlds():
    env = CrafterEnv(size=32, length=7, seed=0, num_envs=2)
    collector = Collector(
        env, RandomPolicy(env.full_action_spec), frames_per_batch=20, total_frames=40
    )
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].shape == (2, 10)
    truncated = torch.cat([b["next", "truncated"] for b in batches], 1).squeeze(-1)
    assert truncated[:, 6].all() and truncated[:, 13].all() and truncated.sum() == 4
    assert batches[0]["next", "pixels"].dtype == torch.uint8


def test_a_task_reward_pays_every_repetition_and_nothing_else():
    env = CrafterEnv(size=32, seed=0, reward="collect_wood")
    env.reset()
    world, player = env.crafter_envs[0]._world, env.crafter_envs[0]._player
    target = player.pos + np.array(player.facing)
    player.health -= 1  # crafter's reward would charge the health lost (-0.1): the task's not
    for _ in range(2):  # crafter's reward pays the first wood only, the task's each one
        world[target] = "tree"
        assert step(env, DO)["reward"].item() == pytest.approx(1.0)
    assert step(env, NOOP)["reward"].item() == 0.0  # the tree is gone: nothing to collect
    # the reward changes nothing else: frames and achievements are crafter's
    actions = torch.randint(len(ACTIONS), (60,), generator=torch.Generator().manual_seed(0))
    rollouts = []
    for reward in ("crafter", "collect_wood"):
        env = CrafterEnv(size=32, seed=3, reward=reward)
        env.reset()
        rollouts.append([step(env, a) for a in actions.tolist()])
    wood, held = INVENTORY.index("wood"), 0
    for ours, theirs in zip(*rollouts):
        assert torch.equal(ours["pixels"], theirs["pixels"])
        assert torch.equal(ours["achievements"], theirs["achievements"])
        gained = max(theirs["inventory"][wood].item() - held, 0)  # wood arrives only collected
        assert theirs["reward"].item() == gained
        held = theirs["inventory"][wood].item()


def test_make_env_and_bad_arguments():
    assert {"size", "length", "seed", "num_envs", "device"} <= set(env_kwargs("crafter"))
    env = make_env("crafter", size=32, length=10, seed=0, num_envs=2)
    assert isinstance(env, CrafterEnv) and env.batch_size == (2,)
    with pytest.raises(ValueError, match="18 pixels"):
        CrafterEnv(size=16)
    with pytest.raises(ValueError, match="num_envs"):
        CrafterEnv(num_envs=0)
    with pytest.raises(TypeError):
        CrafterEnv(32)  # keyword-only, as the registry expects
    with pytest.raises(ValueError, match="'wood'.*collect_wood"):
        CrafterEnv(reward="wood")
