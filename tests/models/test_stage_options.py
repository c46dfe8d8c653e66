"""The model stages' options: the training loops' hyperparameters are nested, so their flags keep their names and
default to the loops' own defaults (one place for every default); bad values are refused naming them."""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from models.options import MD_RECIPE, PlannerTrainOptions, VerifierTrainOptions
from stages import cache_tokens, plan, train, train_planner


def _parse(stage, argv):
    return stage.parse(stage.add_arguments(argparse.ArgumentParser()).parse_args(argv))


def test_loop_flags_keep_their_names_and_fill_the_nested_loop():
    o = _parse(train_planner.STAGE, ["--data", "D", "--planner", "mini-drivor", "--out", "P.pt", "--epochs", "3",
                                     "--batch-size", "4", "--lr", "0.01", "--weight-decay", "0.1", "--warmup", "0.05",
                                     "--grad-clip", "1.0", "--loss", "l2", "--seed", "7", "--head-init-std", "0.002"])
    assert o.loop == PlannerTrainOptions(epochs=3, batch_size=4, lr=0.01, weight_decay=0.1, warmup=0.05, grad_clip=1.0,
                                         loss="l2", seed=7)
    assert o.head_init_std == 0.002
    assert o.loop == MD_RECIPE.loop(epochs=3, batch_size=4, lr=0.01, weight_decay=0.1, seed=7)
    v = _parse(train.STAGE, ["--dataset", "DS", "--out", "V.pt", "--epochs", "3", "--lam", "0.25", "--seed", "2"])
    assert v.loop == VerifierTrainOptions(epochs=3, lam=0.25, seed=2)
    # the defaults are the loops' own
    assert _parse(train_planner.STAGE, ["--data", "D", "--planner", "ego-mlp", "--out", "P.pt"]).loop == \
        PlannerTrainOptions()
    assert _parse(train.STAGE, ["--dataset", "DS", "--out", "V.pt"]).loop == VerifierTrainOptions()


def test_recorded_commands_carry_the_nested_loop():
    """What the benchmark records (`drivever train-planner ...`) rebuilds the options, recipe included."""
    from drivever.cli import build_parser

    o = train_planner.TrainPlannerOptions(data=Path("/r/data"), planner="mini-drivor", out=Path("/r/md.pt"),
                                          loop=MD_RECIPE.loop(epochs=1), head_init_std=MD_RECIPE.head_init_std,
                                          ego_prior=Path("/r/ego.pt"), device="cpu", threads=1, quiet=True)
    argv = train_planner.STAGE.command_line(o)
    assert argv[:2] == ["drivever", "train-planner"]
    assert {"--epochs", "--warmup", "--grad-clip", "--loss", "--head-init-std", "--threads"} <= set(argv)
    assert "--quiet" not in train_planner.STAGE.command_line(o, results_only=True)
    args = build_parser().parse_args(argv[1:])
    assert args.func.parse(args) == o
    v = train.TrainOptions(dataset=Path("DS"), out=Path("V.pt"), loop=VerifierTrainOptions(epochs=1, batch_size=8))
    args = build_parser().parse_args(train.STAGE.command_line(v)[1:])
    assert args.func.parse(args) == v


def test_run_directory_defaults_beside_the_checkpoint():
    o = train_planner.TrainPlannerOptions(data="D", planner="mini-drivor", out="P.pt")
    v = train.TrainOptions(dataset="DS", out="V.pt")
    assert v.run_directory().name == "V.pt.run" and o.run_directory().name == "P.pt.run"
    assert train.TrainOptions(dataset="DS", out="V.pt", run_dir="R").run_directory().name == "R"


@pytest.mark.parametrize("make, match", [
    (lambda: train.TrainOptions(dataset="DS", out="V.pt", val_fraction=1.0), "val_fraction"),
    (lambda: train.TrainOptions(dataset="DS", out="V.pt", target="angle"), "target 'angle'"),
    (lambda: train.TrainOptions(dataset="DS", out="V.pt", loop=VerifierTrainOptions(lam=2.0)), "lam"),
    (lambda: train_planner.TrainPlannerOptions(data="D", planner="constant-velocity", out="P.pt"), "planner"),
    (lambda: train_planner.TrainPlannerOptions(data="D", planner="ego-mlp", out="P.pt", config="huge"), "config"),
    (lambda: train_planner.TrainPlannerOptions(data="D", planner="ego-mlp", out="P.pt", threads=-1), "threads"),
    (lambda: plan.PlanOptions(planner="human", data="D", split="s", out="o.npz", device="tpu"), "device 'tpu'"),
    (lambda: cache_tokens.CacheTokensOptions(data="D", split="s", encoder="P.pt", out="DS", threads=1.5), "threads"),
])
def test_bad_options_are_refused_naming_the_value(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("argv", [["--warmup", "1.0"], ["--epochs", "0"], ["--threads", "-1"], ["--loss", "huber"],
                                  ["--val-fraction", "1"]])
def test_bad_flags_are_refused_by_the_parser(argv, capsys):
    with pytest.raises(SystemExit):
        _parse(train_planner.STAGE, ["--data", "D", "--planner", "ego-mlp", "--out", "P.pt", *argv])
    assert argv[0] in capsys.readouterr().err


def test_mini_drivor_layerscale_is_the_planner_configs():
    """A Python caller of planner_config gets the planner `drivever train-planner` trains."""
    from models.planners.config import MINI_DRIVOR_LAYERSCALE, planner_config

    assert planner_config("mini-drivor", "tiny").model.layerscale_init == MINI_DRIVOR_LAYERSCALE
    assert planner_config("ego-mlp", "tiny").model.layerscale_init != MINI_DRIVOR_LAYERSCALE


def test_stage_modules_do_not_import_torch():
    code = ("import sys, stages.train_planner, stages.plan, stages.cache_tokens, stages.train, stages.export, "
            "models.options; sys.exit('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
