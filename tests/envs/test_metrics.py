from __future__ import annotations

import math

import crafter
import pytest
import torch

from reverie.envs.metrics import ACHIEVEMENTS, achievement_table, crafter_score

N = len(ACHIEVEMENTS)


def test_achievements_follow_crafters_order():
    assert ACHIEVEMENTS == tuple(crafter.constants.achievements)
    assert N == 22


def test_score_bounds():
    assert crafter_score([0.0] * N) == 0.0
    assert crafter_score([1.0] * N) == pytest.approx(100.0)
    assert crafter_score(torch.ones(N)) == pytest.approx(100.0)


def test_score_mixed_case_by_hand():
    # half the achievements always, half never: exp((11 ln 1 + 11 ln 101) / 22) - 1
    rates = [1.0] * 11 + [0.0] * 11
    assert crafter_score(rates) == pytest.approx(math.sqrt(101) - 1)
    # one achievement at 50%: exp(ln(51) / 22) - 1
    assert crafter_score({"collect_wood": 0.5}) == pytest.approx(51 ** (1 / 22) - 1)


def test_score_mapping_matches_sequence():
    rates = torch.linspace(0, 1, N)
    by_name = dict(zip(ACHIEVEMENTS, rates.tolist()))
    assert crafter_score(by_name) == pytest.approx(crafter_score(rates))


def test_score_is_geometric_not_arithmetic():
    # the same mean success rate scores lower when concentrated on few achievements
    spread = crafter_score([0.5] * N)
    concentrated = crafter_score([1.0] * 11 + [0.0] * 11)
    assert spread == pytest.approx(50.0) and concentrated < spread


def test_score_errors():
    with pytest.raises(ValueError, match="Expected 22 success rates, got 3"):
        crafter_score([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"fractions in \[0, 1\]"):
        crafter_score([50.0] + [0.0] * (N - 1))  # percent instead of a fraction
    with pytest.raises(ValueError, match=r"fractions in \[0, 1\]"):
        crafter_score([float("nan")] * N)
    with pytest.raises(ValueError, match="Unknown achievements.*collect_gold"):
        crafter_score({"collect_gold": 1.0})


def test_table_from_per_step_unlocks():
    wood, table = ACHIEVEMENTS.index("collect_wood"), ACHIEVEMENTS.index("place_table")
    first = torch.zeros(5, N, dtype=torch.bool)
    first[2, wood] = first[4, table] = True
    second = torch.zeros(3, N, dtype=torch.bool)
    second[0, wood] = True
    rates = achievement_table([first, second])
    assert list(rates) == list(ACHIEVEMENTS)
    assert rates["collect_wood"] == 1.0 and rates["place_table"] == 0.5
    assert sum(rates.values()) == 1.5


def test_table_from_per_episode_flags_and_mixed_inputs():
    wood = ACHIEVEMENTS.index("collect_wood")
    flags = torch.zeros(4, N, dtype=torch.bool)
    flags[0, wood] = True
    rates = achievement_table(flags)  # iterating a tensor gives one bool[22] per episode
    assert rates["collect_wood"] == 0.25 and rates["eat_cow"] == 0.0
    steps = torch.zeros(7, N, dtype=torch.bool)
    steps[6, wood] = True
    assert achievement_table([flags[0], steps])["collect_wood"] == 1.0
    assert crafter_score(achievement_table([flags[0]])) == pytest.approx(101 ** (1 / 22) - 1)


def test_table_errors():
    with pytest.raises(ValueError, match="at least one episode"):
        achievement_table([])
    with pytest.raises(ValueError, match="must end in 22"):
        achievement_table([torch.zeros(5, 21, dtype=torch.bool)])
    with pytest.raises(ValueError, match="must end in 22"):
        achievement_table([torch.tensor(True)])
