"""Throughput of the rig_reacher recipe's parts: env steps/s and gradient updates/s.

Builds the recipe's env (dmc reacher 48 px with goal images, VAEEncode, LatentGoalSampler,
LatentDistanceReward), its TD3 agent and its relabeling buffer exactly as ``train_rig`` does,
then times separately:
- collection: env steps/s through torchrl's Collector with the exploration policy;
- TD3 updates/s: sample (relabel: re-encoding through the live VAE) + loss + backward + step;
- VAE updates/s at the recipe's batch size.

    python benchmarks/rig_throughput.py --threads 1
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch
from hydra import compose, initialize_config_module

from reverie.pipeline.cli import _register


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--updates", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        cfg = compose("config", overrides=["recipe=rig_reacher"])

    from tensordict.nn import TensorDictSequential
    from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
    from torchrl.modules import AdditiveGaussianModule
    from torchrl.objectives import TD3Loss

    from reverie.losses.vae import VAELoss
    from reverie.modules.actor_critic import make_goal_actor, make_goal_critic
    from reverie.modules.vae import VAE
    from reverie.pipeline import builders
    from reverie.pipeline.rig import build_rig_agent
    from reverie.transforms.goals import GoalRelabel

    algo = cfg.algo
    vae = VAE(size=cfg.env.size, latent_dim=algo.latent_dim, depth=algo.vae_depth)
    env, keys, _ = build_rig_agent(cfg, vae, seed=0, eval_mode=False)
    spec = env.full_action_spec["action"]
    dims = sum(env.observation_spec[k].shape[-1] for k in keys)
    actor = make_goal_actor(spec, keys, dims, hidden=algo.hidden)
    critic = make_goal_critic([*keys, "action"], dims + spec.shape[-1], hidden=algo.hidden)
    actor(env.fake_tensordict())
    policy = TensorDictSequential(
        actor, AdditiveGaussianModule(spec, sigma_init=0.2, sigma_end=0.2)
    )
    loss = TD3Loss(actor, critic, action_spec=spec)
    loss.make_value_estimator(gamma=algo.gamma)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    with tempfile.TemporaryDirectory() as tmp:
        rb = TensorDictReplayBuffer(
            storage=LazyMemmapStorage(100_000, scratch_dir=tmp), batch_size=algo.batch_size
        )
        relabel = GoalRelabel(vae, fractions=list(algo.relabel))
        rb.append_transform(relabel)
        relabel.attach(rb)
        collector = builders.make_collector(
            cfg.collector, [lambda: env], policy, total_frames=args.frames, seed=0
        )
        t = time.perf_counter()
        for data in collector:
            rb.extend(data.reshape(-1))
        collect = args.frames / (time.perf_counter() - t)
        collector.shutdown()

        t = time.perf_counter()
        for _ in range(args.updates):
            out = loss(rb.sample())
            optim.zero_grad()
            (out["loss_qvalue"] + out["loss_actor"]).backward()
            optim.step()
        td3 = args.updates / (time.perf_counter() - t)

        vae_loss = VAELoss(vae, beta=algo.beta)
        vae_optim = torch.optim.Adam(vae.parameters(), lr=algo.vae_lr)
        t = time.perf_counter()
        for _ in range(args.updates):
            batch = rb.storage[torch.randint(len(rb), (algo.vae_batch_size,))].select("pixels")
            out = vae_loss(batch)
            vae_optim.zero_grad()
            out["loss_vae"].backward()
            vae_optim.step()
        vae_rate = args.updates / (time.perf_counter() - t)
    per_frame = algo.updates_per_batch / cfg.collector.frames_per_batch
    overall = 1.0 / (1.0 / collect + per_frame / td3)
    print(
        f"threads={args.threads} batch={algo.batch_size} frames_per_batch="
        f"{cfg.collector.frames_per_batch} updates_per_batch={algo.updates_per_batch}"
    )
    print("| part | rate |")
    print("|---|---|")
    print(f"| collection (env + VAE encode + policy + Collector) | {collect:.0f} env steps/s |")
    print(f"| TD3 update (sample + relabel + loss + backward + step) | {td3:.1f} updates/s |")
    print(f"| VAE update (batch {algo.vae_batch_size}) | {vae_rate:.1f} updates/s |")
    print(f"| the recipe's training phase, both together | {overall:.0f} env steps/s |")


if __name__ == "__main__":
    main()
