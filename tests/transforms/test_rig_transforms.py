"""Contract tests of the RIG transforms on a real dm_control reacher rendered at 48 px."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from reverie.envs import make_env
from reverie.modules.vae import VAE
from reverie.transforms.goals import GoalRelabel
from reverie.transforms.latent import LatentGoalSampler, VAEEncode
from reverie.transforms.rewards import LatentDistanceReward, latent_distance

SIZE = 48


@pytest.fixture(scope="module")
def vae():
    torch.manual_seed(0)
    return VAE(size=SIZE, latent_dim=4, depth=8)


@pytest.fixture(scope="module")
def base_env():
    return make_env("dmc", domain="reacher", task="easy", size=SIZE, seed=0)


def _rig_env(base_env, vae, **reward_kwargs):
    var_keys = ["latent_var", None] if reward_kwargs.get("metric") == "mahalanobis" else None
    return TransformedEnv(
        base_env,
        Compose(
            VAEEncode(vae, var_keys=var_keys),
            LatentGoalSampler(vae),
            LatentDistanceReward(**reward_kwargs),
        ),
    )


def test_specs_pass_check_env_specs(base_env, vae):
    env = _rig_env(base_env, vae)
    check_env_specs(env, seed=0)
    spec = env.observation_spec
    assert spec["latent"].shape == (4,) and spec["goal", "latent"].shape == (4,)
    env = _rig_env(base_env, vae, metric="mahalanobis", var_key="latent_var")
    check_env_specs(env, seed=0)


def test_encode_follows_the_live_vae(base_env, vae):
    env = TransformedEnv(base_env, VAEEncode(vae))
    td = env.reset()
    before = td["latent"].clone()
    with torch.no_grad():
        for p in vae.encoder.parameters():
            p.add_(0.1)
    after = env.reset()["latent"]
    with torch.no_grad():
        for p in vae.encoder.parameters():
            p.sub_(0.1)
    assert not torch.allclose(before, after)
    expected = vae.encode(td["pixels"])[0]
    assert torch.allclose(before, expected, atol=1e-6)


def test_goal_is_fixed_for_the_episode_and_reward_is_negative_distance(base_env, vae):
    env = _rig_env(base_env, vae)
    td = env.rollout(6)
    goal = td["goal", "latent"]
    assert torch.equal(goal, goal[:1].expand_as(goal))
    assert torch.equal(td["next", "goal", "latent"], goal)
    expected = -(td["next", "latent"] - goal).norm(dim=-1, keepdim=True)
    assert torch.allclose(td["next", "reward"], expected, atol=1e-5)
    # a new episode draws a new imagined goal
    assert not torch.equal(env.reset()["goal", "latent"], goal[0])


def test_goal_image_mode_encodes_the_image(base_env, vae):
    sampler = LatentGoalSampler(vae)
    env = TransformedEnv(base_env, Compose(VAEEncode(vae), sampler))
    image = env.reset()["pixels"]
    sampler.set_goal_image(image)
    assert sampler.mode == "image"
    td = env.reset()
    assert torch.allclose(td["goal", "latent"], vae.encode(image)[0], atol=1e-6)
    with pytest.raises(ValueError, match="uint8 of shape"):
        sampler.set_goal_image(torch.zeros(32, 32, 3, dtype=torch.uint8))
    with pytest.raises(ValueError, match="mode must be one of"):
        sampler.mode = "oracle"


def test_goal_sampler_in_a_replay_buffer(vae):
    rb = ReplayBuffer(storage=LazyTensorStorage(10), batch_size=5)
    rb.append_transform(LatentGoalSampler(vae, generator=torch.Generator().manual_seed(0)))
    rb.extend(TensorDict(x=torch.zeros(10, 1), batch_size=[10]))
    batch = rb.sample()
    assert batch["goal", "latent"].shape == (5, 4)
    assert batch["goal", "latent"].std() > 0.1  # fresh prior draws per sample
    assert ("goal", "latent") not in rb.storage[:].keys(True)


def test_mahalanobis_reward_uses_the_variance():
    z, g = torch.tensor([[1.0, 2.0]]), torch.zeros(1, 2)
    var = torch.tensor([[4.0, 1.0]])
    assert latent_distance(z, g).item() == pytest.approx(5**0.5)
    assert latent_distance(z, g, var, "mahalanobis").item() == pytest.approx((0.25 + 4.0) ** 0.5)
    with pytest.raises(ValueError, match="metric"):
        latent_distance(z, g, metric="cosine")
    with pytest.raises(ValueError, match="var_key"):
        LatentDistanceReward(metric="mahalanobis")


def test_transforms_in_a_replay_buffer(base_env, vae):
    env = _rig_env(base_env, vae)
    data = env.rollout(10).exclude("latent", ("next", "latent"))
    rb = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    rb.append_transform(
        VAEEncode(
            vae, in_keys=["pixels", ("next", "pixels")], out_keys=["latent", ("next", "latent")]
        )
    )
    rb.append_transform(LatentDistanceReward())
    rb.extend(data)
    batch = rb.sample()
    expected = -(batch["next", "latent"] - batch["next", "goal", "latent"]).norm(
        dim=-1, keepdim=True
    )
    assert torch.allclose(batch["next", "reward"], expected, atol=1e-5)
    # the stored data is not mutated by sampling transforms
    assert "latent" not in rb.storage[0:2].keys()


def _stored_trajectories(vae, n_traj=20, length=10, size=16):
    """Synthetic transitions whose pixel value encodes (trajectory, step), to trace goals."""
    n = n_traj * length
    traj = torch.arange(n_traj).repeat_interleave(length)
    step = torch.arange(length).repeat(n_traj)
    code = (traj * length + step).to(torch.uint8)
    pix = code.view(n, 1, 1, 1).expand(n, SIZE, SIZE, 3).clone()
    nxt = (code + 1).view(n, 1, 1, 1).expand(n, SIZE, SIZE, 3).clone()
    return TensorDict(
        {
            "pixels": pix,
            ("goal", "latent"): torch.full((n, vae.latent_dim), 7.0),
            ("collector", "traj_ids"): traj,
            "next": {
                "pixels": nxt,
                "reward": torch.zeros(n, 1),
                ("goal", "latent"): torch.full((n, vae.latent_dim), 7.0),
            },
            "step": step,
        },
        batch_size=[n],
    )


class _PixelValueVAE(VAE):
    """A VAE whose encoder mean is the image's first pixel value: it lets tests trace goals."""

    def encode(self, pixels):
        v = pixels[..., 0, 0, 0].float().unsqueeze(-1).expand(*pixels.shape[:-3], self.latent_dim)
        return v.clone(), torch.ones_like(v)


