"""`calibrate` / `profile` as stage functions over options dataclasses; the CLI only parses into them."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from calibration import commands as cc
from calibration.stages import STAGES
from drivever.cli import build_parser
from drivever.stage import Command


def _parse(cmd: Command, argv: list[str]):
    return cmd.parse(cmd.add_arguments(argparse.ArgumentParser()).parse_args(argv))


def test_parser_defaults_are_the_dataclass_defaults():
    calib, prof = cc.COMMANDS
    o = _parse(calib, ["--onnx", "o", "--data", "d", "--split", "s"])
    assert o == cc.CalibrateOptions(onnx=Path("o"), data=Path("d"), split="s")
    p = _parse(prof, ["--onnx", "o", "--out", "r.md"])
    assert p == cc.ProfileOptions(onnx=Path("o"), out=Path("r.md"))
    assert p.stages == STAGES == cc.PROFILE_STAGES and p.n == (1, 16, 64, 256)


def test_arguments_fill_every_field_by_name():
    calib, prof = cc.COMMANDS
    o = _parse(calib, ["--onnx", "o", "--data", "d", "--split", "s", "--method", "percentile", "--samples", "3",
                       "--per-channel", "--eval-split", "e", "--eval-samples", "5", "--candidates", "4", "--heads",
                       "fp32", "--threads", "1", "--report", "r.json", "--debug-layers", "--seed", "7"])
    assert (o.method, o.samples, o.per_channel, o.eval_split, o.eval_samples, o.candidates, o.heads, o.threads,
            o.report, o.debug_layers, o.seed) == ("percentile", 3, True, "e", 5, 4, "fp32", 1, Path("r.json"), True, 7)
    p = _parse(prof, ["--onnx", "o", "--out", "r.md", "--n", "1,64", "--threads", "1,2", "--rounds", "4",
                      "--stages", "heads,encoder", "--compare", "old"])
    assert (p.n, p.threads, p.rounds, p.stages, p.compare) == ((1, 64), (1, 2), 4, ("heads", "encoder"), Path("old"))
    fields = {f.name for f in dataclasses.fields(cc.ProfileOptions)}
    assert fields == {"onnx", "out", "n", "threads", "rounds", "max_seconds", "stages", "warmup", "checkpoint",
                      "data", "split", "compare"}


@pytest.mark.parametrize("kw, match", [
    ({"samples": 0}, "samples must be an integer >= 1"),
    ({"eval_samples": -1}, "eval_samples must be"),
    ({"candidates": 0}, "candidates must be"),
    ({"method": "kl"}, "method 'kl' is not one of"),
    ({"heads": "int4"}, "heads 'int4' is not one of"),
])
def test_calibrate_options_reject_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        cc.CalibrateOptions(onnx=Path("o"), data=Path("d"), split="s", **kw)


@pytest.mark.parametrize("kw, match", [
    ({"rounds": 0}, "rounds must be >= 1"),
    ({"n": ()}, "must be non-empty positive"),
    ({"stages": ("decode",)}, r"unknown stages \['decode'\]"),
])
def test_profile_options_reject_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        cc.ProfileOptions(onnx=Path("o"), out=Path("r.md"), **kw)


def test_bad_stage_list_is_an_argument_error():
    with pytest.raises(SystemExit):
        cc.add_profile_arguments(argparse.ArgumentParser()).parse_args(["--onnx", "o", "--out", "r", "--stages", "x"])


def test_cli_mounts_the_commands():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for cmd in cc.COMMANDS:
        assert sub.choices[cmd.name].get_default("func") is cmd


def test_calibrate_stage_passes_every_option(monkeypatch, tmp_path):
    import calibration.calibrate as cal

    seen = {}

    def fake(onnx_dir, data_root, split, **kw):
        seen.update(kw, onnx_dir=onnx_dir, data_root=data_root, split=split)
        return {"accepted": None}

    monkeypatch.setattr(cal, "calibrate", fake)
    o = cc.CalibrateOptions(onnx=tmp_path, data=tmp_path / "d", split="s", samples=3, candidates=5, seed=2,
                            log=print)
    assert cc.calibrate(o) == {"accepted": None}
    assert seen == {"onnx_dir": tmp_path, "data_root": tmp_path / "d", "split": "s", "method": "minmax",
                    "samples": 3, "per_channel": False, "eval_split": None, "eval_samples": 64, "n_candidates": 5,
                    "heads": "auto", "threads": 2, "seed": 2, "report": None, "debug_layers": False,
                    "scene_filter": o.scene_filter, "log": print}
    assert cc.run_calibrate(o) == 1  # nothing accepted: exit status 1
