"""`drivever calibrate` (stages/calibrate.py): its options are its command line and the only home of its defaults,
and `--out` writes a calibrated copy that appears whole or not at all."""
from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
from pathlib import Path

import pytest

import calibration.calibrate as cal
from drivever.cli import build_parser
from evaluation.results_writer import code_revision
from stages.calibrate import STAGE, CalibrateOptions, main, run


def _parse(argv: list[str]) -> CalibrateOptions:
    return STAGE.parse(STAGE.add_arguments(argparse.ArgumentParser()).parse_args(argv))


def test_parser_defaults_are_the_dataclass_defaults():
    assert _parse(["--onnx", "o", "--data", "d", "--split", "s"]) == CalibrateOptions(onnx=Path("o"), data=Path("d"),
                                                                                       split="s")


def test_arguments_fill_every_field_by_name():
    o = _parse(["--onnx", "o", "--data", "d", "--split", "s", "--out", "c", "--method", "percentile", "--samples",
                "3", "--per-channel", "--eval-split", "e", "--eval-samples", "5", "--scene-filter", "all",
                "--candidates", "4", "--heads", "fp32", "--threads", "1", "--report", "r.json", "--debug-layers",
                "--seed", "7", "--engines", "onnxruntime,openvino:bf16"])
    assert o == CalibrateOptions(onnx=Path("o"), data=Path("d"), split="s", out=Path("c"), method="percentile",
                                 samples=3, per_channel=True, eval_split="e", eval_samples=5, scene_filter="all",
                                 candidates=4, heads="fp32", threads=1, report=Path("r.json"), debug_layers=True,
                                 seed=7, engines=("onnxruntime", "openvino:bf16"))
    assert STAGE.parse(build_parser().parse_args(STAGE.command_line(o)[1:])) == o


@pytest.mark.parametrize("kw, match", [
    ({"samples": 0}, "samples must be an integer >= 1"),
    ({"eval_samples": -1}, "eval_samples must be"),
    ({"candidates": 0}, "candidates must be"),
    ({"method": "kl"}, "method 'kl' is not one of"),
    ({"heads": "int4"}, "heads 'int4' is not one of"),
    ({"engines": ()}, "engines must name distinct engines"),
    ({"engines": ("onnxruntime:bf16",)}, "needs engine 'openvino'"),
])
def test_options_reject_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        CalibrateOptions(onnx=Path("o"), data=Path("d"), split="s", **kw)


@pytest.mark.parametrize("argv", [["--method", "kl"], ["--samples", "0"], ["--heads", "int4"], ["--engines", "x"]])
def test_bad_arguments_are_argument_errors(argv):
    with pytest.raises(SystemExit):
        _parse(["--onnx", "o", "--data", "d", "--split", "s", *argv])


def test_the_cli_mounts_the_stage():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert sub.choices["calibrate"].get_default("func") is STAGE


def test_the_library_takes_every_option_and_repeats_no_default(monkeypatch, tmp_path):
    """calibration.calibrate.calibrate has no defaults of its own: the stage passes every option, by name."""
    params = inspect.signature(cal.calibrate).parameters
    assert all(p.default is inspect.Parameter.empty for p in params.values())
    seen = {}

    def fake(onnx_dir, data_root, split, **kw):
        seen.update(kw, onnx_dir=onnx_dir, data_root=data_root, split=split)
        return {"accepted": None}

    monkeypatch.setattr(cal, "calibrate", fake)
    o = CalibrateOptions(onnx=tmp_path, data=tmp_path / "d", split="s", samples=3, candidates=5, seed=2)
    assert run(o) == {"accepted": None}
    assert seen.pop("command") == " ".join(STAGE.command_line(o))  # the report's "Written by" line
    assert seen.pop("code_revision") == code_revision()
    fields = {f.name for f in dataclasses.fields(CalibrateOptions)}
    renamed = {"onnx_dir": "onnx", "data_root": "data"}
    assert {renamed.get(k, k) for k in seen} == fields == {renamed.get(k, k) for k in params} - {"command",
                                                                                                 "code_revision"}
    assert all(seen[k] == getattr(o, renamed.get(k, k)) for k in seen)
    assert main(o) == 1  # nothing accepted: exit status 1


@pytest.fixture
def fake_calibration(monkeypatch):
    """calibrate() with its quantization replaced: writes an INT8 file into the folder it is given (or fails)."""
    calls = []

    def quantize_and_check(folder, shown, data_root, split, **kw):
        calls.append((folder, shown))
        (folder / "encoder.int8.onnx").write_bytes(b"int8")
        if split == "fail":
            raise RuntimeError("quantization failed")
        return {"onnx_dir": str(shown), "accepted": None}

    def write_report(result, path):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(result))

    monkeypatch.setattr(cal, "quantize_and_check", quantize_and_check)
    monkeypatch.setattr(cal, "write_report", write_report)
    return calls


def _options(onnx, out, split="s", **kw):
    return CalibrateOptions(onnx=onnx, out=out, data=Path("d"), split=split, log=lambda s: None, **kw)


