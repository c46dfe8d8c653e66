"""`drivever profile --onnx NEW --compare OLD`: both onnx_dirs timed interleaved in one process, ratio table."""
from __future__ import annotations

import json
import shutil

import pytest

from drivever.cli import main as drivever_main
from profiling.compare import compare


@pytest.fixture
def old_dir(tiny_fp32, tmp_path):
    """The same graphs under a manifest from before the JPEG decode key (full decode), as an older export."""
    out = tmp_path / "old"
    shutil.copytree(tiny_fp32, out)
    raw = json.loads((out / "manifest.json").read_text())
    del raw["preprocessing"]["jpeg_decode"]
    (out / "manifest.json").write_text(json.dumps(raw))
    return out


def test_compare_times_both_dirs_interleaved(tiny_fp32, old_dir, tmp_path):
    r = compare(tiny_fp32, old_dir, tmp_path / "cmp.md", threads=2, rounds=3, n_values=(1, 4), max_seconds=300.0,
                warmup=1, log=lambda s: None)
    assert r["precision"] == "fp32" and r["rounds"] == 3
    assert r["jpeg_decode"] == {"old": "full", "new": "reduced"} and r["source_size"] == [1920, 1080]
    stages = [row["stage"] for row in r["rows"]]
    assert stages == ["preprocess", "encoder", "heads N=1", "heads N=4", "heads new scene N=1", "heads new scene N=4",
                      "e2e_open N=1"]
    for row in r["rows"]:
        assert row["old"]["rounds"] == row["new"]["rounds"] == 3  # one call of each per round
        assert row["ratio_p50"] == pytest.approx(row["new"]["p50"] / row["old"]["p50"])
    enc = r["rows"][1]
    assert 0 < enc["old_fraction_of_peak"] and 0 < enc["new_fraction_of_peak"]
    heads = {row["stage"]: row for row in r["rows"] if row["stage"].startswith("heads")}
    assert all(0 < row["new_fraction_of_peak"] for row in heads.values())
    md = (tmp_path / "cmp.md").read_text()
    assert "| stage | old p50 / p90 [ms] | new p50 / p90 [ms] | new / old (p50) |" in md and "(full JPEG decode)" in md
    assert json.loads((tmp_path / "cmp.json").read_text())["rows"][0]["stage"] == "preprocess"


def test_compare_from_the_command_line(tiny_fp32, old_dir, tmp_path, capsys):
    assert drivever_main(["profile", "--onnx", str(tiny_fp32), "--compare", str(old_dir), "--out",
                          str(tmp_path / "c.md"), "--n", "1", "--rounds", "2"]) == 0
    out = capsys.readouterr().out
    assert "new/old" in out and "e2e_open N=1" in out
    assert json.loads((tmp_path / "c.json").read_text())["rounds"] == 2
    with pytest.raises(ValueError, match="lists no int8 graphs"):
        compare(tiny_fp32, old_dir, tmp_path / "x.md", threads=1, rounds=1, n_values=(1,), max_seconds=1.0,
                log=print, precision="int8")


def _report(peak, enc_ms=50.0, e2e_ms=70.0, budget=80.0):
    from models.config import paper

    cfg = paper().to_dict()
    cfg["image_size"] = [98, 168]
    res = {"int8|2|encoder|": {"p50": enc_ms, "p90": enc_ms, "p99": enc_ms},
           "int8|2|e2e_open|1": {"p50": e2e_ms, "p90": e2e_ms, "p99": e2e_ms}}
    return {"backends": ["fp32", "int8"], "threads": [2], "n_values": [1], "budget_ms": budget, "results": res,
            "peaks": {"int8@2": {"gmacs_per_s": peak}}, "model_config": cfg, "lora_in_graph": False}


def test_verdict_names_the_largest_size_that_fits_on_a_slow_machine():
    from profiling.profile import edge_sizes, largest_fitting_size, verdict
    from profiling.roofline import encoder_macs

    r = _report(peak=69.0, enc_ms=40.0, e2e_ms=50.0)
    v = verdict(r)
    fit = v["size_estimate"]
    assert v["slow_machine"] and "69 GMAC/s, below the 300 GMAC/s class" in v["text"]
    assert f"{fit['size'][0]}x{fit['size'][1]}" in v["text"]
    sizes = edge_sizes(14)
    i = sizes.index(tuple(fit["size"]))
    cfg = r["model_config"]
    base = encoder_macs(cfg, lora=False)
    est = [10.0 + 40.0 * encoder_macs(dict(cfg, image_size=list(s)), lora=False) / base for s in sizes[i:i + 2]]
    assert est[0] == pytest.approx(fit["estimate_ms"]) and est[0] <= 80.0 < est[1]  # the largest that fits
    assert tuple(fit["size"]) > (98, 168)  # 30 ms of budget left over: a larger grid fits
    fast = verdict(_report(peak=500.0))
    assert "slow_machine" not in fast and "below the" not in fast["text"]
    assert largest_fitting_size(_report(69.0, enc_ms=50.0, e2e_ms=200.0), "int8", 2, 200.0) is None
