"""Soccer learners on the camera state: Q-learning, Dyna-Q, Sarsa(lambda), a policy gradient.

The Q-learning recipe converges to values whose greedy policy cycles on the aliased camera
state (BENCHMARKS.md, "what a value learner converges to"). The POMDP literature names two
kinds of learner for memoryless policies on such states, and this benchmark measures both on
the recipe's design (``wide_near``, the ball kept in, the paper's trials), from the same
demonstrations and curriculum, beside the paper's update and the model-based option the issue
names:

- ``q_learning``: the paper's one-step Q-learning, epsilon-greedy, each decision's value moved
  towards ``gamma ** gap * max_a Q(next, a)`` (the reward at a trial's end);
- ``dyna_q``: the same real updates plus Dyna-Q's planning (Sutton, 1990). A tabular model
  counts each (state, action)'s observed outcomes (the next state and the primitives to it, or
  the trial's end and its reward); after each trial, ``--plan-per-decision`` backups per
  decision it played, each on a (state, action) drawn uniformly from those seen, set the
  value to its expected target under the counted outcomes;
- ``sarsa_lambda``: on-policy Sarsa(lambda) with epsilon-greedy actions (Loch and Singh, 1998,
  found it the best of the value learners for memoryless policies). After each trial every
  decision's value moves towards its lambda-return, computed backwards over the trial: the
  value of the action actually taken next, not the maximum over an aliased state's actions;
- ``policy_gradient``: a softmax table of preferences learned by REINFORCE with a per-state
  mean return as baseline (Williams, 1992): it improves the policy's own return and never
  ranks actions by values, so a cycle that wastes a trial loses probability directly.

Each decision is one primitive, repeated until the discrete state changes, as
``RepeatUntilStateChange`` plays a learner's action; a trial pays 1 for a goal, ``-failure``
when it ends otherwise, 0 at the time limit, discounted by ``--gamma`` per primitive. Both
start from ``--demo-trials`` trials of the true-state controller from missions drawn from 0 to
1 (the recipe's demonstrations): Sarsa learns from them as from its own trials, the policy
gradient starts from their label shares. Learning from Easy Missions: trials start at the
current mission level (or, a third of the time, below it), and the level rises by
``--lem-step`` once ``--lem-threshold`` of the last ``--lem-window`` trials at it scored.

The trials run on the ceiling check's rendering-free player (``soccer_ceiling.Player``), so
the budget is counted in primitives: ``--primitives`` per seed (the issue allows 5M). The
learned table is then played from arbitrary starts (mission 1) on the ceiling check's
evaluation starts, greedily and sampled (epsilon-greedy at the training epsilon, or the
softmax), ``--trials`` trials each. The greedy trials also say where they stall
(:func:`stalls`): what is in view when a trial times out, how near the robot is to the ball, how
many states its last 20 decisions visit, and how often its decisions are the true-state
controller's.

Usage::

    nice .venv/bin/python benchmarks/soccer_direct.py --learners q_learning dyna_q \
        --seeds 0 1 2 --primitives 4000000 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from collections import Counter, deque
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import soccer_ceiling as ceiling
import torch

from reverie.transforms import DiscretizeState

RESULTS = Path(__file__).parent / "results" / "soccer_direct.json"
LEARNERS = ("q_learning", "dyna_q", "sarsa_lambda", "policy_gradient")
#: The recipe's design and trials: ``wide_near``, the ball kept in (``qlearn_shoot_lem``).
DESIGN = ("wide_near", ["keep_ball_in=true"])
BELOW = 1 / 3  # share of training trials that start below the current mission level
STALL_TAIL = 20  # decisions at a time-out's end whose distinct states are counted


@dataclass
class Settings:
    """One learner's settings (the command line's, per seed)."""

    learner: str
    seed: int
    primitives: int
    gamma: float = 0.99
    failure: float = 1.0
    demo_trials: int = 200
    lem_threshold: float = 0.5
    lem_step: float = 0.1
    lem_window: int = 50
    trials: int = 200
    # q_learning, dyna_q and sarsa_lambda
    alpha: float = 0.1
    lam: float = 0.9
    epsilon: float = 0.1
    # dyna_q
    plan_per_decision: int = 5
    # policy_gradient
    lr: float = 1.0
    init_scale: float = 2.0


class Decisions:
    """Plays trials one decision per discrete state entered, and keeps them.

    ``pick(state)`` gives the primitive when the robot enters a state; it is repeated until the
    state changes. :meth:`play` returns the decisions ``(state, action, primitive index)``,
    how the trial ended and its length in primitives.
    """

    def __init__(self, player: ceiling.Player):
        self.player = player

    def play(self, pick) -> tuple[list[tuple[int, int, int]], str, int]:
        """One trial of ``pick``'s decisions; see the class docstring."""
        made: list[tuple[int, int, int]] = []
        now = {"state": -1, "action": 0, "t": 0}

        def choose(s, true):
            if s != now["state"]:
                now["state"] = s
                now["action"] = pick(s, true)
                made.append((s, now["action"], now["t"]))
            now["t"] += 1
            return now["action"]

        end = self.player.trial(choose)
        return made, end, now["t"]