def test_out_writes_a_calibrated_copy_and_leaves_onnx_as_it_was(tiny_fp32, tmp_path, fake_calibration):
    before = sorted(p.name for p in tiny_fp32.iterdir())
    out = tmp_path / "calibrated"
    report = run(_options(tiny_fp32, out))
    assert report["onnx_dir"] == str(out)  # the report names the copy where it ends up, not its temp folder
    assert sorted(p.name for p in tiny_fp32.iterdir()) == before
    assert (out / "encoder.int8.onnx").read_bytes() == b"int8"
    assert sorted(p.name for p in out.iterdir()) == sorted(before + ["calibration_report.json", "encoder.int8.onnx"])
    assert (out / "manifest.json").read_bytes() == (tiny_fp32 / "manifest.json").read_bytes()
    assert json.loads((out / "calibration_report.json").read_text())["onnx_dir"] == str(out)
    (folder, shown), = fake_calibration
    assert shown == out and folder.parent == out.parent and folder != out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibrated"]  # no temp folder left
    # a rerun replaces the onnx_dir there; a report elsewhere is written after the copy is in place
    (out / "stale.txt").write_text("from the previous run")
    run(_options(tiny_fp32, out, report=tmp_path / "r" / "report.json"))
    assert not (out / "stale.txt").exists() and (out / "encoder.int8.onnx").is_file()
    assert not (out / "calibration_report.json").exists()
    assert json.loads((tmp_path / "r" / "report.json").read_text())["onnx_dir"] == str(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibrated", "r"]


def test_a_failed_calibration_leaves_no_folder(tiny_fp32, tmp_path, fake_calibration):
    with pytest.raises(RuntimeError, match="quantization failed"):
        run(_options(tiny_fp32, tmp_path / "calibrated", split="fail"))
    assert list(tmp_path.iterdir()) == []
    old = tmp_path / "old"  # an earlier calibrated copy stays as it was
    run(_options(tiny_fp32, old))
    with pytest.raises(RuntimeError):
        run(_options(tiny_fp32, old, split="fail"))
    assert (old / "calibration_report.json").is_file() and sorted(p.name for p in tmp_path.iterdir()) == ["old"]


def test_out_refuses_a_folder_that_is_not_an_onnx_dir(tiny_fp32, tmp_path, fake_calibration):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "keep.jpg").write_bytes(b"x")
    with pytest.raises(ValueError, match="exists and is not an onnx_dir"):
        run(_options(tiny_fp32, other))
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        run(_options(tiny_fp32, tmp_path / "file"))
    with pytest.raises(ValueError, match="inside one another"):
        run(_options(tiny_fp32, tiny_fp32 / "int8"))
    assert (other / "keep.jpg").read_bytes() == b"x" and not fake_calibration
    assert not (tiny_fp32 / "int8").exists()


def test_a_bad_onnx_dir_fails_before_anything_is_copied(tmp_path, fake_calibration):
    with pytest.raises(FileNotFoundError):
        run(_options(tmp_path / "missing", tmp_path / "out"))
    assert not (tmp_path / "out").exists() and not fake_calibration


def test_the_calibrated_copy_is_a_calibrated_onnx_dir(calibrated, tiny_fp32):
    """The real `--out` run of conftest: INT8 listed in the copy, the source onnx_dir FP32 only."""
    out, report = calibrated
    assert report["onnx_dir"] == str(out) and report["accepted"]
    assert set(json.loads((out / "manifest.json").read_text())["graphs"]) == {"fp32", "int8"}
    assert set(json.loads((tiny_fp32 / "manifest.json").read_text())["graphs"]) == {"fp32"}
    assert not any(p.name.endswith(".int8.onnx") or p.name.startswith(".") for p in tiny_fp32.iterdir())
    assert not any(p.name.startswith(".") for p in out.iterdir())


def test_int8_is_accepted_per_engine(tiny_fp32, world, tmp_path):
    """--engines onnxruntime,openvino: every rung is measured on both (the INT8 graphs on the engine, the FP32
    reference on ONNX Runtime); the accepted one passed on both, and the report and the manifest say so per engine."""
    pytest.importorskip("openvino", reason="openvino is not installed (pip install \".[openvino]\")")
    out = tmp_path / "onnx"
    r = run(CalibrateOptions(onnx=tiny_fp32, out=out, data=world, split="mini", samples=3, eval_samples=3,
                             candidates=8, heads="fp32", engines=("onnxruntime", "openvino"), log=lambda s: None))
    assert r["engines"] == ["onnxruntime", "openvino"] and r["accepted"]
    eng = r["accepted"]["metrics"]["engines"]
    assert list(eng) == ["onnxruntime", "openvino"] and all(x["accepted"] and x["precision"] == "int8"
                                                            for x in eng.values())
    for x in eng.values():
        assert x["gate_agreement"] >= 0.99 and x["direction_cosine_mean"] >= 0.99
    for t in r["tried"]:  # accepted means accepted on every engine
        assert t["metrics"]["accepted"] == all(x["accepted"] for x in t["metrics"]["engines"].values())
    notes = json.loads((out / "manifest.json").read_text())["precision_notes"]["int8"]
    assert notes["engines"] == eng
    md = (out / "calibration_report.md").read_text()
    assert "precision int8, on `onnxruntime`, `openvino`" in md and "| openvino | int8 |" in md
