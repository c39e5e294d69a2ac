"""Helpers shared by the env tests."""

from __future__ import annotations

import torch
from torchrl.envs.utils import step_mdp


def rollout_frames(env, actions):
    """Pixels of the reset and of one step per action."""
    td = env.reset()
    frames = [td["pixels"]]
    for action in actions:
        td["action"] = action
        td = env.step(td)
        frames.append(td["next", "pixels"])
        td = step_mdp(td)
    return torch.stack(frames)


def random_actions(env, n, seed=0):
    """``n`` seeded uniform actions inside the env's bounded action spec."""
    gen = torch.Generator().manual_seed(seed)
    spec = env.action_spec
    return spec.low + (spec.high - spec.low) * torch.rand((n, *spec.shape), generator=gen)
