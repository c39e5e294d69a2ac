"""RIG's transforms in a plain TorchRL script (no reverie.pipeline).

Builds Visual Reacher with goal images, encodes pixels and goals with a VAE, samples imagined
goals at reset, rewards latent distance, collects with torchrl's Collector, relabels goals in a
replay buffer, and takes a few VAE and TD3 steps. Run it with:

    python examples/rig_transforms.py
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate, TD3Loss

from reverie.envs import make_env
from reverie.losses import VAELoss
from reverie.modules import VAE, make_goal_actor, make_goal_critic
from reverie.transforms import GoalRelabel, LatentDistanceReward, LatentGoalSampler, VAEEncode


def main(frames: int = 400) -> None:
    torch.manual_seed(0)
    vae = VAE(size=48, latent_dim=4)
    env = TransformedEnv(
        make_env(
            "dmc",
            domain="reacher",
            task="easy",
            size=48,
            frame_skip=2,
            time_limit=2.0,
            goals=True,
            seed=0,
        ),
        Compose(
            VAEEncode(vae, in_keys=["pixels", ("goal", "pixels")]),
            LatentGoalSampler(vae),  # imagined goals from the prior at each reset
            LatentDistanceReward(),  # reward = -||z - z_g||
        ),
    )
    spec = env.action_spec
    keys = ["latent", ("goal", "latent")]
    actor = make_goal_actor(spec, keys, 8, hidden=64)
    critic = make_goal_critic([*keys, "action"], 8 + spec.shape[-1], hidden=64)
    actor(env.fake_tensordict())
    policy = TensorDictSequential(
        actor, AdditiveGaussianModule(spec, sigma_init=0.3, sigma_end=0.3)
    )

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=64)
    relabel = GoalRelabel(vae, fractions=(0.1, 0.4, 0.5, 0.0))  # rollout/future/prior/buffer
    rb.append_transform(relabel)
    relabel.attach(rb)

    collector = Collector(env, policy, frames_per_batch=100, total_frames=frames)
    vae_loss, vae_opt = VAELoss(vae, beta=2.5), torch.optim.Adam(vae.parameters(), lr=1e-3)
    td3 = TD3Loss(actor, critic, action_spec=spec)
    td3.make_value_estimator(gamma=0.99)
    opt = torch.optim.Adam(td3.parameters(), lr=1e-3)
    target = SoftUpdate(td3, tau=0.005)
    for data in collector:
        rb.extend(data.reshape(-1))
        pixels = rb.storage[torch.randint(len(rb), (32,))].select("pixels")
        out = vae_loss(pixels)  # the transforms see the updated VAE at once
        vae_opt.zero_grad()
        out["loss_vae"].backward()
        vae_opt.step()
        batch = rb.sample()  # goals relabeled, latents and rewards recomputed
        loss = td3(batch)
        opt.zero_grad()
        (loss["loss_actor"] + loss["loss_qvalue"]).backward()
        opt.step()
        target.step()
        print(
            f"frames {len(rb):4d}  vae {out['loss_vae'].item():8.1f}  "
            f"q {loss['loss_qvalue'].item():.3f}  reward {batch['next', 'reward'].mean():.3f}  "
            f"sources {torch.bincount(batch['relabel_source'], minlength=4).tolist()}"
        )
    collector.shutdown()


if __name__ == "__main__":
    main()
