"""LeanTD3Loss and ForeachSoftUpdate against TorchRL's TD3Loss and SoftUpdate (real reacher)."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate, TD3Loss

from reverie.algos.rig import td3_update
from reverie.envs import make_env
from reverie.losses.td3 import ForeachSoftUpdate, LeanTD3Loss
from reverie.modules.actor_critic import make_goal_actor, make_goal_critic
from reverie.modules.vae import VAE

KEYS = ["latent", ("goal", "latent")]
HIDDEN = 32


@pytest.fixture(scope="module")
def frames():
    """24 real reacher transitions encoded by a small VAE, with prior goals and their rewards."""
    env = make_env("dmc", domain="reacher", task="easy", size=48, seed=0)
    torch.manual_seed(0)
    ro = env.rollout(24, break_when_any_done=False)
    spec = env.full_action_spec["action"]
    env.close()
    vae = VAE(size=48, latent_dim=4, depth=8)
    with torch.no_grad():
        z, z_next = vae.encode(ro["pixels"])[0], vae.encode(ro["next", "pixels"])[0]
    goal = vae.sample_prior(24)
    batch = TensorDict(
        {
            "latent": z,
            ("goal", "latent"): goal,
            "action": ro["action"],
            ("next", "latent"): z_next,
            ("next", "goal", "latent"): goal,
            ("next", "reward"): -(z_next - goal).norm(dim=-1, keepdim=True),
            ("next", "done"): ro["next", "done"],
            ("next", "terminated"): ro["next", "terminated"],
        },
        batch_size=[24],
    )
    return batch, spec


def _pair(spec, **kwargs):
    """A TD3Loss and a LeanTD3Loss with the same weights and targets."""
    torch.manual_seed(0)
    actor = make_goal_actor(spec, KEYS, 8, hidden=HIDDEN)
    critic = make_goal_critic([*KEYS, "action"], 10, hidden=HIDDEN)
    ref = TD3Loss(actor, critic, action_spec=spec, **kwargs)
    lean = LeanTD3Loss(copy.deepcopy(actor), copy.deepcopy(critic), action_spec=spec, **kwargs)
    lean.load_state_dict(ref.state_dict())
    for loss in (ref, lean):
        loss.make_value_estimator(gamma=0.9)
    return ref, lean


def test_losses_and_gradients_equal_td3loss(frames):
    batch, spec = frames
    ref, lean = _pair(spec, policy_noise=0.3, noise_clip=0.4)
    out = {}
    for name, loss in (("ref", ref), ("lean", lean)):
        torch.manual_seed(1)  # the same target-policy noise
        q, meta = loss.value_loss(batch.clone())
        a, _ = loss.actor_loss(batch.clone())
        (q + a).backward()
        grads = {k: p.grad.clone() for k, p in loss.named_parameters() if p.grad is not None}
        out[name] = q, a, meta["target_value"], grads
    (q0, a0, t0, g0), (q1, a1, t1, g1) = out["ref"], out["lean"]
    torch.testing.assert_close(q1, q0)
    torch.testing.assert_close(a1, a0)
    torch.testing.assert_close(t1, t0)
    assert g1.keys() == g0.keys() and len(g0) == 12  # 6 actor and 6 (stacked) critic tensors
    for k in g0:
        assert g1[k].abs().sum() > 0, k
        torch.testing.assert_close(g1[k], g0[k], atol=1e-6, rtol=1e-5)
    # a different noise draw gives a different target: the noise is really applied
    torch.manual_seed(2)
    assert not torch.allclose(lean.value_loss(batch.clone())[1]["target_value"], t1)


def test_lean_updates_reach_the_same_parameters(frames):
    """Eight td3_update steps: TD3Loss + SoftUpdate + Adam against the lean path + fused Adam."""
    batch, spec = frames
    ref, lean = _pair(spec)
    runs = []
    for loss, soft, adam in ((ref, SoftUpdate, {}), (lean, ForeachSoftUpdate, {"fused": True})):
        target = soft(loss, tau=0.05)
        actor_optim = torch.optim.Adam(loss.actor_network_params.values(True, True), **adam)
        critic_optim = torch.optim.Adam(loss.qvalue_network_params.values(True, True), **adam)
        torch.manual_seed(3)
        losses = []
        for step in range(8):
            update_actor = step % 2 == 0
            q, a = td3_update(loss, batch, critic_optim, actor_optim if update_actor else None)
            losses.append((q, a))
            if update_actor:
                target.step()
        runs.append((losses, loss.state_dict()))
    (ref_losses, ref_state), (lean_losses, lean_state) = runs
    for (q0, a0), (q1, a1) in zip(ref_losses, lean_losses):
        assert q1 == pytest.approx(q0, rel=1e-4, abs=1e-6)
        assert (a0 is None) == (a1 is None) and (a0 is None or a1 == pytest.approx(a0, rel=1e-4))
    start = _pair(spec)[0].state_dict()
    for key, value in ref_state.items():
        torch.testing.assert_close(lean_state[key], value, atol=1e-5, rtol=1e-4)
        if key.endswith("weight"):  # every weight, live or target, has moved
            assert not torch.allclose(value, start[key]), key


def test_forward_and_renamed_keys(frames):
    batch, spec = frames
    ref, lean = _pair(spec)
    torch.manual_seed(4)
    expected = ref(batch.clone())
    torch.manual_seed(4)
    out = lean(batch.clone())
    for key in ("loss_qvalue", "loss_actor", "target_value", "pred_value"):
        torch.testing.assert_close(out[key], expected[key])
    assert out["state_action_value_actor"].shape == (24,)  # the first critic only
    # the reward is read through the loss's keys, not a literal
    renamed = batch.clone()
    renamed["next", "r"] = renamed["next"].pop("reward")
    lean.set_keys(reward="r")
    torch.manual_seed(4)
    torch.testing.assert_close(lean.value_loss(renamed)[0], expected["loss_qvalue"])


def test_targets_move_only_with_the_soft_update(frames):
    batch, spec = frames
    _, lean = _pair(spec)
    target = ForeachSoftUpdate(lean, tau=0.5)
    before = lean.target_qvalue_network_params.clone()
    optim = torch.optim.Adam(lean.qvalue_network_params.values(True, True))
    td3_update(lean, batch, optim, None)
    assert (lean.target_qvalue_network_params == before).all()
    target.step()
    live = lean.qvalue_network_params.detach()
    torch.testing.assert_close(lean.target_qvalue_network_params, (before + live) / 2)
    assert not (lean.target_qvalue_network_params == before).all()


def test_rejects_other_networks(frames):
    _, spec = frames
    from torchrl.modules import MLP, ValueOperator

    actor = make_goal_actor(spec, KEYS, 8, hidden=HIDDEN)
    plain = ValueOperator(MLP(in_features=10, out_features=1), in_keys=[*KEYS, "action"])
    with pytest.raises(TypeError, match="make_goal_critic"):
        LeanTD3Loss(actor, plain, action_spec=spec)