def outcome(end: str, failure: float) -> float:
    """A trial's reward: 1 for a goal, 0 at the time limit, ``-failure`` for any other end."""
    if end == "goal":
        return 1.0
    return 0.0 if end == "timeout" else -failure


def lambda_returns(
    q_taken: np.ndarray, gaps: np.ndarray, reward: float, gamma: float, lam: float
) -> np.ndarray:
    """Sarsa's lambda-returns of one trial's decisions, computed backwards.

    Args:
        q_taken: the value of each decision's (state, action) before the update.
        gaps: primitives from each decision to the next one (to the end for the last).
        reward: the trial's reward, paid at its end.
        gamma: discount per primitive.
        lam: lambda; 1 gives Monte Carlo returns, 0 one-step Sarsa.

    Returns:
        ``G[i] = d_i * ((1 - lam) * q_taken[i + 1] + lam * G[i + 1])`` with ``d_i =
        gamma ** gaps[i]``, and ``G[-1] = d * reward``.

    Example:
        >>> lambda_returns(np.array([0.0, 0.5]), np.array([1, 1]), 1.0, 1.0, 0.5).tolist()
        [0.75, 1.0]
    """
    out = np.empty(len(q_taken))
    ahead = reward
    for i in range(len(q_taken) - 1, -1, -1):
        d = gamma ** gaps[i]
        if i == len(q_taken) - 1:
            out[i] = d * reward
        else:
            out[i] = d * ((1.0 - lam) * q_taken[i + 1] + lam * ahead)
        ahead = out[i]
    return out


class EpsilonGreedy:
    """A table of action values played epsilon-greedily: the value learners' common part."""

    def __init__(self, n: int, k: int, s: Settings, rng: np.random.Generator):
        self.q, self.s, self.rng, self.k = np.zeros((n, k)), s, rng, k

    def pick(self, state: int, _true=None) -> int:
        """Epsilon-greedy on the table, ties broken at random."""
        if self.rng.random() < self.s.epsilon:
            return int(self.rng.integers(self.k))
        row = self.q[state]
        return int(self.rng.choice(np.flatnonzero(row == row.max())))

    def greedy(self) -> np.ndarray:
        """The greedy table."""
        return self.q.argmax(1)


class SarsaLambda(EpsilonGreedy):
    """Tabular on-policy Sarsa(lambda), epsilon-greedy, updated after each trial."""

    def learn(self, made, end: str, length: int) -> None:
        """Move every decision's value towards its lambda-return."""
        if not made:
            return
        states, actions, t = (np.array(v) for v in zip(*made))
        gaps = np.diff(np.append(t, length))
        targets = lambda_returns(
            self.q[states, actions], gaps, outcome(end, self.s.failure), self.s.gamma, self.s.lam
        )
        for s, a, g in zip(states, actions, targets):  # in order: a state seen twice moves twice
            self.q[s, a] += self.s.alpha * (g - self.q[s, a])


class QLearning(EpsilonGreedy):
    """Tabular one-step Q-learning, epsilon-greedy, updated after each trial in play order."""

    def steps(self, made, end: str, length: int):
        """Each decision's ``(state, action, next state or -1 at the end, discount, reward)``."""
        reward = outcome(end, self.s.failure)
        for i, (s, a, t) in enumerate(made):
            last = i == len(made) - 1
            gap = (length if last else made[i + 1][2]) - t
            yield s, a, -1 if last else made[i + 1][0], self.s.gamma**gap, reward if last else 0.0

    def learn(self, made, end: str, length: int) -> None:
        """Move each decision's value towards its one-step target, in the order played."""
        self.update(list(self.steps(made, end, length)))

    def update(self, steps: list[tuple]) -> None:
        """The one-step updates of :meth:`steps`' rows, in order."""
        for s, a, nxt, d, r in steps:
            target = d * (r if nxt < 0 else self.q[nxt].max())
            self.q[s, a] += self.s.alpha * (target - self.q[s, a])


