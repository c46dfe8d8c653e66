"""The model and dataset commands only parse into their stages' options: parser defaults are the options' defaults,
and the stage options' hyperparameters default to the training loops' (one place for every default)."""
from __future__ import annotations

import argparse
import dataclasses
import sys

import pytest

from dataset import dataset_commands
from models import commands as model_commands
from models.options import PlannerTrainOptions, TrainOptions, TrainPlannerOptions, VerifierTrainOptions

# the required arguments of each command and the same values as options fields
REQUIRED = {
    "train-planner": (["--data", "D", "--planner", "ego-mlp", "--out", "P.pt"],
                      {"data": "D", "planner": "ego-mlp", "out": "P.pt"}),
    "plan": (["--planner", "constant-velocity", "--data", "D", "--split", "s", "--out", "o.npz"],
             {"planner": "constant-velocity", "data": "D", "split": "s", "out": "o.npz"}),
    "cache-tokens": (["--data", "D", "--split", "s", "--encoder", "P.pt", "--out", "DS"],
                     {"data": "D", "split": "s", "encoder": "P.pt", "out": "DS"}),
    "train": (["--dataset", "DS", "--out", "V.pt"], {"dataset": "DS", "out": "V.pt"}),
    "dataset": (["--out", "DS"], {"out": "DS"}),
    "dataset-stats": (["DS"], {"dataset": "DS"}),
}


@pytest.mark.parametrize("cmd", model_commands.COMMANDS + dataset_commands.COMMANDS, ids=lambda c: c.name)
def test_parser_defaults_are_the_options_defaults(cmd):
    argv, fields = REQUIRED[cmd.name]
    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    parsed = cmd.parse(p.parse_args(argv))
    direct = cmd.options(**{k: type(getattr(parsed, k))(v) for k, v in fields.items()})
    assert parsed == direct
    # every options field is an argument of the command (so the CLI can set each one)
    dests = set(vars(p.parse_args(argv))) | ({"parallel"} if "workers" in vars(p.parse_args(argv)) else set())
    assert {f.name for f in dataclasses.fields(cmd.options)} <= dests


def test_stage_hyperparameters_are_the_loops():
    o = TrainPlannerOptions(data="D", planner="mini-drivor", out="P.pt")
    assert o.loop() == PlannerTrainOptions()
    v = TrainOptions(dataset="DS", out="V.pt", epochs=3, lam=0.25)
    assert v.loop() == VerifierTrainOptions(epochs=3, lam=0.25)
    assert v.run_directory().name == "V.pt.run" and o.run_directory().name == "P.pt.run"
    with pytest.raises(ValueError, match="val_fraction"):
        TrainOptions(dataset="DS", out="V.pt", val_fraction=1.0)
    with pytest.raises(ValueError, match="planner"):
        TrainPlannerOptions(data="D", planner="constant-velocity", out="P.pt")
    with pytest.raises(ValueError, match="lam"):
        TrainOptions(dataset="DS", out="V.pt", lam=2.0)


def test_mini_drivor_layerscale_is_the_planner_configs():
    """A Python caller of planner_config gets the planner `drivever train-planner` trains."""
    from models.planners.config import MINI_DRIVOR_LAYERSCALE, planner_config

    assert planner_config("mini-drivor", "tiny").model.layerscale_init == MINI_DRIVOR_LAYERSCALE
    assert planner_config("ego-mlp", "tiny").model.layerscale_init != MINI_DRIVOR_LAYERSCALE


def test_command_modules_do_not_import_torch():
    import subprocess

    code = ("import sys, models.commands, dataset.dataset_commands, models.options; "
            "sys.exit('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