def test_relabel_fractions_and_future_goals_statistically():
    torch.manual_seed(0)
    vae = _PixelValueVAE(size=SIZE, latent_dim=2, depth=4)
    gen = torch.Generator().manual_seed(0)
    relabel = GoalRelabel(vae, fractions=(0.1, 0.4, 0.5, 0.0), generator=gen)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=4000)
    rb.append_transform(relabel)
    relabel.attach(rb)
    data = _stored_trajectories(vae)
    rb.extend(data)
    batch = rb.sample()
    source = batch["relabel_source"]
    freq = torch.bincount(source, minlength=4).float() / len(source)
    # 4000 draws: the standard error of each fraction is below 0.008
    assert torch.allclose(freq, torch.tensor([0.1, 0.4, 0.5, 0.0]), atol=0.03)
    goal = batch["goal", "latent"][:, 0]
    assert torch.all(goal[source == 0] == 7.0)  # rollout goal kept
    # future goals: a next-image of the same trajectory, at the same step or later
    cur = batch["pixels"][:, 0, 0, 0].long()
    fut = goal[source == 1].long()
    cur_f = cur[source == 1]
    assert torch.all(fut >= cur_f + 1)
    assert torch.all((fut - 1) // 10 == cur_f // 10)
    # prior goals look like N(0, 1) draws
    prior = batch["goal", "latent"][source == 2]
    assert abs(prior.mean().item()) < 0.1 and abs(prior.std().item() - 1) < 0.1
    # reward recomputed from the relabeled goal and the next latent
    expected = -(batch["next", "latent"] - batch["goal", "latent"]).norm(dim=-1, keepdim=True)
    assert torch.allclose(batch["next", "reward"], expected)
    # the future goal of the last step of a trajectory is its own next image
    last = (source == 1) & (cur % 10 == 9)
    assert last.any() and torch.all(goal[last].long() == cur[last] + 1)


def test_relabel_buffer_source_and_errors(vae):
    relabel = GoalRelabel(_PixelValueVAE(size=SIZE, latent_dim=2, depth=4), fractions=(0, 0, 0, 1))
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=500)
    rb.append_transform(relabel)
    with pytest.raises(RuntimeError, match="attach"):
        rb.extend(_stored_trajectories(relabel.vae))
        rb.sample()
    relabel.attach(rb)
    batch = rb.sample()
    goals = batch["goal", "latent"][:, 0].long()
    assert goals.unique().numel() > 50  # drawn across the whole store
    assert torch.all(goals < 200)
    with pytest.raises(ValueError, match="fractions"):
        GoalRelabel(vae, fractions=(0.5, 0.5, 0.5, 0))