class DynaQ(QLearning):
    """Q-learning plus Dyna-Q's planning on a counted tabular model of the outcomes.

    The model keeps, per (state, action), how often each outcome ``(next state or -1,
    discount, reward)`` followed it. A planning backup sets a pair's value to the expected
    target over its outcomes: the value a learner converges to that replays the same data
    without end, on the model that treats the camera state as Markov.
    """

    def __init__(self, n: int, k: int, s: Settings, rng: np.random.Generator):
        super().__init__(n, k, s, rng)
        self.model: dict[tuple[int, int], Counter] = {}
        self.pairs: list[tuple[int, int]] = []
        self.backups = 0

    def backup(self, pair: tuple[int, int]) -> None:
        """Set ``pair``'s value to its expected target under the model."""
        outcomes = self.model[pair]
        total = sum(outcomes.values())
        target = sum(
            c * d * (r if nxt < 0 else self.q[nxt].max()) for (nxt, d, r), c in outcomes.items()
        )
        self.q[pair] = target / total
        self.backups += 1

    def learn(self, made, end: str, length: int) -> None:
        """The real updates, then ``plan_per_decision`` backups per decision of the trial."""
        steps = list(self.steps(made, end, length))
        for s, a, nxt, d, r in steps:
            pair = (s, a)
            if pair not in self.model:
                self.model[pair] = Counter()
                self.pairs.append(pair)
            self.model[pair][(nxt, d, r)] += 1
        self.update(steps)
        drawn = self.rng.integers(len(self.pairs), size=self.s.plan_per_decision * len(steps))
        for i in drawn:
            self.backup(self.pairs[i])


class PolicyGradient:
    """A tabular softmax policy learned by REINFORCE with a per-state mean-return baseline."""

    def __init__(self, n: int, k: int, s: Settings, rng: np.random.Generator):
        self.prefs, self.s, self.rng, self.k = np.zeros((n, k)), s, rng, k
        self.baseline, self.seen = np.zeros(n), np.zeros(n)

    def probs(self, state: int) -> np.ndarray:
        """The softmax of the state's preferences."""
        z = self.prefs[state]
        p = np.exp(z - z.max())
        return p / p.sum()

    def pick(self, state: int, _true=None) -> int:
        """Sample the softmax."""
        return int(self.rng.choice(self.k, p=self.probs(state)))

    def start_from(self, labels: np.ndarray) -> None:
        """Set the preferences to ``init_scale`` times each state's share of the labels."""
        self.prefs = self.s.init_scale * labels / np.maximum(labels.sum(1, keepdims=True), 1)

    def learn(self, made, end: str, length: int) -> None:
        """REINFORCE: each decision's log-probability moves by its return minus the baseline."""
        reward = outcome(end, self.s.failure)
        for s, a, t in made:
            ret = reward * self.s.gamma ** (length - t)
            advantage = ret - self.baseline[s]  # against the baseline before this return
            grad = -self.probs(s) * advantage
            grad[a] += advantage
            self.prefs[s] += self.s.lr * grad
            self.seen[s] += 1
            self.baseline[s] += advantage / min(self.seen[s], 50.0)

    def greedy(self) -> np.ndarray:
        """The most probable primitive per state."""
        return self.prefs.argmax(1)


