"""Dreamer's reward head, critic and actor learn a known reward on real Crafter frames.

Random-policy Crafter frames are rewarded 1 when the next frame shows the player asleep (the
view goes dark; the "sleep" action starts it). 300 of the training loop's own updates at the
``cpu`` size must make the reward head depend on the state; 200 more behaviour updates on that
world model must make the critic follow the returns' dependence on the state, and the actor
prefer "sleep" without collapsing. Before the fixes (``benchmarks/dreamer_heads.py``), the
reward head and the critic predicted the replay's mean everywhere after this many updates.
"""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import RandomPolicy

from reverie.algos.dreamer import STORED, build_dreamer, dreamer_update
from reverie.data.sequences import SequenceSampler
from reverie.envs.crafter import ACTIONS, STATE_FIELDS, CrafterEnv
from reverie.losses.dreamer import lambda_returns
from reverie.pipeline.config import DreamerConfig

pytestmark = pytest.mark.slow

FRAMES, SIZE, BATCH, LENGTH, UPDATES, BEHAVIOUR_UPDATES = 3000, 32, 4, 32, 300, 200


def _rows(seed):
    env = CrafterEnv(size=SIZE, length=500, seed=seed)
    data = env.rollout(FRAMES, RandomPolicy(env.action_spec), break_when_any_done=False)
    env.close()
    asleep = data["next", "state"][:, STATE_FIELDS.index("sleeping")] > 0.5
    is_init = torch.zeros(FRAMES, 1, dtype=torch.bool)
    is_init[0] = True
    is_init[1:] = data["next", "done"][:-1].reshape(-1, 1)
    data.set("is_init", is_init)
    data.set(("next", "reward"), asleep.float().reshape(-1, 1))
    return data.select(*STORED)


@pytest.fixture(scope="module")
def trained():
    """Probes before training, after 300 updates, and after 200 more behaviour updates."""
    torch.manual_seed(0)
    torch.set_num_threads(1)
    train, test = _rows(seed=0), _rows(seed=1)
    assert 0.05 < train["next", "reward"].mean() < 0.5  # both kinds of rows are common
    algo = OmegaConf.structured(DreamerConfig)
    algo.size, algo.reward, algo.imagine_starts = "cpu", "env", 64
    # a short effective horizon: values converge within the test, so what is left to learn
    # is their dependence on the state
    algo.gamma = 0.9
    parts = build_dreamer(algo, CrafterEnv(size=SIZE).action_spec, image_size=SIZE)
    rb = ReplayBuffer(storage=LazyTensorStorage(FRAMES), sampler=SequenceSampler(LENGTH))
    rb.extend(train)
    sleep = ACTIONS.index("sleep")
    probes = [_probe(parts, test, sleep)]
    for _ in range(UPDATES):
        dreamer_update(parts, algo, rb.sample(BATCH * LENGTH).reshape(BATCH, LENGTH))
    probes.append(_probe(parts, test, sleep))
    # the actor and critic learn on the trained world model, which stays as it is
    wm, behaviour, optim = parts.world_model, parts.behaviour, parts.optims["behaviour"]
    for _ in range(BEHAVIOUR_UPDATES):
        chunk = rb.sample(BATCH * LENGTH).reshape(BATCH, LENGTH).clone()
        chunk.set("action", chunk["action"].float())
        with torch.no_grad():
            states = wm(chunk)["next"].select("deter", "stoch").reshape(-1)
        starts = states[torch.randperm(states.shape[0])[: algo.imagine_starts]]
        out = behaviour(parts.reward_fn(behaviour.imagine(starts)))
        optim.zero_grad()
        (out["loss_actor"] + out["loss_value"]).backward()
        optim.step()
        behaviour.update_slow_critic()
    probes.append(_probe(parts, test, sleep))
    return probes


@torch.no_grad()
def _probe(parts, rows, action):
    wm, behaviour = parts.world_model, parts.behaviour
    test = rows[: rows.shape[0] // LENGTH * LENGTH].reshape(-1, LENGTH).clone()
    asleep = test["next", "reward"].reshape(-1) > 0.5
    test.set("action", test["action"].float())
    nxt = wm(test)["next"]
    states = nxt.select("deter", "stoch").reshape(-1)
    value = wm.two_hot(behaviour.critic(states.clone())["value_logits"]).reshape(-1)
    imagined = parts.reward_fn(behaviour.imagine(states))
    ivalue = wm.two_hot(behaviour.critic(imagined.select("deter", "stoch"))["value_logits"])
    discount = behaviour.gamma * imagined["continue"][:, 1:]
    ret = lambda_returns(imagined["reward"][:, 1:], ivalue, discount, behaviour.lmbda)[:, 0, 0]
    dist = parts.actor.get_dist(states.clone())
    pred = nxt["reward"].reshape(-1)
    return {
        "reward_gap": (pred[asleep].mean() - pred[~asleep].mean()).item(),
        "value_gap": (value[asleep].mean() - value[~asleep].mean()).item(),
        "return_gap": (ret[asleep].mean() - ret[~asleep].mean()).item(),
        "action_probability": dist.probs[:, action].mean().item(),
        "entropy": dist.entropy().mean().item(),
    }


def test_the_reward_head_separates_rewarding_rows(trained):
    before, after, _ = trained
    assert abs(before["reward_gap"]) < 0.05
    # the true gap is 1: the head must find at least half of it
    assert after["reward_gap"] >= 0.5, after


def test_the_critic_follows_the_returns_state_dependence(trained):
    *_, final = trained
    # asleep states earn more in imagination, by a margin the critic has to track
    assert final["return_gap"] > 0.3, final
    assert final["value_gap"] >= 0.5 * final["return_gap"], final


def test_the_actor_prefers_the_rewarded_action_without_collapsing(trained):
    before, _, final = trained
    assert abs(before["action_probability"] - 1 / 17) < 0.01  # near uniform at first
    assert final["action_probability"] > 1.5 * before["action_probability"], final
    assert final["entropy"] > 1.0, final  # ln 17 = 2.83; a collapsed policy falls towards 0
