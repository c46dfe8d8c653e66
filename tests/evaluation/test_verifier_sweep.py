"""The verifier sweep's bookkeeping: the held-out filter keeps exactly the held-out logs' challenging scenes, the
table prints each variant x planner row, and missing inputs name the command that makes them."""
from __future__ import annotations

import pytest

from evaluation.verifier_sweep import COLUMNS, VARIANTS, _heldout_filter, format_table, main
from scenes.scene_filters import read_scene_filter


def test_heldout_filter_keeps_the_held_out_logs_challenging_scenes(tmp_path, log_filter):
    path = _heldout_filter(log_filter, {"logB", "logC"}, tmp_path / "heldout.json")
    doc = read_scene_filter(path)
    assert doc["tokens"] == ["b1", "c1"]  # b2 was not challenging, logA is a training log
    assert doc["rule"]["name"] == "verifier-heldout" and doc["rule"]["held_out_logs"] == ["logB", "logC"]
    assert doc["scenes"]["a1"]["reason"] == "verifier sweep: a training log"
    assert doc["scenes"]["b2"]["reason"] == "constant velocity solves it"


def test_format_table_one_row_per_variant_and_planner():
    cell = {"delta": 0.25, "low": 0.01, "high": 0.58}
    result = {"held_out_scenes": 3, "train_scenes": 7, "variants": {
        "direction": {"planners": {"ego-mlp": {"original": 74.56, "refined_share": 0.187,
                                               **{c: cell for c in COLUMNS}}}}}}
    result["variants"]["direction-p24"] = {"planners": {"ego-mlp": {
        "original": 74.56, "refined_share": 0.18, "drivever-fp32": cell, "minus_first": {"delta": 0.18, "low": -0.1,
                                                                                           "high": 0.5}}}}
    lines = format_table(result)
    assert lines[-1] == "direction-p24 - direction (+ DriveVer, paired): ego-mlp +0.18 [-0.10, +0.50]"
    assert lines[3].endswith("| +0.25 [+0.01, +0.58] | — | — | — | — | — | — |")  # only the product column
    assert lines[0].startswith("held-out navtrain: 3 challenging scenes") and "7 scenes" in lines[0]
    assert lines[2].startswith("| direction | ego-mlp | 74.56 | 18.7% | +0.25 [+0.01, +0.58] |")
    assert lines[2].count("+0.25 [+0.01, +0.58]") == len(COLUMNS)


def test_missing_recipe_sweep_output_and_unknown_variants_are_named(tmp_path):
    assert {"direction", "residual"} <= set(VARIANTS)
    with pytest.raises(FileNotFoundError, match="recipe_sweep"):
        main(["--data", str(tmp_path), "--planners", str(tmp_path / "sweep"), "--out", str(tmp_path / "o")])
    with pytest.raises(ValueError, match="unknown variants"):
        main(["--data", str(tmp_path), "--planners", str(tmp_path), "--out", str(tmp_path), "--variants", "nope"])