def stalls(states: DiscretizeState, kinds: int, trials: list[dict]) -> dict:
    """Where the time-outs of ``trials`` stall, and how often decisions are the controller's.

    Each trial is ``{"end", "states", "agree", "ball_distance"}``: its end, the discrete state
    of each decision, how many decisions were the true-state controller's primitive, and the
    robot's distance to the ball (m) at its last decision.

    Returns:
        ``in_view``: how many time-outs ended with the ball and the goal in view (``both``),
        one of them, or ``neither``; ``ball_distance_m``: their median robot-ball distance;
        ``tail_states``: the median number of distinct states in their last
        :data:`STALL_TAIL` decisions; ``agreement``: the share of all decisions that were the
        controller's.
    """
    in_view: Counter = Counter()
    timeouts = [t for t in trials if t["end"] == "timeout"]
    for t in timeouts:
        seen = {
            o: sub[0] not in ("lost", "occluded")
            for o, sub in states.decode(t["states"][-1] // kinds).items()
            if o in ("ball", "goal")
        }
        kind = {(True, True): "both", (True, False): "ball", (False, True): "goal"}
        in_view[kind.get((seen["ball"], seen["goal"]), "neither")] += 1
    decisions = sum(len(t["states"]) for t in trials)

    def median(values):
        return float(np.median(values)) if values else None

    return {
        "timeouts": len(timeouts),
        "in_view": dict(in_view),
        "ball_distance_m": median([t["ball_distance"] for t in timeouts]),
        "tail_states": median([len(set(t["states"][-STALL_TAIL:])) for t in timeouts]),
        "agreement": sum(t["agree"] for t in trials) / max(decisions, 1),
    }


KINDS = {
    "q_learning": QLearning,
    "dyna_q": DynaQ,
    "sarsa_lambda": SarsaLambda,
    "policy_gradient": PolicyGradient,
}


def evaluate(design: dict, pick, *, seed: int, trials: int, diagnose: bool = False) -> dict:
    """``trials`` trials of ``pick`` from arbitrary starts: success (%) and how they ended.

    With ``diagnose``, ``stalls`` says where the time-outs stall (:func:`stalls`).
    """
    player = ceiling.Player(design, seed)
    ends, played = Counter(), []
    for _ in range(trials):
        trial = {"agree": 0, "true": None}

        def watched(s, true, trial=trial):
            a = pick(s, true)
            trial["agree"] += a == ceiling.oracle(s, true)
            trial["true"] = true
            return a

        made, end, _ = Decisions(player).play(watched if diagnose else pick)
        ends[end] += 1
        if diagnose:
            true = trial.pop("true")
            trial.update(
                end=end,
                states=[s for s, _, _ in made],
                ball_distance=float(np.hypot(*(true[3:5] - true[:2]))),
            )
            played.append(trial)
    out = {"success": 100.0 * ends["goal"] / trials, "ends": dict(ends)}
    if diagnose:
        out["stalls"] = stalls(player.states, player.kinds, played)
    player.env.close()
    return out


def train(s: Settings) -> dict:
    """Train one learner on one seed from demonstrations and the curriculum; evaluate it."""
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    design = {**ceiling.design_of(DESIGN[0], DESIGN[1], []), "memory": "none"}
    player = ceiling.Player(design, 100 + s.seed)
    rng = np.random.default_rng(s.seed)
    n, k = player.num_states, len(ceiling.PRIMITIVES)
    learner = KINDS[s.learner](n, k, s, rng)
    play = Decisions(player).play
    # demonstrations: the true-state controller from missions drawn from 0 to 1
    labels, demo_primitives = np.zeros((n, k)), 0
    for _ in range(s.demo_trials):
        player.base.set_mission(float(rng.uniform(0.0, 1.0)))
        made, end, length = play(ceiling.oracle)
        demo_primitives += length
        for state, action, _ in made:
            labels[state, action] += 1
        if s.learner != "policy_gradient":
            learner.learn(made, end, length)
    if s.learner == "policy_gradient":
        learner.start_from(labels)
    level, recent, primitives, trials, curve = 0.0, deque(maxlen=s.lem_window), 0, 0, []
    while primitives < s.primitives:
        mission = level if rng.random() >= BELOW else float(rng.uniform(0.0, level))
        player.base.set_mission(mission)
        made, end, length = play(learner.pick)
        learner.learn(made, end, length)
        primitives, trials = primitives + length, trials + 1
        if mission == level:
            recent.append(end == "goal")
            full = len(recent) == s.lem_window
            if full and np.mean(recent) >= s.lem_threshold and level < 1.0:
                level = min(1.0, round(level + s.lem_step, 6))
                recent.clear()
        if trials % 500 == 0:
            curve.append([primitives, level, float(np.mean(recent)) if recent else 0.0])
    table = learner.greedy()
    eval_seed = 10_000 + s.seed  # the ceiling check's evaluation starts
    greedy = evaluate(
        design, lambda st, _: int(table[st]), seed=eval_seed, trials=s.trials, diagnose=True
    )
    sampled = evaluate(design, learner.pick, seed=eval_seed, trials=s.trials)
    return {
        "settings": asdict(s),
        "primitives": primitives,
        "demo_primitives": demo_primitives,
        "trials": trials,
        "level": level,
        "greedy": greedy,
        "sampled": sampled,
        "curve": curve,
        "backups": getattr(learner, "backups", 0),
        "seconds": time.perf_counter() - t0,
    }


def record(out_path: Path, row: dict, command: str) -> None:
    """Merge one finished run into the results file (written after every seed)."""
    out = json.loads(out_path.read_text()) if out_path.exists() else {}
    out.update(
        command=command,
        date=time.strftime("%Y-%m-%d"),
        machine=f"{ceiling.MACHINE} ({platform.machine()})",
    )
    s = row["settings"]
    runs = out.setdefault("runs", {}).setdefault(s["learner"], {})
    runs[str(s["seed"])] = row
    out["budget"] = {
        "primitives_per_seed": max(
            r["primitives"] for rs in out["runs"].values() for r in rs.values()
        ),
        "demo_trials": s["demo_trials"],
        "design": f"{DESIGN[0]} with {' '.join(DESIGN[1])}",
        "evaluation": f"{s['trials']} trials from arbitrary starts (mission 1) per seed",
    }
    out["summary"] = {
        learner: {
            "success_greedy": [r["greedy"]["success"] for _, r in sorted(rs.items())],
            "success_sampled": [r["sampled"]["success"] for _, r in sorted(rs.items())],
            "lem_level": [r["level"] for _, r in sorted(rs.items())],
        }
        for learner, rs in out["runs"].items()
    }
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(out_path)


def plot(results: Path) -> Path:
    """The curriculum's level and the recent success at it per run, against primitives."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = json.loads(results.read_text())
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for (learner, runs), colour in zip(sorted(out["runs"].items()), ("C0", "C1", "C2", "C3")):
        for seed, row in sorted(runs.items()):
            curve = np.array(row["curve"])
            label = f"{learner}, seed {seed}"
            axes[0].plot(curve[:, 0] / 1e6, curve[:, 1], color=colour, alpha=0.8, label=label)
            axes[1].plot(curve[:, 0] / 1e6, curve[:, 2], color=colour, alpha=0.8, label=label)
    axes[0].set(xlabel="primitive steps (M)", ylabel="LEM mission level", ylim=(0, 1.05))
    axes[1].set(xlabel="primitive steps (M)", ylabel="success of the last trials at the level")
    axes[0].legend(fontsize=7)
    fig.suptitle("Soccer, wide_near: the learners' curricula")
    fig.tight_layout()
    path = results.with_suffix(".png")
    fig.savefig(path, dpi=100)
    return path


def main() -> None:
    """Train each learner on each seed (``--jobs`` at a time) and record each as it ends."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learners", nargs="+", choices=LEARNERS, default=list(LEARNERS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--primitives", type=int, default=4_000_000, help="per seed")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--plot", action="store_true", help="only plot --out's curves")
    for name, field in Settings.__dataclass_fields__.items():
        if name not in ("learner", "seed", "primitives"):
            flag = "--" + name.replace("_", "-")
            parser.add_argument(flag, type=type(field.default), default=field.default)
    args = parser.parse_args()
    if args.plot:
        print(plot(args.out))
        return
    keys = [f for f in Settings.__dataclass_fields__ if f not in ("learner", "seed")]
    runs = [
        Settings(learner=learner, seed=seed, **{f: getattr(args, f) for f in keys})
        for learner in args.learners
        for seed in args.seeds
    ]
    for s in runs:
        if s.primitives <= 0 or not 0.0 <= s.epsilon <= 1.0 or not 0.0 <= s.lam <= 1.0:
            raise SystemExit(
                f"--primitives must be positive and --epsilon, --lam in [0, 1]; got "
                f"{s.primitives}, {s.epsilon}, {s.lam}."
            )
        if s.plan_per_decision < 0:
            raise SystemExit(f"--plan-per-decision must be 0 or more, got {s.plan_per_decision}.")
    command = " ".join(["python", *map(shlex.quote, sys.argv)])
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for done in as_completed([pool.submit(train, s) for s in runs]):
            row = done.result()
            record(args.out, row, command)
            s = row["settings"]
            print(
                f"{s['learner']} seed {s['seed']}: greedy {row['greedy']['success']:.1f}%, "
                f"sampled {row['sampled']['success']:.1f}%, level {row['level']:.1f}, "
                f"{row['primitives']} primitives, {row['seconds']:.0f} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
