"""Adversarial imitation's reward, ``DiscriminatorReward``, in a plain TorchRL script.

Two uses of the same transform, with no ``reverie.pipeline``:

1. **As an env transform.** Two Crafter envs, one driven by the scripted ``WoodExpert`` (it
   walks to trees and collects wood) and one by uniformly random actions, have their reward
   replaced by AIRL's ``ln D - ln(1 - D)``, where ``D`` is a discriminator on Crafter's true
   22-dim ``state`` vector (position, facing, inventory, daylight, sleeping). A few
   ``DiscriminatorLoss`` steps on expert against random states teach ``D`` which is which;
   rolling both out again shows the env's reward moving apart: up for the expert, down for
   the random policy.
2. **On an imagined rollout.** A tiny ``WorldModel`` filters one real batch (the expert's and
   the random policy's frames), the Dreamer actor imagines from those posterior states, a
   discriminator on the model states ``deter`` / ``stoch`` is trained on expert posteriors
   against imagined states (as Dreamer + AIL does), ``DiscriminatorReward`` rewards the
   imagined states, and ``DreamerBehaviourLoss`` takes one actor-critic step on that reward.

Run it with:

    python examples/ail_reward.py
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from reverie.envs import WoodExpert, make_env
from reverie.losses import DiscriminatorLoss, DreamerBehaviourLoss
from reverie.modules import (
    WorldModel,
    make_discriminator,
    make_dreamer_actor,
    make_dreamer_critic,
)
from reverie.transforms import DiscriminatorReward

SIZE = 32  # Crafter frames (and the world model's images), in pixels


def _train(disc_loss: DiscriminatorLoss, optim, expert: TensorDict, policy: TensorDict, steps):
    """``steps`` discriminator updates on random halves of the expert and policy rows."""
    out = None
    for _ in range(steps):
        batch = TensorDict(
            expert=expert[torch.randint(expert.shape[0], (64,))],
            policy=policy[torch.randint(policy.shape[0], (64,))],
            batch_size=[],
        )
        out = disc_loss(batch)
        optim.zero_grad()
        out["loss_discriminator"].backward()
        optim.step()
    return out


def env_reward(steps: int = 100, disc_steps: int = 30, seed: int = 0) -> dict:
    """Part 1: ``DiscriminatorReward`` as the reward of two Crafter envs.

    Args:
        steps: steps of each rollout (one before, one after training ``D``).
        disc_steps: discriminator updates.
        seed: seed of torch and of the worlds.

    Returns:
        The mean env rewards of the expert and the random policy before and after training,
        ``D``'s last mean probabilities on expert and policy rows, and the rollouts taken
        before training (``expert_data``, ``random_data``), for part 2.
    """
    torch.manual_seed(seed)
    # normalize: positions run to 64 and counts to 9; standardised, neither swamps the other
    disc = make_discriminator(["state"], 22, hidden=32, normalize=True)
    # both envs hold the same live discriminator, so their rewards follow its training
    expert_env = TransformedEnv(
        make_env("crafter", size=SIZE, seed=seed), DiscriminatorReward(disc)
    )
    random_env = TransformedEnv(
        make_env("crafter", size=SIZE, seed=seed), DiscriminatorReward(disc)
    )
    # the expert reads the true world (an oracle producing demonstrations); D sees only states
    expert = WoodExpert(expert_env.base_env, seed=seed)

    expert_data = expert_env.rollout(steps, expert)
    random_data = random_env.rollout(steps)  # no policy: uniformly random actions
    before = (expert_data["next", "reward"].mean(), random_data["next", "reward"].mean())

    disc_loss = DiscriminatorLoss(disc, gradient_penalty=1.0)
    optim = torch.optim.Adam(disc.parameters(), lr=3e-3)
    # the states reached, as the env transform scores them: ("next", "state")
    out = _train(
        disc_loss,
        optim,
        expert_data["next"].select("state"),
        random_data["next"].select("state"),
        disc_steps,
    )

    # new episodes (a rollout resets), rewarded by the trained D
    expert_after = expert_env.rollout(steps, expert)["next", "reward"].mean()
    random_after = random_env.rollout(steps)["next", "reward"].mean()
    print(
        f"env reward ln D - ln(1 - D)  expert {before[0]:+.3f} -> {expert_after:+.3f}  "
        f"random {before[1]:+.3f} -> {random_after:+.3f}  "
        f"(D: expert {out['expert_probability']:.2f}, random {out['policy_probability']:.2f})"
    )
    expert_env.close()
    random_env.close()
    return {
        "expert_reward_before": before[0].item(),
        "random_reward_before": before[1].item(),
        "expert_reward_after": expert_after.item(),
        "random_reward_after": random_after.item(),
        "expert_probability": out["expert_probability"].item(),
        "policy_probability": out["policy_probability"].item(),
        "expert_data": expert_data,
        "random_data": random_data,
    }


def imagined_reward(
    expert_data: TensorDict,
    random_data: TensorDict,
    *,
    horizon: int = 8,
    disc_steps: int = 10,
    seed: int = 0,
) -> dict:
    """Part 2: ``DiscriminatorReward`` on a rollout imagined by a tiny world model.

    Args:
        expert_data: a ``(T,)`` rollout of the expert from a reset (its frames and actions).
        random_data: a ``(T,)`` rollout of the random policy from a reset, of the same length.
        horizon: imagined steps.
        disc_steps: updates of the model-state discriminator.
        seed: seed of torch.

    Returns:
        The imagined rollout's shape, its mean reward before and after the discriminator
        steps, the trained discriminator's mean reward on the expert's posterior states, and
        the behaviour losses of the one actor-critic step.
    """
    torch.manual_seed(seed)
    action_spec = make_env("crafter", size=SIZE).action_spec
    wm = WorldModel(num_actions=action_spec.shape[-1], size="tiny", image_size=SIZE)
    actor, critic = make_dreamer_actor(action_spec, "tiny"), make_dreamer_critic("tiny")
    behaviour = DreamerBehaviourLoss(wm, actor, critic, horizon=horizon)
    optim = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=3e-4)

    # one real (2, T) batch in the world model's layout: row t holds a_t and the frame it led
    # to; both rollouts start at a reset, so only their first row starts an episode
    n = min(expert_data.shape[0], random_data.shape[0])  # a rollout stops early at a death
    batch = torch.stack([expert_data[:n], random_data[:n]]).select("action", ("next", "pixels"))
    batch.set("action", batch["action"].float())
    is_init = torch.zeros(*batch.shape, 1, dtype=torch.bool)
    is_init[:, 0] = True
    batch.set("is_init", is_init)
    with torch.no_grad():  # an untrained model: its states are features, not yet predictions
        states = wm(batch)["next"].select("deter", "stoch")

    imagined = behaviour.imagine(states.reshape(-1))  # from every posterior state
    disc = make_discriminator(["deter", "stoch"], wm.rssm.feature_size, hidden=32)
    reward_fn = DiscriminatorReward(disc)
    before = reward_fn(imagined.clone())["reward"][:, 1:].mean()

    # Dreamer + AIL's negatives: imagined states, never the real start states
    disc_loss = DiscriminatorLoss(disc, gradient_penalty=1.0)
    disc_optim = torch.optim.Adam(disc.parameters(), lr=3e-3)
    _train(disc_loss, disc_optim, states[0], imagined[:, 1:].reshape(-1), disc_steps)

    imagined = reward_fn(imagined)  # writes "reward" (N, H + 1, 1); step 0 is never read
    after = imagined["reward"][:, 1:].mean()
    expert_reward = reward_fn(states[0].clone())["reward"].mean()  # real expert posteriors
    losses = behaviour(imagined)
    optim.zero_grad()
    (losses["loss_actor"] + losses["loss_value"]).backward()
    optim.step()
    behaviour.update_slow_critic()
    print(
        f"imagined {tuple(imagined.shape)}  reward {before:+.3f} -> {after:+.3f}  "
        f"(expert posteriors {expert_reward:+.3f})  "
        f"loss actor {losses['loss_actor']:+.4f}  value {losses['loss_value']:.3f}  "
        f"return {losses['imagined_return']:+.3f}"
    )
    return {
        "imagined_shape": tuple(imagined.shape),
        "imagined_reward_before": before.item(),
        "imagined_reward_after": after.item(),
        "expert_posterior_reward": expert_reward.item(),
        "loss_actor": losses["loss_actor"].item(),
        "loss_value": losses["loss_value"].item(),
        "imagined_return": losses["imagined_return"].item(),
    }


def main(steps: int = 100, disc_steps: int = 30, horizon: int = 8, threads: int | None = 1) -> dict:
    """Run both parts and return their figures.

    Args:
        steps: env steps of each Crafter rollout.
        disc_steps: discriminator updates in part 1 (a third of them in part 2).
        horizon: imagined steps in part 2.
        threads: torch's CPU threads (``None`` leaves them): networks this small run faster
            on one thread than on several that contend for a busy machine's cores.
    """
    if threads:
        torch.set_num_threads(threads)
    env = env_reward(steps, disc_steps)
    expert_data, random_data = env.pop("expert_data"), env.pop("random_data")
    dream = imagined_reward(
        expert_data, random_data, horizon=horizon, disc_steps=max(1, disc_steps // 3)
    )
    return {**env, **dream}


if __name__ == "__main__":
    main()
