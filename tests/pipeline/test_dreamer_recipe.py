"""Dreamer + AIL and DreamerV3 through the CLI on real Crafter, at tiny sizes."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_module
from tensordict import TensorDict
from torchrl.envs import RewardScaling

from reverie.algos import dreamer
from reverie.pipeline.cli import _register, validate
from reverie.pipeline.recorder import MetricsCSV

pytestmark = pytest.mark.slow

TINY = [
    "algo.size=tiny",
    "algo.batch_size=2",
    "algo.batch_length=16",
    "algo.init_random_frames=128",
    "algo.demo_episodes=2",
    "algo.demo_length=60",
    "algo.horizon=4",
    "algo.disc_hidden=32",
    "algo.expert_share=0.5",
    "collector.frames_per_batch=64",
    "env.num_envs=2",
    "buffer.size=1000",
    "env.size=32",
    "env.length=100",
    "eval_episodes=1",
    "eval_max_steps=30",
    "eval_every=0",
    "logger.log_every=64",
    "logger.progress=false",
]


def _train(*args):
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", *TINY, *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_dreamer_ail_wood_trains_evaluates_and_resumes(tmp_path):
    run = tmp_path / "run"
    out = _train("recipe=dreamer_ail_wood", "total_frames=256", f"run_dir={run}")
    assert "eval/collect_wood_rate" in out.stdout
    rows = MetricsCSV(run / "metrics.csv").rows
    trained = [r for r in rows if r.get("loss/discriminator") not in (None, "")]
    assert [int(r["frames"]) for r in trained] == [128, 192, 256]
    assert 0.0 < float(trained[-1]["train/expert_probability"]) < 1.0
    _train("recipe=dreamer_ail_wood", "total_frames=384", f"resume={run}")
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["frames"] == 384 and ckpt["buffer"]["len"] == 384
    rows = MetricsCSV(run / "metrics.csv").rows
    assert [int(r["frames"]) for r in rows if r.get("loss/actor")] == [128, 192, 256, 320, 384]
    assert (run / "achievements.csv").exists() and list((run / "videos").glob("*.mp4"))


def test_dreamer_collects_from_two_worker_processes_one_stream_per_env(tmp_path):
    run = tmp_path / "run"
    # 2 worker processes x env.num_envs=2: four streams of 48 steps, episodes of 100
    _train("recipe=dreamer_crafter", "collector.workers=2", "total_frames=192", f"run_dir={run}")
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["frames"] == 192 and ckpt["buffer"]["len"] == 192
    rows = MetricsCSV(run / "metrics.csv").rows
    assert [int(r["frames"]) for r in rows if r.get("loss/actor")] == [128, 192]
    # time-major rows, t * 4 + stream: each stream starts its episode at t = 0 and goes on
    starts = TensorDict.load_memmap(run / "buffer")["is_init"][:192].reshape(48, 4)
    assert starts[0].all() and not starts[1:].any()


def test_dreamer_crafter_learns_the_reward_head(tmp_path):
    run = tmp_path / "run"
    _train("recipe=dreamer_crafter", "total_frames=192", f"run_dir={run}")
    rows = MetricsCSV(run / "metrics.csv").rows
    assert any(float(r.get("loss/model_reward") or 0) > 0 for r in rows)
    assert not any(r.get("loss/discriminator") for r in rows)


def _cfg(run_dir, *overrides, recipe="dreamer_ail_wood"):
    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[f"recipe={recipe}", *TINY, f"run_dir={run_dir}", *overrides],
        )
    validate(cfg)
    return cfg


def _weights(run):
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    return {**ckpt["world_model"], **{f"b.{k}": v for k, v in ckpt["behaviour"].items()}}


def test_dreamer_ail_never_uses_the_env_reward(tmp_path, monkeypatch):
    """The same seed with the env's reward shifted and scaled trains the very same weights."""
    make = dreamer._collect_env
    runs = {}
    for name, scale in [("plain", None), ("scaled", -100.0)]:
        if scale is not None:

            def scaled_env(env_cfg, seed, state, make=make, scale=scale):
                env = make(env_cfg, seed, state)
                env.append_transform(RewardScaling(loc=5.0, scale=scale))
                return env

            monkeypatch.setattr(dreamer, "_collect_env", scaled_env)
        runs[name] = tmp_path / name
        # demos from the same seed in both runs
        cfg = _cfg(runs[name], "total_frames=256", "threads=1")
        dreamer.train_dreamer(cfg, runs[name])
    plain, scaled = _weights(runs["plain"]), _weights(runs["scaled"])
    assert plain.keys() == scaled.keys()
    for key in plain:
        assert torch.equal(plain[key], scaled[key]), key
    # the buffer never held a reward, although the scaled env paid 5 - 100 r on every step
    stored = TensorDict.load_memmap(runs["scaled"] / "buffer")["next", "reward"][:256]
    assert torch.all(stored == 0)
    returns = [
        float(r["train/episode_return"])
        for r in MetricsCSV(runs["scaled"] / "metrics.csv").rows
        if r.get("train/episode_return") not in (None, "")
    ]
    assert returns and all(abs(ret) > 100 for ret in returns)


