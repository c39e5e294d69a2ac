"""How well the soccer task can be done with the true state: a scripted controller's success.

The controller reads the env's ``state`` (true positions, which the learners never see). It
aims at a point behind the ball on the line from the goal's centre, drives there, and pushes
once it is behind the ball and in line; it turns on the spot when the target is far off its
heading. Each start is one trial, ending at a goal, off the field or at the env's time limit.
It bounds from below what a learner on the camera could reach in this env, and it tells
failures the env causes (a ball that starts by a line) from failures of the learner.

Usage::

    .venv/bin/python benchmarks/soccer_oracle.py --trials 200
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import torch

from reverie.envs.soccer import FIELD_HALF_LENGTH, FIELD_HALF_WIDTH, SoccerShootEnv
from reverie.envs.soccer_controller import AIM, shoot_action

# the controller lives in the package, beside the env
act = shoot_action
__all__ = ["AIM", "act", "run"]


def run(mission: float, trials: int, seed: int) -> dict[str, int]:
    """Play ``trials`` trials from the starts of ``mission``; count how each one ended."""
    env = SoccerShootEnv(render=False, mission=mission, seed=seed)
    ends: Counter = Counter()
    for _ in range(trials):
        td = env.reset()
        while True:
            action = env.action_spec.encode(torch.tensor(act(td["state"].numpy())))
            td = env.step(td.set("action", action))["next"]
            if td["done"].item():
                break
        s = td["state"].numpy()
        if td["scored"].item():
            ends["goal"] += 1
        elif td["truncated"].item():
            ends["timeout"] += 1
        elif abs(s[0]) > FIELD_HALF_LENGTH or abs(s[1]) > FIELD_HALF_WIDTH:
            ends["robot_out"] += 1
        else:
            ends["ball_out"] += 1
    env.close()
    return dict(ends)


def main() -> None:
    """Run the missions and print the counts as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--missions", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = {str(m): run(m, args.trials, args.seed) for m in args.missions}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
