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
    o = _parse(["--checkpoint", "V.pt", "--profile", "edge", "--image-size", "126x224", "--out", "o"])
    assert o == ExportOptions(out=Path("o"), checkpoint=Path("V.pt"), profile="edge", image_size=(126, 224))
    assert STAGE.command_line(o)[-2:] == ["--image-size", "126x224"] and _parse(STAGE.command_line(o)[2:]) == o


@pytest.mark.parametrize("kw, match", [
    ({}, "exactly one of --checkpoint V.pt and --random-weights"),
    ({"checkpoint": Path("V.pt"), "random_weights": True, "profile": "tiny"}, "exactly one of"),
    ({"random_weights": True}, "--random-weights needs --profile"),
    ({"checkpoint": Path("V.pt"), "profile": "huge"}, "profile 'huge' is not one of"),
    ({"checkpoint": Path("V.pt"), "profile": "paper", "image_size": (126, 224)}, "--image-size 126x224 goes with "
                                                                                 "--profile edge"),
    ({"checkpoint": Path("V.pt"), "image_size": (126, 224)}, "goes with --profile edge"),
])
def test_bad_options_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        ExportOptions(out=Path("o"), **kw)


@pytest.mark.parametrize("argv, match", [
    (["--out", "o"], "exactly one of --checkpoint V.pt and --random-weights"),
    (["--random-weights", "--checkpoint", "x.pt", "--profile", "tiny", "--out", "o"], "exactly one of"),
    (["--random-weights", "--out", "o"], "--random-weights needs --profile"),
    (["--random-weights", "--profile", "edge", "--image-size", "100x224", "--out", "o"], "100"),
])
def test_the_command_reports_a_bad_choice_of_weights(argv, match, capsys):
    assert main(["export", *argv]) == 2
    assert match in capsys.readouterr().err


def test_the_edge_export_takes_the_image_size(tmp_path):
    """--profile edge --image-size HxW: the encoder input (the position table resampled), the manifest and the
    runtime's preprocessing follow the size."""
    import json

    from runtime import Verifier

    out = tmp_path / "onnx"
    assert main(["export", "--random-weights", "--profile", "edge", "--image-size", "42x70", "--out", str(out),
                 "--skip-encoder-check"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["profile"] == "edge" and m["image_size"] == [42, 70] and m["model_config"]["image_size"] == [42, 70]
    assert m["image_size_override"]["to"] == [42, 70]
    assert m["graphs"]["fp32"]["encoder"]["inputs"][0]["shape"] == ["B", 4, 3, 42, 70]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        v = Verifier(out, threads=1)
    assert v.preprocessing.image_hw == (42, 70)