def test_relabel_reward_scale_multiplies_the_recomputed_reward():
    vae = _PixelValueVAE(size=SIZE, latent_dim=2, depth=4)
    batches = []
    for scale in (1.0, 0.1):
        gen = torch.Generator().manual_seed(3)
        relabel = GoalRelabel(
            vae, fractions=(0.1, 0.4, 0.5, 0.0), generator=gen, reward_scale=scale
        )
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=300)
        rb.append_transform(relabel)
        relabel.attach(rb)
        rb.extend(_stored_trajectories(vae))
        torch.manual_seed(4)  # the sampler's indices
        batches.append(rb.sample())
    one, tenth = batches
    assert torch.equal(one["goal", "latent"], tenth["goal", "latent"])
    assert (one["next", "reward"] < -0.5).float().mean() > 0.5  # not a trivially zero reward
    assert torch.allclose(tenth["next", "reward"], 0.1 * one["next", "reward"])
    with pytest.raises(ValueError, match="reward_scale must be > 0, got 0"):
        GoalRelabel(vae, reward_scale=0)


def test_replay_goals_are_latents_of_pool_frames_and_the_prior_while_it_is_empty(base_env, vae):
    frames = TransformedEnv(base_env, Compose()).rollout(20)["next", "pixels"]
    pool = {"images": None}
    sampler = LatentGoalSampler(vae, mode="replay", generator=torch.Generator().manual_seed(0))
    sampler.set_goal_pool(lambda n: pool["images"])
    env = TransformedEnv(base_env, Compose(VAEEncode(vae), sampler))
    with torch.no_grad():
        known = vae.encode(frames)[0]
    prior_goal = env.reset()["goal", "latent"]  # the pool is empty: a prior draw
    assert torch.cdist(prior_goal[None], known).min() > 1e-3
    rows = iter(range(20))
    sampler.set_goal_pool(lambda n: frames[[next(rows) for _ in range(n)]])
    for k in range(3):
        td = env.reset()
        assert torch.allclose(td["goal", "latent"], known[k], atol=1e-5), k
        step = env.rand_step(td)  # the goal holds through the episode
        assert torch.allclose(step["next", "goal", "latent"], known[k], atol=1e-5)


def test_replay_mode_without_a_pool_says_what_it_needs(base_env, vae):
    env = TransformedEnv(base_env, Compose(VAEEncode(vae), LatentGoalSampler(vae, mode="replay")))
    with pytest.raises(RuntimeError, match="set_goal_pool"):
        env.reset()
    with pytest.raises(ValueError, match="'replay'"):
        LatentGoalSampler(vae, mode="buffer")
