"""`drivever profile` (stages/profile.py over profiling/profile.py): the options are the command line and the only
home of the defaults; the report of a calibrated onnx_dir; the timed stages; the roofline's MACs."""
from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
from pathlib import Path

import numpy as np
import pytest

import profiling.compare
import profiling.profile
from drivever.cli import build_parser, main as drivever_main
from profiling.stage_timers import STAGES, VERIFIER_STAGES
from stages.profile import STAGE, ProfileOptions, run


def _parse(argv: list[str]) -> ProfileOptions:
    return STAGE.parse(STAGE.add_arguments(argparse.ArgumentParser()).parse_args(argv))


def test_the_timed_stages_start_with_the_verifiers_own():
    from runtime.verifier import STAGES as RUNTIME_STAGES

    assert VERIFIER_STAGES == tuple(s for s in RUNTIME_STAGES if s != "total")
    assert STAGES == ("preprocess", "encoder", "confidence", "refinement", "heads", "e2e_closed", "e2e_open")


def test_parser_defaults_and_arguments():
    p = _parse(["--onnx", "o", "--out", "r.md"])
    assert p == ProfileOptions(onnx=Path("o"), out=Path("r.md"))
    assert p.stages == STAGES and p.n == (1, 16, 64, 256) and p.threads == (2,)
    p = _parse(["--onnx", "o", "--out", "r.md", "--n", "1,64", "--threads", "1,2", "--rounds", "4", "--max-seconds",
                "3", "--stages", "heads,encoder", "--warmup", "1", "--checkpoint", "V.pt", "--data", "d", "--split",
                "s", "--compare", "old"])
    assert p == ProfileOptions(onnx=Path("o"), out=Path("r.md"), n=(1, 64), threads=(1, 2), rounds=4, max_seconds=3.0,
                               stages=("heads", "encoder"), warmup=1, checkpoint=Path("V.pt"), data=Path("d"),
                               split="s", compare=Path("old"))
    assert STAGE.parse(build_parser().parse_args(STAGE.command_line(p)[1:])) == p


@pytest.mark.parametrize("kw, match", [
    ({"rounds": 0}, "rounds must be >= 1"),
    ({"n": ()}, "must be non-empty positive"),
    ({"stages": ("decode",)}, r"unknown stages \['decode'\]"),
])
def test_options_reject_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        ProfileOptions(onnx=Path("o"), out=Path("r.md"), **kw)


@pytest.mark.parametrize("argv", [["--stages", "x"], ["--n", "0"], ["--threads", "a"]])
def test_bad_lists_are_argument_errors(argv):
    with pytest.raises(SystemExit):
        _parse(["--onnx", "o", "--out", "r", *argv])


def test_the_library_repeats_no_default_of_the_stage(monkeypatch):
    """profile() takes every option without a default of its own; compare() those --compare sets."""
    params = inspect.signature(profiling.profile.profile).parameters
    assert all(p.default is inspect.Parameter.empty for p in params.values())
    seen = {}
    monkeypatch.setattr(profiling.profile, "profile", lambda onnx, out, **kw: seen.update(kw, onnx=onnx, out=out))
    o = ProfileOptions(onnx=Path("o"), out=Path("r.md"), n=(1, 4), rounds=3)
    run(o)
    renamed = {"n_values": "n"}
    assert {renamed.get(k, k) for k in seen} == {f.name for f in dataclasses.fields(ProfileOptions)} - {"compare"}
    assert all(seen[k] == getattr(o, renamed.get(k, k)) for k in seen)
    set_by_stage = ("threads", "rounds", "n_values", "max_seconds", "log")
    cparams = inspect.signature(profiling.compare.compare).parameters
    assert all(cparams[k].default is inspect.Parameter.empty for k in set_by_stage)


def test_profile_command_writes_report(tiny_int8, tmp_path, capsys):
    assert drivever_main(["profile", "--onnx", str(tiny_int8), "--out", str(tmp_path / "r.md"), "--n", "1,4",
                          "--rounds", "2", "--max-seconds", "1"]) == 0
    md = (tmp_path / "r.md").read_text()
    assert "Verdict" in md and "int8" in md and "Roofline" in md and "p50 / p90 / p99" in md
    assert (tmp_path / "r.png").stat().st_size > 1000
    raw = json.loads((tmp_path / "r.json").read_text())
    assert raw["results"]["int8|2|e2e_open|1"]["times_s"]
    from profiling.cpu import cpu_description

    cpu = cpu_description()
    assert (raw["machine"]["cpu"], raw["machine"]["isa"], raw["machine"]["isa_class"]) == (
        cpu.model, list(cpu.isa), cpu.isa_class) and cpu.model in md
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # written atomically


def test_torch_eager_heads_agree_with_the_onnx_graphs(tiny_checkpoint, tiny_fp32):
    """The profile's torch row runs the same weights with the same inputs (its command one-hot included)."""
    import torch

    from profiling.stage_timers import OrtStages, TorchStages
    from profiling.synthetic_inputs import COMMAND
    from runtime.contract import N_COMMANDS

    t, o = TorchStages(tiny_checkpoint, tiny_fp32, threads=1), OrtStages(tiny_fp32, threads=1)
    assert t.cmd.dtype == torch.float32 and t.cmd.tolist() == [[float(i == COMMAND) for i in range(N_COMMANDS)]]
    for stage in ("confidence", "refinement"):
        with torch.inference_mode():
            got = t.make(stage, 3)().numpy()
        np.testing.assert_allclose(got, o.make(stage, 3)(), atol=1e-4)


def test_roofline_macs_scale():
    from models.config import paper
    from profiling.roofline import encoder_macs, head_macs

    c = paper().to_dict()
    assert 5e11 < encoder_macs(c) < 2e12  # ~0.9 TMAC at 672x1148
    assert head_macs(c, "confidence", 64) > 20 * head_macs(c, "confidence", 1)


def test_matmul_peak_measures_the_kernel_it_names():
    from profiling.roofline import matmul_input, matmul_peak, matmul_session

    for dtype in ("fp32", "int8"):
        sess = matmul_session(dtype, 16, 32, 8, threads=1)
        (y,) = sess.run(None, {"A": matmul_input(dtype, 16, 32)})
        assert y.shape == (16, 8) and y.dtype == (np.float32 if dtype == "fp32" else np.int32)
        r = matmul_peak(dtype, 1, size=(64, 64, 64), seconds=0.05)
        assert r["runs"] >= 5 and r["gmacs_per_s"] >= r["gmacs_per_s_median"] > 0
