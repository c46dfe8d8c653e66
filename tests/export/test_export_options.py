"""`drivever export`'s options (stages/export.py): the flags parse into them, and the choice of weights (a checkpoint
or seeded random weights of a profile) is the options' own check, for a command and a Python caller alike."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from drivever.cli import main
from stages.export import STAGE, ExportOptions


def _parse(argv):
    return STAGE.parse(STAGE.add_arguments(argparse.ArgumentParser()).parse_args(argv))


def test_arguments_parse_into_the_options():
    assert _parse(["--checkpoint", "V.pt", "--out", "o"]) == ExportOptions(out=Path("o"), checkpoint=Path("V.pt"))
    o = _parse(["--random-weights", "--profile", "edge", "--seed", "3", "--out", "o", "--threshold", "0.6",
                "--alpha", "0.2", "--realtime-budget-ms", "50", "--skip-encoder-check", "--no-lora-fold"])
    assert o == ExportOptions(out=Path("o"), random_weights=True, profile="edge", seed=3, threshold=0.6, alpha=0.2,
                              realtime_budget_ms=50.0, check_encoder=False, lora_fold=False)
    assert STAGE.command_line(o)[:2] == ["drivever", "export"] and "--skip-encoder-check" in STAGE.command_line(o)


@pytest.mark.parametrize("kw, match", [
    ({}, "exactly one of --checkpoint V.pt and --random-weights"),
    ({"checkpoint": Path("V.pt"), "random_weights": True, "profile": "tiny"}, "exactly one of"),
    ({"random_weights": True}, "--random-weights needs --profile"),
    ({"checkpoint": Path("V.pt"), "profile": "huge"}, "profile 'huge' is not one of"),
])
def test_bad_options_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        ExportOptions(out=Path("o"), **kw)


@pytest.mark.parametrize("argv, match", [
    (["--out", "o"], "exactly one of --checkpoint V.pt and --random-weights"),
    (["--random-weights", "--checkpoint", "x.pt", "--profile", "tiny", "--out", "o"], "exactly one of"),
    (["--random-weights", "--out", "o"], "--random-weights needs --profile"),
])
def test_the_command_reports_a_bad_choice_of_weights(argv, match, capsys):
    assert main(["export", *argv]) == 2
    assert match in capsys.readouterr().err
