from __future__ import annotations

import numpy as np
import pytest
import torch

from reverie.envs.crafter import ACTIONS, STATE_FIELDS, CrafterEnv
from reverie.envs.crafter_experts import (
    LOOP_MOVES,
    CircleExpert,
    SurvivalExpert,
    WoodExpert,
    count_loops,
)
from reverie.envs.metrics import ACHIEVEMENTS

POS = [STATE_FIELDS.index("pos_x"), STATE_FIELDS.index("pos_y")]
MOVES = {"move_left": (-1, 0), "move_right": (1, 0), "move_up": (0, -1), "move_down": (0, 1)}


def _walk(names, start=(10, 10)):
    pos = [np.array(start)]
    for n in names:
        pos.append(pos[-1] + MOVES[n])
    return np.stack(pos)


def test_count_loops_on_hand_made_paths():
    assert count_loops(_walk(LOOP_MOVES)) == 1
    assert count_loops(_walk(LOOP_MOVES * 3)) == 3
    ccw = ("move_down",) * 2 + ("move_right",) * 2 + ("move_up",) * 2 + ("move_left",) * 2
    assert count_loops(_walk(ccw)) == 1
    assert count_loops(_walk(("move_right",) * 16)) == 0
    assert count_loops(_walk(LOOP_MOVES[:7])) == 0
    # standing still between moves does not break a loop
    path = _walk(LOOP_MOVES)
    assert count_loops(np.repeat(path, 2, axis=0)) == 1
    # a 2x2 square is not a 3x3 loop
    small = ("move_right", "move_down", "move_left", "move_up") * 2
    assert count_loops(_walk(small)) == 0


@pytest.mark.parametrize("seed", [0, 1])
def test_wood_expert_collects_wood(seed):
    env = CrafterEnv(size=32, length=400, seed=seed)
    expert = WoodExpert(env, seed=seed)
    ro = env.rollout(400, expert, break_when_any_done=True)
    wood = ACHIEVEMENTS.index("collect_wood")
    assert ro["next", "achievements"][:, wood].any()


def test_circle_expert_walks_loops():
    env = CrafterEnv(size=32, length=300, seed=0)
    ro = env.rollout(200, CircleExpert(env, seed=0), break_when_any_done=True)
    positions = torch.cat([ro[:1]["state"], ro["next", "state"]])[:, POS]
    assert count_loops(positions) >= 5
    assert ro["action"].shape[-1] == len(ACTIONS)


@pytest.mark.parametrize("seed", [0, 4])
def test_survival_expert_climbs_the_tech_tree(seed):
    env = CrafterEnv(size=32, length=600, seed=seed)
    ro = env.rollout(600, SurvivalExpert(env, seed=seed), break_when_any_done=True)
    unlocked = {a for a, u in zip(ACHIEVEMENTS, ro["next", "achievements"].any(0)) if u}
    chain = {"collect_wood", "place_table", "make_wood_pickaxe", "make_wood_sword"}
    assert chain <= unlocked
    assert "collect_stone" in unlocked and "collect_drink" in unlocked
    assert len(unlocked) >= 7


def test_experts_refuse_batched_envs():
    with pytest.raises(ValueError, match="unbatched"):
        WoodExpert(CrafterEnv(size=32, length=10, seed=0, num_envs=2))
