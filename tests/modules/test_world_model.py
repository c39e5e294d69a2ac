"""The world model, its policy and the sequence sampler, at tiny sizes on real Crafter frames."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import InitTracker, TransformedEnv

from reverie.data.sequences import SequenceSampler
from reverie.envs.crafter import CrafterEnv
from reverie.losses.dreamer import make_world_model_loss
from reverie.modules.world_model import (
    RecurrentWorldModelPolicy,
    RunningStandardize,
    WorldModel,
    WorldModelPolicy,
    make_dreamer_actor,
    world_model_size,
)


def _crafter_batch(batch=2, steps=8, size=32, seed=0):
    env = TransformedEnv(CrafterEnv(size=size, length=200, seed=seed), InitTracker())
    ro = env.rollout(batch * steps, break_when_any_done=False)
    env.close()
    td = ro.select("action", "is_init", ("next", "pixels"), ("next", "reward"))
    td.set(("next", "terminated"), ro["next", "terminated"])
    td.set(("next", "done"), ro["next", "done"])
    return td.reshape(batch, steps)


def test_world_model_writes_what_dreamer_v3_model_loss_reads():
    torch.manual_seed(0)
    wm = WorldModel(num_actions=17, size="tiny", image_size=32)
    td = _crafter_batch()
    out = wm(td.clone())
    nxt = out["next"]
    assert nxt["deter"].shape == (2, 8, 64)
    assert nxt["stoch"].shape == (2, 8, 64)
    assert nxt["prior_logits"].shape == (2, 8, 8, 8)
    assert nxt["reco_pixels"].shape == (2, 8, 32, 32, 3)
    assert nxt["reward_logits"].shape == (2, 8, 255)
    # each categorical of z is one-hot
    assert torch.allclose(nxt["stoch"].reshape(2, 8, 8, 8).sum(-1), torch.ones(2, 8, 8))
    losses, _ = make_world_model_loss(wm)(td)
    expected = {"reco", "reward", "dynamic", "representation", "continue"}
    assert {k[len("loss_model_") :] for k in losses.keys()} == expected
    sum(v for v in losses.values()).sum().backward()
    for part in (wm.encoder, wm.rssm, wm.decoder, wm.reward_head, wm.continue_head):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())


def test_without_reward_the_reward_head_gets_no_gradient():
    wm = WorldModel(num_actions=17, size="tiny", image_size=32)
    losses, _ = make_world_model_loss(wm, reward=False)(_crafter_batch())
    assert losses["loss_model_reward"].item() == 0.0
    sum(v for v in losses.values()).sum().backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in wm.reward_head.parameters())


def test_is_init_restarts_the_state_whatever_came_before():
    torch.manual_seed(0)
    wm = WorldModel(num_actions=17, size="tiny", image_size=32)
    td = _crafter_batch(batch=1, steps=6)
    td["is_init"][:] = False
    td["is_init"][0, 3] = True
    other = td.clone()
    other["next", "pixels"][0, :3] = 255 - other["next", "pixels"][0, :3]
    with torch.no_grad():
        a = wm(td.clone())["next", "deter"][0, 3]
        b = wm(other)["next", "deter"][0, 3]
    assert torch.allclose(a, b)
    # without the flag the history matters
    td["is_init"][0, 3] = False
    other["is_init"][0, 3] = False
    with torch.no_grad():
        c = wm(td)["next", "deter"][0, 3]
        d = wm(other)["next", "deter"][0, 3]
    assert not torch.allclose(c, d)


def test_unknown_size_names_the_allowed_ones():
    with pytest.raises(ValueError, match="huge.*tiny, cpu, small, medium"):
        world_model_size("huge")


def test_policy_acts_in_crafter_and_restarts_on_new_episodes():
    torch.manual_seed(0)
    env = TransformedEnv(CrafterEnv(size=32, length=5, seed=1), InitTracker())
    wm = WorldModel(num_actions=17, size="tiny", image_size=32)
    policy = WorldModelPolicy(wm, make_dreamer_actor(env.action_spec, wm.size))
    ro = env.rollout(8, policy, break_when_any_done=False)
    assert ro["action"].shape == (8, 17)
    assert torch.all(ro["action"].float().sum(-1) == 1)
    h0 = torch.tanh(wm.rssm.initial_deter)
    starts = ro["is_init"].reshape(-1)
    assert starts.sum() >= 2  # the 5-step time limit restarts the episode
    for t in torch.nonzero(starts).reshape(-1):
        assert torch.allclose(ro["deter"][t], h0)
    assert not torch.allclose(ro["deter"][1], h0)
    env.close()


def test_the_state_in_the_tensordict_gives_the_module_state_s_actions():
    from torchrl.envs import Compose

    torch.manual_seed(0)
    wm = WorldModel(num_actions=17, size="tiny", image_size=32)
    actor = make_dreamer_actor(CrafterEnv(size=32).action_spec, wm.size)
    with torch.no_grad():  # a policy far from uniform, so that a wrong state shows in its actions
        for p in [*wm.parameters(), *actor.parameters()]:
            p.add_(0.3 * torch.randn_like(p))
    recurrent = RecurrentWorldModelPolicy(wm, actor)
    rollouts = []
    for policy, transforms in [
        (WorldModelPolicy(wm, actor), InitTracker()),
        (recurrent, Compose(InitTracker(), recurrent.make_tensordict_primer())),
    ]:
        env = TransformedEnv(CrafterEnv(size=32, length=80, seed=3), transforms)
        torch.manual_seed(1)
        rollouts.append(env.rollout(200, policy, break_when_any_done=False))
        env.close()
    module, tensordict = rollouts
    assert module["is_init"].sum() >= 3  # episodes of 80 steps: the state restarts twice
    assert module["action"].float().argmax(-1).unique().numel() > 3
    assert torch.equal(module["action"], tensordict["action"])
    assert torch.equal(module["deter"], tensordict["deter"])
    # the state travels through the env's step: the next call reads what this one wrote
    carried = ~tensordict["is_init"][1:].reshape(-1)
    assert torch.equal(
        tensordict["rssm_deter"][1:][carried], tensordict["next", "rssm_deter"][:-1][carried]
    )


def test_a_recurrent_policy_without_its_primer_fails_naming_it():
    wm = WorldModel(num_actions=17, size="tiny", image_size=32)
    policy = RecurrentWorldModelPolicy(
        wm, make_dreamer_actor(CrafterEnv(size=32).action_spec, wm.size)
    )
    env = TransformedEnv(CrafterEnv(size=32, seed=0), InitTracker())
    with pytest.raises(KeyError, match=r"make_tensordict_primer\(\)"):
        env.rollout(2, policy)
    env.close()


def test_untrained_actor_is_near_uniform_on_real_model_states():
    # DreamerV3's 0.01 output scale: no action is favoured before anything is learned; with
    # PyTorch's default init the probabilities spread over 0.037-0.089 on these states
    torch.manual_seed(0)
    wm = WorldModel(num_actions=17, size="cpu", image_size=32)
    nxt = wm(_crafter_batch())["next"]
    actor = make_dreamer_actor(CrafterEnv(size=32).action_spec, wm.size)
    probs = actor.get_dist(nxt.select("deter", "stoch").reshape(-1)).probs
    assert probs.shape == (16, 17)
    assert torch.all((probs - 1 / 17).abs() < 0.1 / 17)
    default = make_dreamer_actor(CrafterEnv(size=32).action_spec, wm.size, outscale=1.0)
    spread = default.get_dist(nxt.select("deter", "stoch").reshape(-1)).probs
    assert (spread - 1 / 17).abs().max() > 0.1 / 17


def test_running_standardize_learns_its_estimates_only_while_training():
    norm = RunningStandardize(2, decay=0.5)
    x = torch.tensor([[1.0, 100.0], [3.0, 300.0]])
    out = norm(x)  # the first batch sets the estimates outright
    assert torch.allclose(out, torch.tensor([[-1.0, -1.0], [1.0, 1.0]]), atol=1e-3)
    norm(x + 2.0)  # then an EMA: the mean moves half way
    assert torch.allclose(norm.mean, torch.tensor([3.0, 201.0]))
    frozen = norm.mean.clone()
    with torch.no_grad():  # acting and imagining never move them
        norm(x * 10)
    norm.eval()
    norm(x * 10)
    assert torch.equal(norm.mean, frozen)
    restored = RunningStandardize(2)
    restored.load_state_dict(norm.state_dict())
    restored.eval()
    assert torch.equal(restored(x), norm(x))
    with pytest.raises(ValueError, match="decay must be in"):
        RunningStandardize(2, decay=1.0)


def _rows(n):
    return TensorDict({"i": torch.arange(n)}, batch_size=[n])


def test_sequence_sampler_gives_contiguous_chunks():
    rb = ReplayBuffer(storage=LazyTensorStorage(100), sampler=SequenceSampler(8), batch_size=32)
    rb.extend(_rows(50))
    chunks = rb.sample()["i"].reshape(4, 8)
    assert torch.all(chunks.diff(dim=1) == 1)
    assert chunks.max() < 50
    with pytest.raises(ValueError, match="multiple of the sequence length"):
        rb.sampler.sample(rb.storage, 30)


def test_sequence_sampler_never_crosses_the_write_cursor():
    rb = ReplayBuffer(storage=LazyTensorStorage(20), sampler=SequenceSampler(5), batch_size=5)
    rb.extend(_rows(20))
    rb.extend(TensorDict({"i": torch.arange(100, 107)}, batch_size=[7]))  # cursor at 7
    # in time order the rows are 7..19 then 100..106; a chunk across the cursor has 106 -> 7
    allowed = (
        {(v, v + 1) for v in range(7, 19)} | {(19, 100)} | {(v, v + 1) for v in range(100, 106)}
    )
    seen_wrap = False
    for _ in range(300):
        values = rb.sample()["i"].tolist()
        pairs = set(zip(values[:-1], values[1:]))
        assert pairs <= allowed, values
        seen_wrap |= (19, 100) in pairs
    assert seen_wrap  # chunks do run across the storage's end, where time goes on
    state = rb.sampler.state_dict()
    assert state == {"cursor": 7, "marked": [], "streams": 1}


def test_sequence_sampler_follows_one_env_of_a_time_major_batch():
    # 3 envs stored time-major: row = 3 * t + env, value = 100 * env + t
    t, env = torch.meshgrid(torch.arange(10), torch.arange(3), indexing="ij")
    rows = TensorDict({"i": (100 * env + t).reshape(-1)}, batch_size=[30])
    rb = ReplayBuffer(
        storage=LazyTensorStorage(30), sampler=SequenceSampler(4, streams=3), batch_size=40
    )
    rb.extend(rows)
    chunks = rb.sample()["i"].reshape(10, 4)
    assert torch.all(chunks.diff(dim=1) == 1)  # consecutive steps
    assert torch.all(chunks // 100 == chunks[:, :1] // 100)  # of one env


def _marked_buffer(capacity, streams=1, share=0.5):
    sampler = SequenceSampler(4, streams=streams, marked_share=share)
    return ReplayBuffer(storage=LazyTensorStorage(capacity), sampler=sampler, batch_size=4 * 8)


def test_sequence_sampler_draws_its_share_of_chunks_around_marked_rows():
    # 2 envs stored time-major: row = 2 * t + env, value = 100 * env + t
    t, env = torch.meshgrid(torch.arange(30), torch.arange(2), indexing="ij")
    rb = _marked_buffer(200, streams=2)
    rb.extend(TensorDict({"i": (100 * env + t).reshape(-1)}, batch_size=[60]))
    assert rb.sampler.marked.numel() == 0
    rb.sample()  # nothing marked yet: every chunk is uniform
    rb.sampler.mark(torch.tensor([0, 31, 59]))  # env 0 step 0, env 1 step 15, env 1 step 29
    marked_values = {0, 115, 129}
    places = {v: set() for v in marked_values}
    for _ in range(300):
        chunks = rb.sample()["i"].reshape(8, 4)
        assert torch.all(chunks.diff(dim=1) == 1)  # consecutive steps of one env
        assert torch.all(chunks // 100 == chunks[:, :1] // 100)
        holding = 0
        for chunk in chunks.tolist():
            hit = marked_values.intersection(chunk)
            holding += bool(hit)
            for v in hit:
                places[v].add(chunk.index(v))
        assert holding >= 4  # half of the 8 chunks
    # each marked row lands wherever the chunk fits it: the first and last steps only at the
    # chunk's ends, the middle one at every place
    assert places == {0: {0}, 115: {0, 1, 2, 3}, 129: {3}}


def test_sequence_sampler_forgets_overwritten_marks_and_never_crosses_the_cursor():
    rb = _marked_buffer(20)
    rb.extend(TensorDict({"i": torch.arange(20)}, batch_size=[20]))
    rb.sampler.mark(torch.tensor([2, 8]))
    rb.extend(TensorDict({"i": torch.arange(100, 107)}, batch_size=[7]))  # rows 0..6 rewritten
    assert rb.sampler.marked.tolist() == [8]
    for _ in range(200):
        chunks = rb.sample()["i"].reshape(8, 4)
        # in time order the rows are 7..19 then 100..106: no chunk runs from 106 to 7
        assert not torch.any((chunks[:, :-1] == 106) & (chunks[:, 1:] == 7))
        assert sum(8 in c for c in chunks.tolist()) >= 4
    state = rb.sampler.state_dict()
    assert state == {"cursor": 7, "marked": [8], "streams": 1}
    fresh = SequenceSampler(4, marked_share=0.5)
    fresh.load_state_dict(state)
    assert fresh.marked.tolist() == [8]
    fresh.load_state_dict({"cursor": 7})  # a checkpoint from before marks
    assert fresh.marked.numel() == 0
    with pytest.raises(ValueError, match="marked_share must be in \\[0, 1\\), got 1.0"):
        SequenceSampler(4, marked_share=1.0)
    # a replay stored as one stream is not read as two (other collector workers on resume)
    with pytest.raises(
        ValueError, match="stored as 1 interleaved streams and this sampler reads 2"
    ):
        SequenceSampler(4, streams=2).load_state_dict(state)
