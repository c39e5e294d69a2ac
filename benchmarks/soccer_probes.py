"""Probes of why tabular Q-learning does not shoot from arbitrary starts (issue 5).

``benchmarks/soccer_qlearn.py`` finds the greedy robot at 0-2.5 % from arbitrary starts, with
66-93 % of its trials out of time from mission 0.5 on. Each probe here changes one thing against
``qlearn_shoot_lem`` at its recipe defaults, on a probe seed (100 unless ``--seed``), never the
seeds of Table 1, and reports the success and time-out rates per mission level of the starts,
as ``soccer_qlearn.by_mission`` measures them:

- ``base``: the recipe as shipped;
- ``converged``: ``base``'s table refit to convergence on its own replay (fitted Q iteration:
  every stored n-step target recomputed from the current table and averaged per state-action
  pair, 200 sweeps). Is the learner short of updates?
- ``sampled_T`` and ``sampled_long_T``: ``base``'s table played by sampling its Boltzmann
  policy at temperature ``T`` (0.02 and 0.05), with the usual trials of up to 500 primitive
  steps and with trials of up to 5000. Do the loops alone hide goals that a stochastic policy,
  given time, would score?
- ``action_memory``: the state also holds the last primitive taken (319 x 10 states, 10 for "none
  yet"). Does a one-step memory break the loops of the memoryless policy?
- ``wide_camera``: a 75 degree vertical field of view (about 90 degrees across) instead of 45.
  Does seeing ball and goal together more often help?
- ``gamma_095``: gamma 0.95 instead of the paper's 0.8, so that far states differ more in value.

``action_memory`` adds this file's ``LastPrimitive`` through ``algo.state_transforms`` (the
loop appends it to every env of the run and sizes the table from its spec), a probe, not an
option of the recipes; ``wide_camera`` sets ``env.fovy``. All run the grid's reference recipe,
``qlearn_shoot_grid`` (``qlearn_shoot_lem`` before it moved to the ``wide_near`` design).

Writes ``benchmarks/results/soccer_probes.json``.

Usage::

    nice .venv/bin/python benchmarks/soccer_probes.py --jobs 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import tempfile
import time
from pathlib import Path

import torch
from soccer_qlearn import LONG_LIMIT, _common, _compose, _last, by_mission, table_policy
from torchrl.data import Categorical, LazyTensorStorage, ReplayBuffer
from torchrl.envs import ExplorationType, Transform

import reverie.algos.tabular as tabular
import reverie.envs.soccer as soccer
from reverie.pipeline.checkpoint import load_checkpoint

RESULTS = Path(__file__).parent / "results"
RECIPE = "qlearn_shoot_grid"  # the probes were of the grid (qlearn_shoot_lem before issue 12)
TRAINED = {
    "base": [],
    # the loop's seam: a transform on whole actions, which resizes the table with the state
    "action_memory": ["algo.state_transforms=[{_target_:soccer_probes.LastPrimitive}]"],
    "wide_camera": ["env.fovy=75.0"],
    "gamma_095": ["algo.gamma=0.95"],
}
TEMPERATURES = (0.02, 0.05)


class LastPrimitive(Transform):
    """Fold the last primitive into ``discrete_state``: ``state * (A + 1) + last`` (A: none yet).

    It goes after :class:`~reverie.transforms.primitives.RepeatUntilStateChange`, which must
    still see the plain state: the inverse pass hands the env the plain state back.
    """

    def __init__(self, num_actions: int = len(soccer.PRIMITIVES)):
        super().__init__(in_keys=["discrete_state"], out_keys=["discrete_state"])
        self.num_actions = num_actions

    def _inv_call(self, tensordict):
        if "discrete_state" in tensordict.keys():
            state = tensordict.get("discrete_state") // (self.num_actions + 1)
            tensordict.set("discrete_state", state)
        return tensordict

    def _step(self, tensordict, next_tensordict):
        last = tensordict.get("action").to(torch.uint8).argmax(-1)
        state = next_tensordict.get("discrete_state")
        return next_tensordict.set("discrete_state", state * (self.num_actions + 1) + last)

    def _reset(self, tensordict, tensordict_reset):
        state = tensordict_reset.get("discrete_state")
        none = self.num_actions
        return tensordict_reset.set("discrete_state", state * (self.num_actions + 1) + none)

    def transform_observation_spec(self, observation_spec):
        """``discrete_state`` has ``A + 1`` times the states."""
        old = observation_spec["discrete_state"]
        observation_spec["discrete_state"] = Categorical(
            old.space.n * (self.num_actions + 1), shape=old.shape, dtype=old.dtype,
            device=old.device,
        )  # fmt: skip
        return observation_spec


def train_job(job: tuple[str, int, int, int, str]) -> dict:
    """Train one probe of ``TRAINED`` and evaluate its table per mission level."""
    name, seed, actions, episodes, root = job
    torch.set_num_threads(1)
    run = Path(root) / name
    t0 = time.perf_counter()
    overrides = _common(seed, run, episodes) + [
        f"total_frames={actions}",
        f"eval_every={actions}",
        *TRAINED[name],
    ]
    cfg = _compose(RECIPE, overrides)
    tabular.train_qlearn(cfg, run)
    table = load_checkpoint(run)["tables"]["main"]
    out = {"name": name, "seed": seed, "actions": actions, "states": table.shape[0]}
    out["final_mission"] = _last(run, "train/mission")
    out["primitive_steps"] = _last(run, "train/primitive_steps")
    out.update(by_mission(cfg, table_policy(table), None, seed=seed, episodes=episodes))
    out["seconds"] = time.perf_counter() - t0
    return out


def converged(run: Path, *, gamma: float, replay_size: int, sweeps: int = 200) -> torch.Tensor:
    """Fitted Q iteration on the run's replay: the fixed point that endless replay approaches.

    The replay is reopened from the checkpoint as a torchrl ``ReplayBuffer`` of the run's
    ``algo.replay_size``. Pairs never stored keep the run's own values.
    """
    ckpt = load_checkpoint(run)
    table = ckpt["tables"]["main"]
    replay = ReplayBuffer(storage=LazyTensorStorage(replay_size))
    replay.load_state_dict(ckpt["stage_state"]["replay"])
    n = len(replay)
    data = replay[:n]
    state, next_state = data["discrete_state"], data["next", "discrete_state"]
    action = data["action"].to(torch.uint8).argmax(-1)
    reward = data["next", "reward"].reshape(n)
    discount = gamma ** data["steps_to_next_obs"].reshape(n).float()
    discount = discount * (~data["next", "terminated"].reshape(n)).float()
    pair = state * table.shape[1] + action
    count = torch.zeros(table.numel()).index_add_(0, pair, torch.ones(n))
    seen = (count > 0).view_as(table)
    q = table.clone()
    for _ in range(sweeps):
        target = reward + discount * q.max(-1).values[next_state]
        mean = torch.zeros(table.numel()).index_add_(0, pair, target) / count.clamp(min=1)
        q = torch.where(seen, mean.view_as(table), table)
    return q


def main() -> None:
    """Run the probes and write their JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=100, help="the probe seed")
    parser.add_argument("--actions", type=int, default=30000, help="actions per training run")
    parser.add_argument("--episodes", type=int, default=40, help="trials per mission level")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--only", nargs="+", choices=list(TRAINED), default=list(TRAINED), help="trained probes"
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "soccer_probes.json")
    args = parser.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as root:
        jobs = [(name, args.seed, args.actions, args.episodes, root) for name in args.only]
        # one process per probe: the patches of one must not leak into the next
        pool = multiprocessing.get_context("spawn").Pool(args.jobs, maxtasksperchild=1)
        with pool:
            results = {r["name"]: r for r in pool.map(train_job, jobs, chunksize=1)}
        if "base" in args.only:  # the probes on the base run's table
            torch.set_num_threads(1)
            base = Path(root) / "base"
            cfg = _compose(RECIPE, _common(args.seed, base, args.episodes))
            table = converged(
                base, gamma=float(cfg.algo.gamma), replay_size=int(cfg.algo.replay_size)
            )
            results["converged"] = by_mission(
                cfg, table_policy(table), None, seed=args.seed, episodes=args.episodes
            )
            learned = load_checkpoint(base)["tables"]["main"]
            changed = table.argmax(-1) != learned.argmax(-1)
            results["converged"]["changed_actions"] = int(changed.sum())
            for t in TEMPERATURES:
                for limit, label in ((500, "sampled"), (LONG_LIMIT, "sampled_long")):
                    results[f"{label}_{t}"] = by_mission(
                        cfg, table_policy(learned, t), None, seed=args.seed,
                        episodes=args.episodes, exploration=ExplorationType.RANDOM,
                        time_limit=limit,
                    )  # fmt: skip
    out = {
        "seed": args.seed,
        "actions": args.actions,
        "episodes": args.episodes,
        "trained": args.only,
        "recipe": RECIPE,
        "date": time.strftime("%Y-%m-%d"),
        "seconds": time.perf_counter() - t0,
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    for name, r in results.items():
        rates = " / ".join(f"{100 * v:.0f}" for v in r["by_mission"].values())
        outs = " / ".join(f"{100 * v:.0f}" for v in r["timeouts_by_mission"].values())
        print(f"{name:>18}: success {rates} %  (time-outs {outs} %)")
    print(f"{out['seconds']:.0f} s")


if __name__ == "__main__":
    main()
