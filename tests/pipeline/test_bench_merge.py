"""benchmarks/rig_reacher.py --merge: one results file from calls run side by side."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import rig_reacher  # noqa: E402


def _run(method: str, seed: int, final: float) -> dict:
    return {"method": method, "seed": seed, "curve": [[100, 0.3, 0.0], [200, final, 0.5]]}


def _part(path: Path, runs: list[dict], steps: int = 200, command: str = "call") -> Path:
    budget = {"env_steps": steps, "seeds": [0], "runs_done": len(runs), "runs_planned": 9}
    payload = {"command": command, "machine": "m", "budget": budget, "runs": runs}
    path.write_text(json.dumps(payload))
    return path


def test_merge_joins_the_calls_runs_and_the_later_file_wins(tmp_path):
    a = _part(tmp_path / "a.json", [_run("rig", 0, 0.2), _run("oracle", 0, 0.05)], command="A")
    b = _part(tmp_path / "b.json", [_run("rig", 1, 0.1), _run("rig", 0, 0.15)], command="B")
    out = tmp_path / "rig_reacher.json"
    merged = rig_reacher.merge([a, b], out, "Visual Reacher")
    assert json.loads(out.read_text()) == merged and out.with_suffix(".png").exists()
    assert merged["command"] == "A ; B"
    assert merged["summary"]["rig"] == {
        "seeds": [0, 1], "final_distance": [0.15, 0.1], "success": [0.5, 0.5],
        "last3_distance": [pytest.approx(0.225), pytest.approx(0.2)],
    }  # fmt: skip
    assert merged["summary"]["oracle"]["final_distance"] == [0.05]
    assert merged["budget"]["runs_done"] == 3 and merged["budget"]["seeds"] == [0, 1]
    assert "runs_planned" not in merged["budget"]


def test_merge_refuses_files_of_different_budgets(tmp_path):
    a = _part(tmp_path / "a.json", [_run("rig", 0, 0.2)], steps=200)
    b = _part(tmp_path / "b.json", [_run("rig", 1, 0.2)], steps=300)
    with pytest.raises(SystemExit, match=r"one budget, got env_steps \[200, 300\]"):
        rig_reacher.merge([a, b], tmp_path / "out.json", "Visual Reacher")


def test_merging_a_merged_file_again_counts_its_calls_without_nesting(tmp_path):
    a = _part(tmp_path / "a.json", [_run("rig", 0, 0.2)], command="A")
    b = _part(tmp_path / "b.json", [_run("rig", 1, 0.1)], command="B")
    first = rig_reacher.merge([a, b], tmp_path / "ab.json", "Visual Reacher")
    c = _part(tmp_path / "c.json", [_run("her", 0, 0.3)], command="C")
    again = rig_reacher.merge([tmp_path / "ab.json", c], tmp_path / "abc.json", "Visual Reacher")
    assert first["machine"] == "m per call; 2 calls merged, which may have run side by side"
    assert again["machine"] == "m per call; 3 calls merged, which may have run side by side"
    assert again["command"] == "A ; B ; C" and again["budget"]["runs_done"] == 3


def test_variants_are_summarised_under_their_names_and_merge_keeps_their_settings(tmp_path):
    a = _part(tmp_path / "a.json", [_run("rig", 0, 0.2)], command="A")
    b = _part(tmp_path / "b.json", [_run("her_iso", 0, 0.1), _run("pixel_mse_iso", 0, 0.3)])
    payload = json.loads(b.read_text())
    payload["budget"]["settings"] = {"iso": "algo.vae_isometry=100"}
    b.write_text(json.dumps(payload))
    merged = rig_reacher.merge([a, b], tmp_path / "out.json", "Visual Reacher")
    assert list(merged["summary"]) == ["rig", "her_iso", "pixel_mse_iso"]
    assert merged["summary"]["her_iso"]["final_distance"] == [0.1]
    assert merged["budget"]["settings"] == {"iso": "algo.vae_isometry=100"}
    assert rig_reacher.label("pixel_mse_iso") == "pixel MSE, iso"
    assert rig_reacher.label("rig_utd4") == "RIG, utd 4"  # a fixed method keeps its own


def test_the_many_goal_evaluation_is_summarised_only_where_every_seed_has_it(tmp_path):
    done = [_run("rig", 0, 0.2), _run("rig", 1, 0.1), _run("her", 0, 0.3), _run("her", 1, 0.3)]
    for r, final in zip(done[:3], (0.18, 0.12, 0.25)):
        r["final_eval"] = {"goals": 64, "final_distance": final, "success": 0.5}
    summary = rig_reacher.summarise(done)
    assert summary["rig"]["final_distance_64"] == [0.18, 0.12]
    assert summary["rig"]["success_64"] == [0.5, 0.5]
    assert "final_distance_64" not in summary["her"]  # seed 1 was not evaluated on 64 goals
