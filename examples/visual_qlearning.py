"""Vision-based Q-learning for robot soccer (Asada et al.) in a plain TorchRL script.

The soccer env renders the robot's camera; ``ColorBlobs`` finds the ball and the goal in those
pixels by colour, ``DiscretizeState`` turns the blobs into one of 319 discrete states, and
``RepeatUntilStateChange`` repeats each chosen primitive until that state changes. A Q-table,
a plain torch tensor written here, learns by one-step (semi-Markov) Q-learning with
epsilon-greedy exploration, starting from easy missions (Learning from Easy Missions): the ball
starts near the goal and moves away as the robot's success rate rises. Run it with:

    python examples/visual_qlearning.py
"""

from __future__ import annotations

import time

import torch
from torchrl.envs import Compose, TransformedEnv

from reverie.envs import make_env
from reverie.transforms import ColorBlobs, DiscretizeState, RepeatUntilStateChange


def make_soccer(*, mission: float, seed: int, time_limit: int) -> TransformedEnv:
    """The rendered soccer env, seen through colour blobs found in its pixels.

    Args:
        mission: the first episodes' start difficulty (0: ball in front of the goal).
        seed: seed of the start positions.
        time_limit: primitives before an episode is truncated.
    """
    base = make_env(
        "soccer_shoot",
        render=True,
        width=32,  # a small camera: the blob bounds are image fractions, and rendering is cheap
        height=24,
        mission=mission,
        time_limit=time_limit,
        seed=seed,
    )
    return TransformedEnv(
        base,
        Compose(
            # the env also writes geometry-based "blobs"; the learner reads the pixel ones only
            ColorBlobs(out_keys=["pixel_blobs"]),
            DiscretizeState(in_keys=["pixel_blobs"]),
            RepeatUntilStateChange(max_repeats=20, any_keys=["scored"]),
        ),
    )


def main(
    episodes: int = 60,
    block: int = 15,
    *,
    alpha: float = 0.25,
    gamma: float = 0.9,
    epsilon: float = 0.2,
    mission: float = 0.0,
    mission_step: float = 0.1,
    time_limit: int = 150,
    seed: int = 0,
    threads: int | None = 1,
) -> dict:
    """Learn a Q-table from the camera's colour blobs; print the success rate per block.

    Args:
        episodes: episodes to play.
        block: episodes per printed block.
        alpha: Q-learning step size.
        gamma: discount per primitive (an action lasting ``k`` primitives discounts ``gamma^k``).
        epsilon: probability of a random action.
        mission: the starting mission (0: the ball lies before the goal, 1: anywhere).
        mission_step: how far the mission moves on after a block with at least half goals.
        time_limit: primitives before an episode is truncated.
        seed: seed of torch and of the env.
        threads: torch's CPU threads (``None`` leaves them): per-step tensors this small gain
            nothing from several threads, which on a busy machine contend for its cores.

    Returns:
        ``success`` (rate per block), ``missions`` (per block), ``actions`` and ``primitives``
        taken, ``states_visited``, and the learned ``q_table`` (states x 9 primitives).
    """
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    env = make_soccer(mission=mission, seed=seed, time_limit=time_limit)
    n_states = env.transform[1].num_states
    n_actions = env.action_spec.shape[-1]
    q = torch.zeros(n_states, n_actions)
    visited = torch.zeros(n_states, dtype=torch.bool)

    def act(state: int) -> int:
        if torch.rand(()) < epsilon:
            return int(torch.randint(n_actions, ()))
        best = (q[state] == q[state].max()).nonzero().flatten()  # random among ties
        return int(best[torch.randint(len(best), ())])

    success, missions, goals = [], [], 0
    actions = primitives = 0
    start = time.perf_counter()
    td = env.reset()
    for episode in range(1, episodes + 1):
        while True:
            s = int(td["discrete_state"])
            a = act(s)
            td["action"] = env.action_spec.encode(torch.tensor(a))
            td, next_root = env.step_and_maybe_reset(td)
            nxt = td["next"]
            s2, k = int(nxt["discrete_state"]), int(nxt["repeats"])
            reward, terminated = float(nxt["reward"]), bool(nxt["terminated"])
            # semi-Markov Q-learning: the action took k primitives, so it is discounted by
            # gamma^k; a terminal state (a goal, or the ball or robot off the field) has no future
            target = reward + (0.0 if terminated else gamma**k * float(q[s2].max()))
            q[s, a] += alpha * (target - q[s, a])
            visited[s] = visited[s2] = True
            actions, primitives = actions + 1, primitives + k
            done = bool(nxt["done"])
            td = next_root
            if done:
                goals += bool(nxt["scored"])
                break
        if episode % block == 0 or episode == episodes:
            rate = goals / (episode - block * len(success))
            success.append(rate)
            missions.append(env.base_env.mission)
            print(
                f"episodes {episode:4d}  mission {env.base_env.mission:.1f}  success {rate:.2f}  "
                f"actions {actions:5d}  primitives {primitives:6d}  "
                f"states {int(visited.sum()):3d}/{n_states}  {time.perf_counter() - start:.1f}s"
            )
            goals = 0
            if rate >= 0.5:  # Learning from Easy Missions: a harder start once this one works
                env.base_env.set_mission(min(1.0, env.base_env.mission + mission_step))
                td = env.reset()  # the mission applies from the next reset on
    env.close()
    return {
        "success": success,
        "missions": missions,
        "actions": actions,
        "primitives": primitives,
        "states_visited": int(visited.sum()),
        "q_table": q,
    }


if __name__ == "__main__":
    main()
