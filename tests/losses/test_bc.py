from __future__ import annotations

import torch
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.objectives import BCLoss

from reverie.data.demos import record_demos
from reverie.envs.crafter import CrafterEnv
from reverie.modules.encoders import make_pixel_policy


def test_bc_on_wood_demonstrations_learns_the_expert_actions(tmp_path):
    demos = record_demos("wood", 2, tmp_path / "d", size=32, length=40, seed=0)
    env = CrafterEnv(size=32, length=40, seed=0)
    torch.manual_seed(0)
    policy = make_pixel_policy(env.action_spec, size=32, depth=8, hidden=32)
    loss = BCLoss(policy)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    batch = demos.select("pixels", "action").to_tensordict()
    # torchrl's OneHotCategorical scores float one-hots; the env's are bool
    batch.set("action", batch["action"].float())
    first = loss(batch)["loss_bc"].item()
    for _ in range(150):
        out = loss(batch)
        opt.zero_grad()
        out["loss_bc"].backward()
        opt.step()
    assert out["loss_bc"].item() < 0.5 * first
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        acted = policy(batch.exclude("action").clone())["action"]
    agree = (acted.long().argmax(-1) == batch["action"].long().argmax(-1)).float().mean()
    assert agree > 0.8
    td = env.rollout(5, policy)
    assert td["action"].sum(-1).eq(1).all()
