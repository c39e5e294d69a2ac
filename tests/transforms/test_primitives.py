"""Contract tests of RepeatUntilStateChange and MergeStates."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from reverie.transforms.primitives import MergeStates, PreviousAction, RepeatUntilStateChange
from tests.transforms._corridor import Bins, Corridor

RIGHT, LEFT, STAY = (torch.nn.functional.one_hot(torch.tensor(i), 3).bool() for i in range(3))


def _env(max_repeats=50, mission=1.0, **kw):
    env = Corridor(**kw)
    env.set_mission(mission)
    return TransformedEnv(env, Compose(Bins(3), RepeatUntilStateChange(max_repeats=max_repeats)))


def test_specs_pass_on_a_real_env():
    check_env_specs(_env())


def test_an_action_lasts_until_the_discrete_state_changes():
    env = _env()  # starts at 0; bins of 3 cells
    td = env.reset()
    assert td["repeats"].item() == 0
    td["action"] = RIGHT
    out = env.step(td)
    assert out["next", "repeats"].item() == 3 and out["next", "state"].item() == 3.0
    assert out["next", "discrete_state"].item() == 1
    assert out["discrete_state"].item() == 0  # the input is not touched


def test_rewards_are_summed_and_the_action_stops_at_done():
    env = TransformedEnv(Corridor(), Compose(Bins(20), RepeatUntilStateChange(max_repeats=100)))
    env.base_env.set_mission(0.0)  # start at 10, one cell from the goal
    td = env.reset()
    td["action"] = RIGHT
    out = env.step(td)
    assert out["next", "repeats"].item() == 1
    assert out["next", "reward"].item() == 3.0 and out["next", "terminated"].item()


def test_the_cap_and_the_time_limit_end_an_action():
    env = _env(max_repeats=4)
    td = env.reset()
    td["action"] = STAY  # the state never changes
    out = env.step(td)
    assert out["next", "repeats"].item() == 4
    env = _env(time_limit=2)
    td = env.reset()
    td["action"] = STAY
    out = env.step(td)
    assert out["next", "repeats"].item() == 2 and out["next", "truncated"].item()


def test_any_keys_are_ored_over_the_repeats():
    env = TransformedEnv(
        Corridor(), Compose(Bins(20), RepeatUntilStateChange(max_repeats=100, any_keys=["scored"]))
    )
    env.base_env.set_mission(0.0)
    td = env.reset()
    td["action"] = RIGHT
    assert env.step(td)["next", "scored"].item()


def test_rollout_in_compose_and_merge_states_in_a_replay_buffer():
    mapping = torch.tensor([0, 0, 1, 1])  # pairs of bins become one state
    env = TransformedEnv(
        Corridor(), Compose(Bins(3), MergeStates(mapping), RepeatUntilStateChange())
    )
    check_env_specs(env)
    td = env.reset()
    td["action"] = RIGHT
    out = env.step(td)
    assert out["next", "repeats"].item() == 6 and out["next", "discrete_state"].item() == 1
    ro = env.rollout(5, lambda td: td.set("action", RIGHT))
    assert ro["next", "repeats"].sum() >= 10
    rb = ReplayBuffer(
        storage=LazyTensorStorage(4),
        sampler=SamplerWithoutReplacement(),
        transform=MergeStates(torch.tensor([2, 1, 0])),
    )
    rb.extend(TensorDict({"discrete_state": torch.tensor([[0], [0], [2]])}, [3]))
    assert sorted(rb.sample(3)["discrete_state"].flatten().tolist()) == [0, 2, 2]


def test_outside_an_env_it_refuses():
    with pytest.raises(RuntimeError, match="TransformedEnv"):
        RepeatUntilStateChange()(TensorDict({"discrete_state": torch.zeros(1)}, []))
    with pytest.raises(ValueError, match="max_repeats"):
        RepeatUntilStateChange(max_repeats=0)


def test_on_the_soccer_env_an_action_ends_where_the_state_changes():
    from reverie.envs.soccer import SoccerShootEnv
    from reverie.transforms.vision import DiscretizeState

    env = TransformedEnv(
        SoccerShootEnv(render=False, mission=1.0, time_limit=200, seed=0),
        Compose(DiscretizeState(), RepeatUntilStateChange(max_repeats=8, any_keys=["collision"])),
    )
    check_env_specs(env)
    torch.manual_seed(0)
    ro = env.rollout(12, break_when_any_done=True)
    repeats = ro["next", "repeats"].flatten()
    changed = ro["next", "discrete_state"] != ro["discrete_state"]
    ended = ro["next", "done"].flatten()
    # every action stops on a change of state, on done, or at the cap
    assert (changed | ended | (repeats == 8)).all()
    # the state-action deviation: some actions take several primitives to leave their state
    assert repeats.min() >= 1 and repeats.max() > 1


def test_a_ball_chaser_on_the_discrete_states_scores_and_is_paid_once():
    # the task through the tabular learner's own stack is learnable and correctly signalled:
    # turning towards the ball and pushing it, read off the discrete state only, scores from
    # near-easy starts, and the goal pays 3 exactly once, on the action that ends the trial
    from omegaconf import OmegaConf

    from reverie.algos.tabular import BALL_GOAL, make_soccer_env
    from reverie.pipeline.config import SoccerEnvConfig
    from reverie.transforms.vision import DiscretizeState

    cfg = OmegaConf.structured(SoccerEnvConfig(render=False, mission=0.2))
    env = make_soccer_env(cfg, (BALL_GOAL,), seed=0, max_repeats=30)
    states = DiscretizeState()
    turn = {"left": 6, "right": 2, "centre": 0}  # back-forward, forward-back, forward-forward

    def chase(td):
        ball = states.decode(int(td["discrete_state"]))["ball"]
        side = ball[1] if ball[0] == "lost" else ball[0]
        return td.set("action", env.action_spec.encode(torch.tensor(turn[side])))

    goals = 0
    for _ in range(4):
        ro = env.rollout(60, chase, break_when_any_done=True)
        reward, scored = ro["next", "reward"].flatten(), ro["next", "scored"].flatten()
        assert set(reward.tolist()) <= {0.0, 3.0} and reward.sum() in (0.0, 3.0)
        assert torch.equal(reward > 0, scored)
        if scored.any():
            assert scored[-1] and ro["next", "terminated"][-1].all()
            goals += 1
    assert goals >= 3


@pytest.mark.parametrize("keeper", [False, True])
def test_the_repeats_match_primitives_stepped_one_by_one(keeper):
    # the numpy inner loop must be the same as stepping the env primitive by primitive through
    # the state transforms: the same repeat counts, summed rewards, ORed flags and final states
    from torchrl.envs.utils import step_mdp

    from reverie.envs.soccer import SoccerShootEnv
    from reverie.transforms.vision import DiscretizeState

    def soccer():
        return SoccerShootEnv(
            render=False, mission=0.3, time_limit=120, seed=3, keeper=keeper, keeper_speed=0.5
        )

    def states():
        out = [DiscretizeState()]
        if keeper:  # a merged ball-goal state and a keeper state, both watched
            out += [
                MergeStates(torch.arange(319) // 2),
                DiscretizeState(objects=("keeper",), out_keys=["keeper_state"]),
            ]
        return out

    cap, watched = 6, ["discrete_state", "keeper_state"] if keeper else ["discrete_state"]
    flags = ["scored", "collision"]
    env = TransformedEnv(
        soccer(),
        Compose(
            *states(), RepeatUntilStateChange(in_keys=watched, max_repeats=cap, any_keys=flags)
        ),
    )
    assert env.transform[-1]._array_path(env.transform[-1].parent) is not None  # numpy path
    ref = TransformedEnv(soccer(), Compose(*states()))
    actions = torch.randint(0, 9, (200,), generator=torch.Generator().manual_seed(0))
    td, td_ref, counts = env.reset(), ref.reset(), []
    for a in actions.tolist():
        action = env.action_spec.encode(torch.tensor(a))
        out = env.step(td.set("action", action))["next"]
        start, n, reward = [td_ref[k].clone() for k in watched], 0, 0.0
        seen = dict.fromkeys(flags, False)
        while True:
            stepped = ref.step(td_ref.set("action", action))
            nxt, td_ref = stepped["next"], step_mdp(stepped)
            n, reward = n + 1, reward + float(nxt["reward"])
            seen = {k: v or bool(nxt[k]) for k, v in seen.items()}
            changed = any(bool(nxt[k] != v) for k, v in zip(watched, start))
            if n == cap or bool(nxt["done"]) or changed:
                break
        counts.append(n)
        assert int(out["repeats"]) == n and float(out["reward"]) == reward
        assert {k: bool(out[k]) for k in flags} == seen
        keys = [*watched, "discrete_state_last_x", "blobs", "state", "done", "truncated"]
        for key in keys:
            assert torch.equal(out[key], nxt[key]), key
        if bool(out["done"]):
            td, td_ref = env.reset(), ref.reset()
        else:
            td = step_mdp(td.set("next", out))
    # the comparison covered actions of one primitive, of several and at the cap
    assert min(counts) == 1 and cap in counts and any(1 < c < cap for c in counts)


def _soccer(*extra):
    from reverie.envs.soccer import SoccerShootEnv
    from reverie.transforms.vision import DiscretizeState

    env = SoccerShootEnv(render=False, mission=0.5, time_limit=120, seed=3)
    return TransformedEnv(env, Compose(DiscretizeState(), RepeatUntilStateChange(), *extra))


def test_previous_action_folds_the_last_action_into_the_soccer_state():
    check_env_specs(_soccer(PreviousAction(9)))
    plain, folded = _soccer(), _soccer(PreviousAction(9))
    assert folded.observation_spec["discrete_state"].space.n == 319 * 10
    actions = torch.randint(0, 9, (25,), generator=torch.Generator().manual_seed(1))
    a, b = plain.reset(), folded.reset()
    assert int(b["discrete_state"]) == 10 * int(a["discrete_state"])  # kind 0: no action yet
    for i in actions.tolist():
        a["action"] = b["action"] = torch.nn.functional.one_hot(torch.tensor(i), 9).bool()
        out_a, a = plain.step_and_maybe_reset(a)
        out_b, b = folded.step_and_maybe_reset(b)
        # the same play (the repeats end where the plain state changes), and the memory
        assert int(out_b["next", "repeats"]) == int(out_a["next", "repeats"])
        state_a = int(out_a["next", "discrete_state"])
        assert int(out_b["next", "discrete_state"]) == 10 * state_a + i + 1
        assert int(b["discrete_state"]) % 10 == (0 if out_a["next", "done"] else i + 1)


def test_previous_action_sizes_a_tabular_learners_table():
    from reverie.algos.tabular import BALL_GOAL, state_sizes

    node = {"_target_": "reverie.transforms.PreviousAction", "num_actions": 9}
    assert state_sizes((BALL_GOAL,), extra=[node]) == [3190]  # algo.state_transforms=[node]


def test_previous_action_groups_and_bad_input():
    turn = PreviousAction(3, groups=[0, 1, 1])  # straight; the two turns alike
    assert turn.kinds == 3
    assert turn._kind_of(torch.tensor([[False, False, True]])).tolist() == [2]
    assert turn._kind_of(torch.tensor(0)).tolist() == 1
    with pytest.raises(ValueError, match="groups must give each of the 3 actions"):
        PreviousAction(3, groups=[0, 1])
    with pytest.raises(ValueError, match="num_actions must be >= 1, got 0"):
        PreviousAction(0)
    with pytest.raises(RuntimeError, match="appended to a TransformedEnv"):
        turn(TensorDict({"discrete_state": torch.tensor(1)}, []))
