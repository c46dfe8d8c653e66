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
import profiling.edge_size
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
    assert p.stages == STAGES and p.n == (1, 16, 64, 256) and p.threads == (2,) and p.engine == ("onnxruntime",)
    p = _parse(["--edge-sizes", "98x168,126X224", "--engine", "onnxruntime,openvino:bf16,auto", "--out", "docs/perf",
                "--budget-ms", "50"])
    assert p == ProfileOptions(out=Path("docs/perf"), edge_sizes=("98x168", "126x224"), budget_ms=50.0,
                               engine=("onnxruntime", "openvino:bf16", "auto"))
    assert STAGE.parse(build_parser().parse_args(STAGE.command_line(p)[1:])) == p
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
    ({"engine": ("onnxruntime:bf16",)}, "needs engine 'openvino'"),
    ({"edge_sizes": ("98x168",)}, "exactly one of --onnx ONNX_DIR .* and --edge-sizes"),
    ({"budget_ms": 0.0}, "budget_ms must be > 0"),
])
def test_options_reject_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        ProfileOptions(onnx=Path("o"), out=Path("r.md"), **kw)


def test_options_need_onnx_or_edge_sizes():
    with pytest.raises(ValueError, match="exactly one of --onnx"):
        ProfileOptions(out=Path("r.md"))
    with pytest.raises(ValueError, match="--compare OLD_DIR needs --onnx"):
        ProfileOptions(out=Path("r.md"), edge_sizes=("98x168",), compare=Path("old"))


def test_a_folder_out_is_named_for_the_cpu_class(tmp_path):
    from profiling.cpu import cpu_description
    from stages.profile import report_path

    assert report_path(tmp_path / "r.md") == tmp_path / "r.md"
    assert report_path(tmp_path / "perf") == tmp_path / "perf" / f"{cpu_description().class_name}.md"


@pytest.mark.parametrize("argv", [["--stages", "x"], ["--n", "0"], ["--threads", "a"], ["--engine", "tensorrt"],
                                  ["--engine", "openvino,openvino"], ["--edge-sizes", "98"]])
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
    renamed = {"n_values": "n", "engines": "engine"}
    assert {renamed.get(k, k) for k in seen} == {f.name for f in dataclasses.fields(ProfileOptions)} - {
        "compare", "edge_sizes", "budget_ms"}
    assert all(seen[k] == getattr(o, renamed.get(k, k)) for k in seen)
    set_by_stage = ("threads", "rounds", "n_values", "max_seconds", "log")
    cparams = inspect.signature(profiling.compare.compare).parameters
    assert all(cparams[k].default is inspect.Parameter.empty for k in set_by_stage)
    sparams = inspect.signature(profiling.edge_size.edge_size_sweep).parameters
    assert all(p.default is inspect.Parameter.empty for p in sparams.values())


def test_profile_command_writes_report(tiny_int8, tmp_path, capsys):
    assert drivever_main(["profile", "--onnx", str(tiny_int8), "--out", str(tmp_path / "r.md"), "--n", "1,4",
                          "--rounds", "2", "--max-seconds", "1"]) == 0
    md = (tmp_path / "r.md").read_text()
    assert "Verdict" in md and "int8" in md and "Roofline" in md and "p50 / p90 / p99" in md
    assert (tmp_path / "r.png").stat().st_size > 1000
    raw = json.loads((tmp_path / "r.json").read_text())
    assert raw["results"]["onnxruntime/int8|2|e2e_open|1"]["times_s"]
    assert raw["backends"] == ["onnxruntime/fp32", "onnxruntime/int8"] and raw["verdict"]["backend"] in raw["backends"]
    from profiling.cpu import cpu_description

    cpu = cpu_description()
    assert (raw["machine"]["cpu"], raw["machine"]["isa"], raw["machine"]["isa_class"]) == (
        cpu.model, list(cpu.isa), cpu.isa_class) and cpu.model in md
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # written atomically


