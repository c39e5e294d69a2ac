"""One optimiser node shape for every family: building, clipping, checks, and the old keys."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from reverie.pipeline import builders
from reverie.pipeline.cli import compose_run_config
from reverie.pipeline.config import (
    LEGACY_OPTIM_KEYS,
    OptimConfig,
    legacy_overrides,
    migrate_legacy_algo,
)

#: every family's optimiser nodes, as the recipes compose them
NODES = {
    "dqn_crafter_cpu": ["optim"],
    "bc_wood": ["optim"],
    "rig_reacher": ["vae_optim", "actor_optim", "critic_optim"],
    "dreamer_ail_wood": ["model_optim", "actor_optim", "critic_optim", "disc_optim"],
}


@pytest.mark.parametrize("recipe", sorted(NODES))
def test_every_optimiser_is_a_node_of_one_shape(recipe):
    algo = compose_run_config([f"recipe={recipe}"]).algo
    shape = set(OmegaConf.structured(OptimConfig).keys())
    for node in NODES[recipe]:
        assert set(algo[node].keys()) == shape, node
    # no loose optimiser keys are left beside the nodes
    assert not [k for k in LEGACY_OPTIM_KEYS if k in algo]


def test_a_step_clips_the_whole_set_or_each_group_at_its_own_node():
    big = torch.tensor([30.0, 40.0])  # norm 50
    a, b = torch.nn.Parameter(torch.zeros(2)), torch.nn.Parameter(torch.zeros(2))
    joint = builders.make_optimizer(OptimConfig(name="sgd", lr=1.0, grad_clip=5.0), [a, b])
    a.grad, b.grad = big.clone(), big.clone()
    joint.step()
    assert float(torch.cat([a.grad, b.grad]).norm()) == pytest.approx(5.0, rel=1e-4)
    # two groups from two nodes: clipped apart, one of them not at all
    first, second = OptimConfig(name="sgd", lr=1.0, grad_clip=1.0), OptimConfig(name="sgd")
    groups = [builders.optim_group(first, [a]), builders.optim_group(second, [b])]
    apart = builders.make_optimizer(first, groups, group_clips=[1.0, None])
    a.grad, b.grad = big.clone(), big.clone()
    apart.step()
    assert float(a.grad.norm()) == pytest.approx(1.0, rel=1e-4)
    assert torch.equal(b.grad, big)
    # no clip: the gradient is left as it is
    free = builders.make_optimizer(OptimConfig(name="sgd", lr=1.0, grad_clip=None), [a])
    a.grad = big.clone()
    free.step()
    assert torch.equal(a.grad, big)


def test_the_norm_each_clip_saw_is_kept_and_dreamer_logs_it_by_part():
    from reverie.algos.dreamer import grad_norm_logs

    big = torch.tensor([30.0, 40.0])  # norm 50
    a, b = torch.nn.Parameter(torch.zeros(2)), torch.nn.Parameter(torch.zeros(2))
    first, second = OptimConfig(name="sgd", lr=1.0, grad_clip=1.0), OptimConfig(name="sgd")
    groups = [builders.optim_group(first, [a]), builders.optim_group(second, [b])]
    apart = builders.make_optimizer(first, groups, group_clips=[1.0, None])
    model = builders.make_optimizer(OptimConfig(name="sgd", lr=1.0, grad_clip=100.0), [b])
    a.grad, b.grad = big.clone(), 2 * big
    apart.step()
    b.grad = 2 * big
    model.step()
    # the norms before the clip; the critic's set has no clip, so nothing is logged for it
    assert grad_norm_logs({"behaviour": apart, "model": model}) == pytest.approx(
        {"train/grad_norm_actor": 50.0, "train/grad_norm_model": 100.0}
    )
    assert float(a.grad.norm()) == pytest.approx(1.0, rel=1e-4)


def test_adam_takes_the_node_s_betas_and_eps():
    node = OptimConfig(lr=0.5, eps=1e-6, betas=[0.8, 0.99], weight_decay=0.1)
    group = builders.make_optimizer(node, [torch.nn.Parameter(torch.zeros(1))]).param_groups[0]
    assert (group["lr"], group["eps"], group["betas"], group["weight_decay"]) == (
        0.5,
        1e-6,
        (0.8, 0.99),
        0.1,
    )


@pytest.mark.parametrize(
    "values, message",
    [
        ({"lr": 0.0}, "optim.lr must be > 0, got 0.0"),
        ({"betas": [0.9, 1.0]}, r"optim.betas must be two values in \[0, 1\)"),
        ({"grad_clip": 0.0}, "optim.grad_clip must be > 0 or null, got 0.0"),
        ({"eps": -1.0}, "optim.eps must be > 0"),
    ],
)
def test_a_node_with_values_no_optimiser_can_use_is_refused(values, message):
    with pytest.raises(ValueError, match=message):
        OptimConfig(**values)


def test_the_old_keys_on_the_command_line_become_the_nodes_fields():
    old = ["recipe=dreamer_ail_wood", "algo.model_lr=0.0003", "algo.adam_beta2=0.999"]
    old += ["algo.behaviour_grad_clip=50.0", "seed=3"]
    new, notes = legacy_overrides(old)
    assert len(notes) == 3 and "algo.model_optim.lr" in notes[0]
    algo = compose_run_config(new).algo
    assert algo.model_optim.lr == 0.0003
    assert [list(algo[n].betas) for n in ("model_optim", "disc_optim")] == [[0.9, 0.999]] * 2
    assert (algo.actor_optim.grad_clip, algo.critic_optim.grad_clip) == (50.0, 50.0)
    assert new[-1] == "seed=3"  # the other overrides are left alone


@pytest.mark.parametrize(
    "recipe, old",
    [
        ("bc_wood", {"lr": 0.001}),
        ("rig_reacher", {"vae_lr": 0.004, "actor_lr": 0.0005, "critic_lr": 0.0002}),
        (
            "dreamer_ail_wood",
            {
                "model_lr": 0.0002,
                "actor_lr": 3e-5,
                "critic_lr": 3e-4,
                "disc_lr": 0.001,
                "adam_eps": 1e-6,
                "adam_beta2": 0.999,
                "model_grad_clip": 500.0,
                "behaviour_grad_clip": 10.0,
                "disc_grad_clip": None,
            },
        ),
    ],
)
def test_a_config_written_before_the_nodes_loads_as_the_same_run(recipe, old):
    """An old ``config.yaml``: the loose keys, no nodes. Migrated, it equals the new spelling."""
    new_overrides, _ = legacy_overrides(
        [f"algo.{k}={'null' if v is None else v}" for k, v in old.items()]
    )
    wanted = OmegaConf.to_container(
        compose_run_config([f"recipe={recipe}", *new_overrides]).algo, enum_to_str=True
    )
    written = {k: v for k, v in wanted.items() if k not in NODES[recipe]}
    algo = OmegaConf.create({**written, **old})
    assert sorted(migrate_legacy_algo(algo)) == sorted(old)
    assert OmegaConf.to_container(algo) == wanted
    assert migrate_legacy_algo(algo) == []  # a current config is left as it is


def test_a_run_started_with_an_old_key_trains_with_its_value_and_says_so(tmp_path, capsys):
    from reverie.pipeline import cli
    from tests.pipeline.test_qlearn_recipe import TINY

    run = tmp_path / "run"
    args = ["recipe=qlearn_shoot", "total_frames=20", "eval_every=0", "checkpoint_every=20"]
    capsys.readouterr()
    # a tabular recipe has no optimiser node: the old key is rewritten, then refused by name
    with pytest.raises(SystemExit):
        cli.main(["train", *TINY, *args, "algo.vae_lr=0.001", f"run_dir={run}"])
    err = capsys.readouterr().err
    assert "algo.vae_lr is now algo.vae_optim.lr" in err and "vae_optim" in err
    # a family with the node: the run's config holds the value in its node
    from tests.pipeline.test_bc_recipe import TINY as BC

    run = tmp_path / "bc"
    cli.main(["train", *BC, "recipe=bc_wood", "algo.steps=4", "algo.lr=0.002", f"run_dir={run}"])
    assert "algo.lr is now algo.optim.lr" in capsys.readouterr().err
    saved = OmegaConf.load(run / "config.yaml").algo
    assert saved.optim.lr == 0.002 and "lr" not in saved