def test_reward_share_marks_exactly_the_rewarded_rows(tmp_path):
    run = tmp_path / "run"
    # crafter's reward pays often enough (health, first achievements) to mark rows in 256 steps
    cfg = _cfg(
        run,
        "total_frames=256",
        "env.reward=crafter",
        "algo.reward_share=0.5",
        recipe="dreamer_wood",
    )
    dreamer.train_dreamer(cfg, run)
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    stored = TensorDict.load_memmap(run / "buffer")["next", "reward"][:256].reshape(-1)
    paid = torch.nonzero(stored).reshape(-1).tolist()
    assert paid and ckpt["sampler"]["marked"] == paid


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "collector.workers=2 collector.frames_per_batch=66",
            "must be a multiple of collector.workers x env.num_envs \\(4\\)",
        ),
        ("algo.size=huge", "algo.size='huge' is unknown"),
        ("env.size=40", "multiple of 16"),
        ("algo.horizon=0", "algo.horizon must be >= 1"),
        ("algo.expert_share=1.0", "algo.expert_share must be in \\[0, 1\\), got 1.0"),
        ("algo.reward_share=0.5", "algo.reward_share=0.5 needs algo.reward=env"),
        ("algo.disc_action_negatives=2", "algo.disc_action_negatives must be in \\[0, 1\\]"),
        (
            "algo.disc_action=false algo.disc_action_negatives=0.5",
            "disc_action_negatives=0.5 needs algo.disc_action=true",
        ),
        (
            "algo.disc_action=false algo.disc_head=per_action",
            "disc_head=per_action needs algo.disc_action=true",
        ),
    ],
)
def test_bad_dreamer_settings_stop_before_work(tmp_path, override, message):
    with pytest.raises(ValueError, match=message):
        _cfg(tmp_path, *override.split())


def test_expert_first_step_flag_marks_or_hides_episode_starts():
    from reverie.algos.dreamer import expert_sequences

    is_first = torch.zeros(6, 1, dtype=torch.bool)
    is_first[[0, 3]] = True
    demos = TensorDict(
        {
            "action": torch.nn.functional.one_hot(torch.arange(6) % 17, 17).bool(),
            "is_first": is_first,
            "next": {"pixels": torch.zeros(6, 32, 32, 3, dtype=torch.uint8)},
        },
        batch_size=[6],
    )
    marked = expert_sequences(demos, first_step=True)
    hidden = expert_sequences(demos, first_step=False)
    assert marked["is_init"].reshape(-1).tolist() == [1, 0, 0, 1, 0, 0]
    assert not hidden["is_init"].any()
    assert marked["action"].dtype == torch.bool  # stored as the agent's replay stores it
    assert not marked["next", "reward"].any() and not marked["next", "terminated"].any()


def test_discriminator_with_actions_pairs_each_state_with_the_next_action():
    from reverie.algos.dreamer import _expert_states, discriminator_negatives
    from reverie.modules.world_model import WorldModel

    wm = WorldModel(num_actions=17, size="tiny", image_size=32)
    actions = torch.nn.functional.one_hot(torch.arange(8) % 17, 17).float().reshape(2, 4, 17)
    chunk = TensorDict(
        {
            "action": actions,
            "is_init": torch.zeros(2, 4, 1, dtype=torch.bool),
            "next": {
                "pixels": torch.zeros(2, 4, 32, 32, 3, dtype=torch.uint8),
                "reward": torch.zeros(2, 4, 1),
                "terminated": torch.zeros(2, 4, 1, dtype=torch.bool),
                "done": torch.zeros(2, 4, 1, dtype=torch.bool),
            },
        },
        batch_size=[2, 4],
    )
    states = _expert_states(wm, chunk, with_action=True)
    assert states.shape == (6,)  # the last state of each chunk has no next action
    assert torch.equal(states["action"], actions[:, 1:].reshape(6, 17))
    imagined = TensorDict(
        {
            "deter": torch.randn(3, 5, 64),
            "stoch": torch.randn(3, 5, 64),
            "action": torch.randn(3, 5, 17),
        },
        batch_size=[3, 5],
    )
    drawn = discriminator_negatives("imagined", imagined, imagined[:, 0], 10, with_action=True)
    assert drawn.shape == (10,) and set(drawn.keys()) == {"deter", "stoch", "action"}
    starts = imagined["deter"][:, 0]
    assert not any(torch.equal(d, s) for d in drawn["deter"] for s in starts)


