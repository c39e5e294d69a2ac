from __future__ import annotations

import imageio.v2 as imageio
import pytest
import torch
from tensordict import TensorDict

from reverie.pipeline.recorder import EpisodeStats, MetricsCSV, plot_report, write_video


def _batch(rewards, dones):
    r = torch.tensor(rewards, dtype=torch.float32)
    d = torch.tensor(dones, dtype=torch.bool)
    return TensorDict(
        {"next": {"reward": r.unsqueeze(-1), "done": d.unsqueeze(-1)}}, batch_size=r.shape
    )


def test_episode_stats_carry_over_batches():
    stats = EpisodeStats()
    stats.update(_batch([1.0, 1.0, 1.0], [False, True, False]))
    stats.update(_batch([2.0, 2.0], [False, True]))
    out = stats.pop()
    assert stats.pop() == {}
    assert out["train/episodes"] == 2
    assert out["train/episode_return"] == pytest.approx((2.0 + 5.0) / 2)
    assert out["train/episode_length"] == pytest.approx((2 + 3) / 2)


def test_episode_stats_several_envs():
    stats = EpisodeStats()
    stats.update(_batch([[1.0, 1.0], [3.0, 3.0]], [[True, False], [False, True]]))
    out = stats.pop()
    assert out["train/episode_return"] == pytest.approx((1.0 + 6.0) / 2)


def test_metrics_csv_extends_header_and_truncates(tmp_path):
    path = tmp_path / "metrics.csv"
    m = MetricsCSV(path)
    m.write(10, {"train/a": 1.0})
    m.write(20, {"train/a": 2.0, "eval/b": 3.0})
    m.write(30, {"train/a": 4.0})
    again = MetricsCSV(path)
    assert again.columns == ["frames", "train/a", "eval/b"]
    assert [r["frames"] for r in again.rows] == ["10", "20", "30"]
    again.truncate(20)
    assert [r["frames"] for r in MetricsCSV(path).rows] == ["10", "20"]
    m2 = MetricsCSV(path)
    m2.write(40, {"train/episode_return": 1.5})
    assert plot_report(path, tmp_path / "r.png").stat().st_size > 1000


def test_write_video_keeps_frames_and_size(tmp_path):
    frames = torch.randint(0, 255, (12, 64, 64, 3), dtype=torch.uint8)
    path = write_video(frames, tmp_path / "v.mp4")
    reader = imageio.get_reader(path)
    got = [f for f in reader]
    assert len(got) == 12 and got[0].shape == (64, 64, 3)


def test_write_video_rejects_bad_shape(tmp_path):
    with pytest.raises(ValueError, match="T, H, W, 3"):
        write_video(torch.zeros(3, 8, 8), tmp_path / "v.mp4")