def test_torch_eager_heads_agree_with_the_onnx_graphs(tiny_checkpoint, tiny_fp32):
    """The profile's torch row runs the same weights with the same inputs (its command one-hot included)."""
    import torch

    from profiling.stage_timers import VerifierStages, TorchStages
    from profiling.synthetic_inputs import COMMAND
    from runtime.contract import N_COMMANDS

    t, o = TorchStages(tiny_checkpoint, tiny_fp32, threads=1), VerifierStages(tiny_fp32, threads=1)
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


def test_profile_with_concurrent_heads_says_so(tiny_int8, tmp_path):
    """--concurrent-heads: the Verifiers timed are opened with it, and the report says which way the heads ran."""
    o = ProfileOptions(onnx=tiny_int8, out=tmp_path / "r.md", n=(1,), rounds=2, max_seconds=1.0,
                       stages=("heads",), concurrent_heads=True, log=lambda s: None)
    r = run(o)
    assert r["concurrent_heads"] is True and r["results"]["onnxruntime/int8|2|heads|1"]["times_s"]
    assert "Heads: concurrent on ONNX Runtime (`--concurrent-heads`" in (tmp_path / "r.md").read_text()
    assert "--concurrent-heads" in STAGE.command_line(o)
    with pytest.raises(ValueError, match="--concurrent-heads is not taken by --compare"):
        ProfileOptions(onnx=tiny_int8, out=tmp_path / "c.md", compare=tiny_int8, concurrent_heads=True)


def test_profile_times_engines_side_by_side(tiny_int8, tmp_path):
    """--engine onnxruntime,openvino: every (engine, precision) in one run; the verdict names the fastest."""
    pytest.importorskip("openvino", reason="openvino is not installed (pip install \".[openvino]\")")
    r = run(ProfileOptions(onnx=tiny_int8, out=tmp_path / "r.md", n=(1,), rounds=2, max_seconds=1.0,
                           stages=("preprocess", "encoder", "e2e_open"), engine=("onnxruntime", "openvino", "auto"),
                           log=lambda s: None))
    assert r["backends"] == [f"{e}/{p}" for e in ("onnxruntime", "openvino", "auto") for p in ("fp32", "int8")]
    e2e = r["verdict"]["e2e_p50_ms"]
    assert set(e2e) == set(r["backends"]) and r["verdict"]["backend"] == min(e2e, key=e2e.get)
    assert r["machine"]["openvino"] and set(r["auto_choice"]) == {"auto/fp32@2", "auto/int8@2"}
    md = (tmp_path / "r.md").read_text()
    assert "openvino/int8" in md and "Engine `auto` (auto/int8@2): chose" in md and "% of peak" in md


def test_edge_size_sweep_names_the_largest_size_within_the_budget(tmp_path, capsys):
    """Two small sizes measured end to end; with a budget every size meets, the answer is the larger one."""
    from profiling.edge_size import answer_text

    r = run(ProfileOptions(out=tmp_path / "perf", edge_sizes=("28x42", "42x70"), engine=("onnxruntime",), rounds=2,
                           max_seconds=1.0, budget_ms=1e6, log=lambda s: None))
    from profiling.cpu import cpu_description

    md = tmp_path / "perf" / f"{cpu_description().class_name}.md"
    assert md.is_file() and md.with_suffix(".json").is_file()
    assert [row["size"] for row in r["rows"]] == [[28, 42], [42, 70]] and all(x["meets_budget"] for x in r["rows"])
    assert r["answer"]["size"] == [42, 70] and "--profile edge --image-size 42x70" in r["answer_text"]
    row = r["rows"][1]
    assert set(row["backend"]) == {"onnxruntime/fp32", "onnxruntime/int8"} and row["encoder_gmacs"] > 0
    assert all(0 < v["fraction_of_peak"] and v["e2e_p50_ms"] > v["encoder_ms"] for v in row["backend"].values())
    text = md.read_text()
    assert "drivever profile" in text and "code revision" in text and "onnxruntime 1." in text
    assert r["answer_text"] in text
    assert "no size tried meets" in answer_text(dict(r, answer=None))