def _crafter_chunks(seed, batch=2, steps=8):
    from torchrl.envs import InitTracker, TransformedEnv

    from reverie.envs.crafter import CrafterEnv

    env = TransformedEnv(CrafterEnv(size=32, length=200, seed=seed), InitTracker())
    ro = env.rollout(batch * steps, break_when_any_done=False)
    env.close()
    return ro.select(*dreamer.STORED).reshape(batch, steps)


def _tagged(shape, value, with_action=True):
    td = TensorDict(
        {"deter": torch.full((*shape, 64), value), "stoch": torch.full((*shape, 64), value)},
        batch_size=shape,
    )
    if with_action:
        td.set("action", torch.full((*shape, 17), value))
    return td


@pytest.mark.parametrize(
    "kind, imagined_share", [("imagined", 1.0), ("replay", 0.0), ("both", 0.5)]
)
def test_each_negatives_option_feeds_the_discriminator_what_it_names(kind, imagined_share):
    from reverie.algos.dreamer import discriminator_negatives

    imagined = _tagged((4, 6), 1.0)
    imagined["deter"][:, 0] = 3.0  # real start states: never a negative
    replay = _tagged((30,), 2.0)
    drawn = discriminator_negatives(kind, imagined, replay, 40, with_action=True)
    assert drawn.shape == (40,) and set(drawn.keys()) == {"deter", "stoch", "action"}
    tags = drawn["deter"][:, 0]
    assert set(tags.tolist()) <= {1.0, 2.0}
    assert (tags == 1.0).float().mean().item() == imagined_share
    with pytest.raises(ValueError, match="disc_negatives 'prior'.*imagined, replay, both"):
        discriminator_negatives("prior", imagined, replay, 4, with_action=True)


def test_other_action_negatives_keep_the_expert_state_and_change_its_action():
    from reverie.algos.dreamer import other_action_negatives

    expert = _tagged((12,), 0.0)
    expert["deter"][:, 0] = torch.arange(12.0)  # a tag per expert row
    taken = torch.tensor([1, 2, 3, 4] * 3)  # the expert only moves
    expert["action"] = torch.nn.functional.one_hot(taken, 17).float()
    drawn = other_action_negatives(expert, 600)
    rows = drawn["deter"][:, 0].long()
    actions = drawn["action"]
    assert torch.all(actions.sum(-1) == 1) and set(actions.unique().tolist()) == {0.0, 1.0}
    assert torch.equal(drawn["stoch"], expert["stoch"][rows])  # the expert's own state
    assert torch.all(actions.argmax(-1) != taken[rows])  # never the expert's action there
    # the expert's own mix of actions: the other three moves, never an action it never takes
    assert set(actions.argmax(-1).unique().tolist()) == {1, 2, 3, 4}
    # an expert with one action has no other row to borrow from: a uniform other action
    single = expert.clone()
    single["action"] = torch.nn.functional.one_hot(torch.full((12,), 5), 17).float()
    fallback = other_action_negatives(single, 300)["action"].argmax(-1)
    assert torch.all(fallback != 5) and fallback.unique().numel() == 16


def _loss_input(monkeypatch, loss_class, **algo_keys):
    """What ``loss_class`` receives in one state-action AIL update (expert share 0.5)."""
    from reverie.algos.dreamer import dreamer_update

    seen = {}
    forward = loss_class.forward

    def spy(self, td):
        seen["input"] = td.clone()
        return forward(self, td)

    monkeypatch.setattr(loss_class, "forward", spy)
    torch.manual_seed(0)
    parts, algo = _ail_parts(0.5, disc_action=True, **algo_keys)
    dreamer_update(parts, algo, _crafter_chunks(seed=0), _crafter_chunks(seed=1))
    return seen["input"], parts


def test_disc_action_negatives_join_the_discriminator_policy_samples(monkeypatch):
    from reverie.losses.ail import DiscriminatorLoss

    sample, _ = _loss_input(monkeypatch, DiscriminatorLoss, disc_action_negatives=0.5)
    expert, policy = sample["expert"], sample["policy"]
    assert policy.shape == expert.shape
    # the last half of the policy samples are expert states, each with another action
    half = expert.shape[0] - expert.shape[0] // 2
    tail = policy[policy.shape[0] - half :]
    match = (tail["deter"].unsqueeze(1) == expert["deter"].unsqueeze(0)).all(-1)
    assert torch.all(match.any(1))
    row = match.float().argmax(1)
    assert torch.all(tail["action"].argmax(-1) != expert["action"][row].argmax(-1))
    head = policy[: policy.shape[0] - half]
    assert not (head["deter"].unsqueeze(1) == expert["deter"].unsqueeze(0)).all(-1).any()


