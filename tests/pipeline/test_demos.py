from __future__ import annotations

import crafter
import numpy as np
import pytest
import torch

from reverie.data.demos import (
    load_crafter_dir,
    load_crafter_episode,
    load_demos,
    record_demos,
)
from reverie.envs.metrics import ACHIEVEMENTS
from reverie.pipeline.cli import main


def test_demonstrations_round_trip(tmp_path):
    data = record_demos("wood", 2, tmp_path / "demos", size=32, length=60, seed=3)
    again = load_demos(tmp_path / "demos")
    assert (again == data).all()
    assert again["is_first"].sum() == 2 and set(again["episode"].tolist()) == {0, 1}
    wood = ACHIEVEMENTS.index("collect_wood")
    assert again["next", "achievements"][:, wood].sum() == 2  # each expert episode unlocked it
    with pytest.raises(FileExistsError):
        record_demos("wood", 1, tmp_path / "demos", size=32, length=10)
    with pytest.raises(ValueError, match="allowed"):
        record_demos("fly", 1, tmp_path / "x")


def test_cli_records_demos(tmp_path, capsys):
    main(["demos", "task=circle", "episodes=1", "length=30", "size=32", f"out={tmp_path / 'd'}"])
    assert load_demos(tmp_path / "d").shape[0] == 30
    with pytest.raises(SystemExit):
        main(["demos", "task=circle", "episods=1"])
    assert "allowed" in capsys.readouterr().err


def test_loads_crafters_own_episode_format(tmp_path):
    env = crafter.Recorder(
        crafter.Env(size=32, length=25, seed=0),
        tmp_path,
        save_stats=False,
        save_video=False,
        save_episode=True,
    )
    env.reset()
    rng = np.random.default_rng(0)
    done, actions = False, []
    while not done:
        actions.append(int(rng.integers(17)))
        _, _, done, _ = env.step(actions[-1])
    td = load_crafter_dir(tmp_path)
    assert td.shape[0] == 25
    assert torch.equal(td["action"].long().argmax(-1), torch.tensor(actions))
    assert td["pixels"].dtype == torch.uint8 and td["pixels"].shape[1:] == (32, 32, 3)
    assert torch.equal(td["pixels"][1:], td["next", "pixels"][:-1])
    assert td["next", "done"][-1] and td["next", "truncated"][-1]
    assert td["is_first"][0] and not td["is_first"][1:].any()


def test_malformed_episode_files(tmp_path):
    good = dict(
        image=np.zeros((3, 8, 8, 3), np.uint8),
        action=np.zeros(3, np.int64),
        reward=np.zeros(3),
        done=np.zeros(3, bool),
    )
    cases = {
        "missing": ({k: v for k, v in good.items() if k != "reward"}, "missing"),
        "dtype": ({**good, "image": good["image"].astype(np.float32)}, "uint8"),
        "length": ({**good, "done": np.zeros(2, bool)}, "entries"),
        "action": ({**good, "action": np.array([0, 5, 40])}, "integers in"),
    }
    for name, (arrays, message) in cases.items():
        path = tmp_path / f"{name}.npz"
        np.savez(path, **arrays)
        with pytest.raises(ValueError, match=message):
            load_crafter_episode(path)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a readable"):
        load_crafter_episode(junk)
