"""`export_onnx(ExportOptions)`: the export stage's options; the script only parses its arguments into them."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from drivever.stage import options_from_args
from export.to_onnx import ExportOptions, add_arguments


def _parse(argv):
    return options_from_args(ExportOptions, add_arguments(argparse.ArgumentParser()).parse_args(argv))


def test_arguments_parse_into_the_options():
    assert _parse(["--checkpoint", "V.pt", "--out", "o"]) == ExportOptions(out=Path("o"), checkpoint=Path("V.pt"))
    o = _parse(["--random-weights", "--profile", "edge", "--seed", "3", "--out", "o", "--threshold", "0.6",
                "--alpha", "0.2", "--realtime-budget-ms", "50", "--skip-encoder-check", "--no-lora-fold"])
    assert o == ExportOptions(out=Path("o"), random_weights=True, profile="edge", seed=3, threshold=0.6, alpha=0.2,
                              realtime_budget_ms=50.0, check_encoder=False, lora_fold=False)


@pytest.mark.parametrize("kw, match", [
    ({}, "exactly one of checkpoint and random_weights"),
    ({"checkpoint": Path("V.pt"), "random_weights": True, "profile": "tiny"}, "exactly one of"),
    ({"random_weights": True}, "random_weights needs a profile"),
    ({"checkpoint": Path("V.pt"), "profile": "huge"}, "profile 'huge' is not one of"),
])
def test_bad_options_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        ExportOptions(out=Path("o"), **kw)
