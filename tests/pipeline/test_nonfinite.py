"""A loss that turns NaN or infinite stops the run, in every loop family, through the CLI.

Each run takes a learning rate of 1e30 (and no gradient clip) on a tiny real-env recipe,
composed and validated as the CLI does, its loop run in-process. It must stop with an error
naming the loss and the frame, and leave no checkpoint with non-finite weights: either none,
or its last good one, finite. (That the CLI then exits non-zero is Hydra's report of any error
that is not a user's, tested in ``test_cli_errors.py`` and ``test_train.py``.)
"""

from __future__ import annotations

import pytest
import torch

from tests.pipeline import (
    test_bc_recipe,
    test_dreamer_recipe,
    test_qlearn_recipe,
    test_rig,
    test_train,
)

pytestmark = pytest.mark.slow

HUGE = "1e30"
FAMILIES = {
    "dqn": [
        *test_train.TINY,
        "total_frames=800",
        "checkpoint_every=200",
        f"algo.optim.lr={HUGE}",
        "algo.optim.grad_clip=null",
    ],
    "bc": [*test_bc_recipe.TINY, "recipe=bc_wood", "algo.steps=40", f"algo.optim.lr={HUGE}"],
    "dreamer": [
        *test_dreamer_recipe.TINY,
        "recipe=dreamer_crafter",
        "total_frames=320",
        "checkpoint_every=128",
        f"algo.model_optim.lr={HUGE}",
        "algo.model_optim.grad_clip=null",
    ],
    "rig": [
        *test_rig.TINY,
        "recipe=rig_reacher",
        f"algo.vae_optim.lr={HUGE}",
        f"algo.critic_optim.lr={HUGE}",
    ],
}


@pytest.fixture
def keep_threads():
    """The loops set torch's threads from ``cfg.threads``; give the suite its own back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def _tensors(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _tensors(v)
    elif isinstance(x, (list, tuple)):
        for v in x:
            yield from _tensors(v)
    elif isinstance(x, torch.Tensor) and x.is_floating_point():
        yield x


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_a_non_finite_loss_stops_the_run_and_spares_the_checkpoint(tmp_path, family, keep_threads):
    # in-process, as the CLI runs a loop after validating: no interpreter start per family
    import importlib

    from hydra import compose, initialize_config_module

    from reverie.pipeline.checkpoint import NonFiniteLossError
    from reverie.pipeline.cli import FAMILIES as LOOPS
    from reverie.pipeline.cli import _register, validate

    run = tmp_path / "run"
    run.mkdir()
    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        cfg = compose("config", overrides=[*FAMILIES[family], f"run_dir={run}"])
    validate(cfg)
    module, fn = LOOPS[cfg.algo.name].split(":")
    with pytest.raises(NonFiniteLossError) as stopped:
        getattr(importlib.import_module(module), fn)(cfg, run)
    err = str(stopped.value)
    # the loss (or what else went non-finite) and the frame are named
    named = ("loss/" in err or "NaN or inf" in err) and " at frame " in err
    assert named or "holds NaN or inf" in err, err
    ckpt = run / "checkpoints" / "last.pt"
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=True)
        assert all(bool(torch.isfinite(t).all()) for t in _tensors(state))
        assert "is kept as it was" in err


def test_a_non_finite_tabular_update_stops_the_qlearn_run(tmp_path, monkeypatch):
    """A tabular Q update on bounded rewards with alpha in (0, 1] cannot diverge, and
    ``reverie train`` refuses any other alpha, so the fault is injected: from the 40th
    update on (the fifth batch: one update and 8 replayed ones each), the table is NaN."""
    from hydra import compose, initialize_config_module

    from reverie.algos import tabular
    from reverie.pipeline.checkpoint import NonFiniteLossError
    from reverie.pipeline.cli import _register, validate

    real, calls = tabular._tabular_step, []

    def poisoned(loss, optim, data):
        out = real(loss, optim, data)
        calls.append(1)
        if len(calls) >= 40:
            with torch.no_grad():
                for p in loss.parameters():
                    p.fill_(float("nan"))
            out = real(loss, optim, data)
        return out

    monkeypatch.setattr(tabular, "_tabular_step", poisoned)
    run = tmp_path / "run"
    _register()
    with initialize_config_module("reverie.recipes", version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[
                "recipe=qlearn_shoot",
                *test_qlearn_recipe.TINY,
                "total_frames=200",
                "checkpoint_every=20",
                f"run_dir={run}",
            ],
        )
    validate(cfg)
    with pytest.raises(
        NonFiniteLossError,
        match="(loss/.* is nan|table is NaN or inf) at frame .*is kept as it was",
    ):
        tabular.train_qlearn(cfg, run)
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert all(bool(torch.isfinite(t).all()) for t in state["tables"].values())


def test_the_cli_exits_with_status_1_naming_the_loss(tmp_path):
    import subprocess
    import sys

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "reverie.pipeline.cli", "train", *FAMILIES["dqn"]]
    out = subprocess.run([*cmd, f"run_dir={run}"], capture_output=True, text=True, timeout=600)
    # a run's failure, not a user's error (status 2): Hydra's report and status 1
    assert out.returncode == 1, out.stderr[-3000:]
    assert "NonFiniteLossError" in out.stderr and " at frame " in out.stderr
