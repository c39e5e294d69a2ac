"""Throughput of the rig_reacher training phase: the pre-cache path against the latent cache.

Builds the recipe's env (dmc reacher 48 px with goal images, VAEEncode, LatentGoalSampler,
LatentDistanceReward), its TD3 agent and its relabeling buffer as ``train_rig`` does, fills the
buffer with exploration frames, then runs the training phase (collect a batch, extend the
buffer, TD3 updates, a VAE fine-tuning round every ``vae_every`` frames) twice in one process:

- ``before``: no latent cache (every sampled image re-encoded) at 0.2 updates per env step, the
  recipe as it was (10 updates per 50-step batch, ``rb.sample()``, TD3Loss.forward, SoftUpdate
  and Adam);
- ``after``: ``train_rig``'s path at ``algo.utd`` (default 1): the latent cache (bulk refresh
  after each VAE round), batches gathered without their images (``sample_columns``) and the
  learner of ``build_td3`` (LeanTD3Loss, ForeachSoftUpdate, fused Adam) through ``td3_update``.

It prints env steps/s of each phase, their ratio, and the parts (collection, sampling with
relabeling, TD3 loss and step, VAE rounds with the cache refresh), and can write them as JSON.

    python benchmarks/rig_throughput.py --threads 1 --frames 4000
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import torch

from reverie.pipeline import builders
from reverie.pipeline.cli import compose_run_config


def build(cfg, new: bool, scratch: str):
    """The recipe's env, collector policy, TD3 parts, VAE and relabeling buffer.

    ``new``: ``train_rig``'s learner (``build_td3``: LeanTD3Loss, ForeachSoftUpdate, fused Adam)
    and the latent cache; otherwise TD3Loss, SoftUpdate and Adam as the recipe had them, and no
    cache.
    """
    from tensordict.nn import TensorDictSequential
    from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
    from torchrl.modules import AdditiveGaussianModule
    from torchrl.objectives import SoftUpdate, TD3Loss

    from reverie.algos.rig import LATENT_VERSION, build_rig_agent, build_td3, build_vae
    from reverie.losses.vae import VAELoss
    from reverie.modules.actor_critic import make_goal_actor, make_goal_critic
    from reverie.transforms.goals import GoalRelabel

    algo = cfg.algo
    torch.manual_seed(0)
    vae = build_vae(cfg)
    env, keys, _ = build_rig_agent(cfg, vae, seed=0, eval_mode=False)
    spec = env.full_action_spec["action"]
    if new:
        td3 = build_td3(algo, env, keys)
        actor, loss, target = td3.actor, td3.loss, td3.target
        actor_optim, critic_optim = td3.actor_optim, td3.critic_optim
    else:
        dims = sum(env.observation_spec[k].shape[-1] for k in keys)
        actor = make_goal_actor(spec, keys, dims, hidden=algo.hidden)
        critic = make_goal_critic([*keys, "action"], dims + spec.shape[-1], hidden=algo.hidden)
        actor(env.fake_tensordict())
        loss = TD3Loss(actor, critic, action_spec=spec)
        loss.make_value_estimator(gamma=algo.gamma)
        target = SoftUpdate(loss, tau=algo.tau)
        actor_optim = torch.optim.Adam(loss.actor_network_params.values(True, True))
        critic_optim = torch.optim.Adam(loss.qvalue_network_params.values(True, True))
    noise = AdditiveGaussianModule(spec, sigma_init=0.2, sigma_end=0.2, annealing_num_steps=1)
    policy = TensorDictSequential(actor, noise)
    parts = {
        "loss": loss,
        "target": target,
        "actor_optim": actor_optim,
        "critic_optim": critic_optim,
        "vae": vae,
        "vae_loss": VAELoss(vae, beta=algo.beta),
        "vae_optim": vae.track(builders.make_optimizer(algo.vae_optim, vae.parameters())),
    }
    rb = TensorDictReplayBuffer(
        storage=LazyMemmapStorage(100_000, scratch_dir=scratch), batch_size=algo.batch_size
    )
    relabel = GoalRelabel(vae, fractions=list(algo.relabel), cache=new, version_key=LATENT_VERSION)
    rb.append_transform(relabel)
    relabel.attach(rb)
    parts["batch_keys"] = list(dict.fromkeys([*loss.in_keys, *relabel.batch_keys]))
    return env, policy, rb, relabel, parts


def phase(cfg, *, new: bool, utd: float, fill: int, frames: int, scratch: str) -> dict:
    """Fill the buffer, then time ``frames`` env steps of the training phase."""
    from reverie.algos.rig import GOAL_PIXELS, sample_columns, td3_update
    from reverie.pipeline import builders
    from reverie.pipeline.runs import crossed

    algo = cfg.algo
    env, policy, rb, relabel, p = build(cfg, new, scratch)
    collector = builders.make_collector(
        cfg.collector, [lambda: env], policy, total_frames=fill + frames, seed=0
    )
    clock = {"collect": 0.0, "sample": 0.0, "td3": 0.0, "vae": 0.0}
    done, owed, updates, vae_rounds = 0, 0.0, 0, 0
    timing, load_start = False, os.getloadavg()[0]
    t = time.perf_counter()
    for data in collector:
        clock["collect"] += time.perf_counter() - t if timing else 0.0
        data = data.reshape(-1)
        # today's buffer kept the env's goal images; the new path drops them as train_rig does
        rb.extend(data.exclude(*GOAL_PIXELS) if new else data)
        before, done = done, done + data.numel()
        if done <= fill:
            if done == fill:  # the pretrained VAE the training phase starts from
                vae_round(rb, p, algo, 200)
                relabel.refresh()
                timing, relabel.encoded = True, 0
                load_start = os.getloadavg()[0]
            t = time.perf_counter()
            continue
        if crossed(before - fill, done - fill, algo.vae_every):
            s = time.perf_counter()
            vae_round(rb, p, algo, algo.vae_steps)
            relabel.refresh()
            clock["vae"] += time.perf_counter() - s
            vae_rounds += 1
        owed += utd * data.numel()
        for _ in range(int(owed)):
            s = time.perf_counter()
            # the new path reads only the batch's keys (no images); the old one, every entry
            batch = sample_columns(rb, p["batch_keys"]) if new else rb.sample()
            clock["sample"] += time.perf_counter() - s
            s = time.perf_counter()
            if new:  # train_rig's update
                update_actor = updates % algo.policy_delay == 0
                actor_optim = p["actor_optim"] if update_actor else None
                td3_update(p["loss"], batch, p["critic_optim"], actor_optim)
                if update_actor:
                    p["target"].step()
            else:
                td3_step(p, batch, updates, algo.policy_delay)
            clock["td3"] += time.perf_counter() - s
            updates += 1
        owed -= int(owed)
        t = time.perf_counter()
    collector.shutdown()
    total = sum(clock.values())
    return {
        "new": new,
        "utd": utd,
        "env_steps": frames,
        "updates": updates,
        "vae_rounds": vae_rounds,
        "env_steps_per_s": frames / total,
        "updates_per_s": updates / total,
        "collect_steps_per_s": frames / clock["collect"],
        "ms_per_sample": 1000 * clock["sample"] / max(updates, 1),
        "ms_per_td3_step": 1000 * clock["td3"] / max(updates, 1),
        "s_per_vae_round": clock["vae"] / max(vae_rounds, 1),
        "images_encoded_per_update": relabel.encoded / max(updates, 1),
        "seconds": total,
        # other jobs share the machine: the 1-minute load average as the timed part began, ended
        "load_average": [load_start, os.getloadavg()[0]],
    }


def vae_round(rb, p, algo, steps: int) -> None:
    """``steps`` VAE updates on stored images, as ``train_rig`` fine-tunes."""
    for _ in range(steps):
        idx = torch.randint(len(rb), (algo.vae_batch_size,))
        out = p["vae_loss"](rb.storage[idx].select("pixels"))
        p["vae_optim"].zero_grad()
        out["loss_vae"].backward()
        p["vae_optim"].step()


def td3_step(p, batch, updates: int, policy_delay: int) -> None:
    """One TD3 update as ``train_rig`` ran it before: TD3Loss.forward, both losses each step."""
    out = p["loss"](batch)
    update_actor = updates % policy_delay == 0
    total = out["loss_qvalue"] + (out["loss_actor"] if update_actor else 0.0)
    p["critic_optim"].zero_grad()
    p["actor_optim"].zero_grad()
    total.backward()
    p["critic_optim"].step()
    if update_actor:
        p["actor_optim"].step()
        p["target"].step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--fill", type=int, default=2000, help="exploration frames first")
    parser.add_argument("--frames", type=int, default=4000, help="timed training-phase frames")
    parser.add_argument("--utd", type=float, default=1.0, help="updates per env step, after")
    parser.add_argument("--json", default=None, help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = compose_run_config(["recipe=rig_reacher"])
    runs = {}
    for name, new, utd in (("before", False, 0.2), ("after", True, args.utd)):
        with tempfile.TemporaryDirectory() as tmp:
            kw = {"fill": args.fill, "frames": args.frames, "scratch": tmp}
            runs[name] = phase(cfg, new=new, utd=utd, **kw)
    ratio = runs["after"]["env_steps_per_s"] / runs["before"]["env_steps_per_s"]
    updates_ratio = runs["after"]["updates_per_s"] / runs["before"]["updates_per_s"]
    print(f"threads={args.threads} fill={args.fill} timed frames={args.frames} per phase")
    print(f"| | before: no cache, 0.2 updates/step | after: cache, utd {args.utd:g} |")
    print("|---|---|---|")
    rows = [
        ("training phase, env steps/s", "env_steps_per_s", "{:.0f}"),
        ("TD3 updates/s (within the phase)", "updates_per_s", "{:.1f}"),
        ("collection alone, env steps/s", "collect_steps_per_s", "{:.0f}"),
        ("sample + relabel, ms per batch", "ms_per_sample", "{:.1f}"),
        ("TD3 loss + backward + step, ms", "ms_per_td3_step", "{:.1f}"),
        ("VAE round (+ cache refresh), s", "s_per_vae_round", "{:.2f}"),
        ("images encoded per update", "images_encoded_per_update", "{:.1f}"),
    ]
    for label, key, fmt in rows:
        before, after = (fmt.format(runs[n][key]) for n in ("before", "after"))
        print(f"| {label} | {before} | {after} |")
    print(f"ratio after/before: env steps/s {ratio:.2f}x, updates/s {updates_ratio:.2f}x")
    for name in ("before", "after"):
        start, end = runs[name]["load_average"]
        print(f"load average while timing {name}: {start:.1f} at the start, {end:.1f} at the end")
    if args.json:
        out = {
            "command": " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
            "date": str(date.today()),
            "machine": f"{os.cpu_count()}-core {platform.machine()} CPU, "
            f"{'a GPU (unused)' if torch.cuda.is_available() else 'no GPU'}, "
            f"{torch.get_num_threads()} torch thread(s)",
            "runs": runs,
            "ratio_env_steps_per_s": ratio,
            "ratio_updates_per_s": updates_ratio,
        }
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
