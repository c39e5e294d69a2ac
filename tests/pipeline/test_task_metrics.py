from __future__ import annotations

import pytest
from torchrl.envs.utils import RandomPolicy

from reverie.envs.crafter import CrafterEnv
from reverie.envs.crafter_experts import CircleExpert, WoodExpert
from reverie.pipeline.evaluate import crafter_task_metrics


def _episodes(policy_cls, n=2, steps=120):
    out = []
    for seed in range(n):
        env = CrafterEnv(size=32, length=steps, seed=seed)
        policy = policy_cls(env) if policy_cls is not None else RandomPolicy(env.action_spec)
        out.append(env.rollout(steps, policy, break_when_any_done=True))
    return out


def test_wood_metrics_separate_the_expert_from_random():
    expert = crafter_task_metrics("wood", _episodes(lambda env: WoodExpert(env, seed=0)))
    assert expert["eval/collect_wood_rate"] == 1.0
    assert expert["eval/wood_per_episode"] >= 5  # the expert keeps chopping (inventory caps at 9)
    assert expert["eval/success/collect_wood"] == 1.0 and expert["eval/crafter_score"] > 0
    random = crafter_task_metrics("wood", _episodes(None))
    assert random["eval/wood_per_episode"] < expert["eval/wood_per_episode"]


def test_circle_metrics_count_loops():
    expert = crafter_task_metrics("circle", _episodes(lambda env: CircleExpert(env, seed=0)))
    assert expert["eval/loops_per_episode"] >= 5
    random = crafter_task_metrics("circle", _episodes(None))
    assert random["eval/loops_per_episode"] < 1


def test_bad_task_and_empty_input():
    with pytest.raises(ValueError, match="allowed"):
        crafter_task_metrics("farming", [])
    with pytest.raises(ValueError, match="at least one"):
        crafter_task_metrics("wood", [])