def test_a_per_action_standardising_discriminator_trains_in_the_update(monkeypatch):
    """The recipe keys build the per-action head on standardised inputs, and one update on
    real Crafter chunks feeds it its statistics and scores the actions apart."""
    from reverie.losses.ail import DiscriminatorLoss
    from reverie.modules.discriminator import Discriminator

    sample, parts = _loss_input(
        monkeypatch,
        DiscriminatorLoss,
        disc_head="per_action",
        disc_normalize=True,
        disc_action_negatives=0.5,
    )
    net = parts.discriminator.module
    assert isinstance(net, Discriminator) and net.actions == 17 and net.normalize
    assert net.layers[0].in_features == parts.world_model.rssm.feature_size  # the state only
    assert int(net.observed) == 1
    expert = sample["expert"]
    rows = torch.cat([expert, sample["policy"]])
    state = torch.cat([rows["deter"], rows["stoch"].flatten(1)], -1)
    assert torch.allclose(net.input_mean, state.mean(0), atol=1e-5)  # the first batch's
    with torch.no_grad():
        scores = torch.stack(
            [
                parts.discriminator(
                    expert.clone().set(
                        "action",
                        torch.nn.functional.one_hot(torch.full(expert.shape, a), 17).float(),
                    )
                )["discriminator_logit"].squeeze(-1)
                for a in range(17)
            ],
            -1,
        )
    assert scores.std(-1).min() > 0  # each state's actions score apart


def _ail_parts(share, negatives="imagined", disc_action=False, **algo_keys):
    from omegaconf import OmegaConf

    from reverie.algos.dreamer import build_dreamer
    from reverie.envs.crafter import CrafterEnv
    from reverie.pipeline.config import DreamerConfig

    algo = OmegaConf.structured(DreamerConfig)
    algo.size, algo.expert_share, algo.disc_negatives = "tiny", share, negatives
    algo.reward, algo.horizon, algo.disc_action = "ail", 3, disc_action
    for key, value in algo_keys.items():
        algo[key] = value
    env = CrafterEnv(size=32, length=50, seed=0)
    return build_dreamer(algo, env.action_spec, image_size=32), algo


def test_expert_frames_reach_the_world_model_loss():
    """The model's reconstruction loss moves with the expert's frames only when they share it."""
    from reverie.algos.dreamer import dreamer_update

    agent = _crafter_chunks(seed=0)
    expert = _crafter_chunks(seed=1)
    blank = expert.clone()
    blank["next", "pixels"].zero_()
    for share, moves in [(0.5, True), (0.0, False)]:
        reco = []
        for chunks in (expert, blank):
            torch.manual_seed(0)
            parts, algo = _ail_parts(share)
            logs = dreamer_update(parts, algo, agent, chunks)
            reco.append(logs["loss/model_reco"])
        assert (reco[0] != reco[1]) == moves, (share, reco)


def test_a_state_action_score_rewards_the_action_it_judges(monkeypatch):
    """With ``disc_action``, the reward of reaching step t + 1 is D(s_t, a_t), a_t's own score."""
    from reverie.losses.dreamer import DreamerBehaviourLoss

    rollout, parts = _loss_input(monkeypatch, DreamerBehaviourLoss)
    with torch.no_grad():
        pairs = rollout[:, :-1].select("deter", "stoch", "action").clone(False)
        own = parts.reward_fn(pairs).get("reward")
    assert torch.allclose(rollout["reward"][:, 1:], own)
    assert not torch.allclose(rollout["reward"][:, 1:], rollout["reward"][:, :-1])


def test_a_missing_gpu_is_a_clear_error():
    from reverie.pipeline.builders import learner_device

    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device='cuda' asks for a GPU"):
            learner_device("cuda")
    with pytest.raises(ValueError, match="device='gpu0' is not a torch device"):
        learner_device("gpu0")
    assert learner_device("cpu") == torch.device("cpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_dreamer_ail_trains_on_the_gpu_with_replay_on_the_cpu(tmp_path):
    run = tmp_path / "run"
    _train("recipe=dreamer_ail_wood", "total_frames=192", "device=cuda", f"run_dir={run}")
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["frames"] == 192
    assert next(iter(ckpt["world_model"].values())).is_cuda
