"""How a Crafter learner's actions are spread: the share of each action in its replay.

A sanity check beside the learning tables: a policy that has collapsed onto one action, or one
that is still uniform, shows here at a glance. For each run folder it reads the actions stored
in the replay buffer (the collector's, so the policy's own samples after the random prefill)
and reports the shares over the first ``--window`` frames and the last ``--window`` frames,
with the entropy of each spread (the uniform spread over 17 actions has 2.83 nats).

    python benchmarks/crafter_actions.py RUN_DIR [RUN_DIR ...] --window 5000 --json OUT.json
"""

from __future__ import annotations

import argparse
import json
import math
from datetime import date
from pathlib import Path

from tensordict import TensorDict

from reverie.envs.crafter import ACTIONS


def action_shares(run: Path, window: int) -> dict[str, dict[str, float]]:
    """The action shares of the first and last ``window`` stored frames of ``run``'s replay."""
    folder = run / "buffer"
    if not (folder / "meta.json").exists():
        raise FileNotFoundError(f"{run} has no replay buffer folder ({folder}).")
    actions = TensorDict.load_memmap(folder).get("action")
    written = actions.any(-1)  # rows never written are all False
    actions = actions[written]
    if actions.shape[0] < window:
        raise ValueError(f"{run} holds {actions.shape[0]} frames, fewer than --window {window}.")
    out = {}
    for name, rows in (("first", actions[:window]), ("last", actions[-window:])):
        share = rows.float().mean(0)
        entropy = -sum(p * math.log(p) for p in share.tolist() if p > 0)
        out[name] = {a: round(float(s), 4) for a, s in zip(ACTIONS, share)}
        out[name]["entropy_nats"] = round(entropy, 3)
    out["frames"] = int(actions.shape[0])
    return out


def main() -> None:
    """Print, and optionally save, the action shares of each run folder given."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--window", type=int, default=5000, help="frames at each end")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.window < 1:
        parser.error(f"--window must be >= 1, got {args.window}.")
    results = {run.name: action_shares(run, args.window) for run in args.runs}
    names = list(results)
    print("| action | " + " | ".join(f"{n} first | {n} last" for n in names) + " |")
    print("|---|" + "---|---|" * len(names))
    for key in [*ACTIONS, "entropy_nats"]:
        cells = [f"{results[n]['first'][key]:.3f} | {results[n]['last'][key]:.3f}" for n in names]
        print(f"| {key} | " + " | ".join(cells) + " |")
    if args.json:
        doc = {
            "command": "python benchmarks/crafter_actions.py "
            + " ".join(str(r) for r in args.runs)
            + f" --window {args.window}",
            "date": str(date.today()),
            "window": args.window,
            "runs": results,
        }
        args.json.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
