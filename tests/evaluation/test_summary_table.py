"""The README summary rows come from report.json: percentages, signed deltas with intervals, and clear errors."""
import json

import pytest

from evaluation.summary_table import main, summary_rows


def _variant(mean, d, lo, hi, n=4):
    return {"mean": mean, "delta": {"mean": d, "low": lo, "high": hi, "level": 0.95, "n": n}}


def _report():
    return {
        "scenes": {"navtrain": 10, "navtest": 4},
        "planners": {
            "human": {"pdms": {"original": 0.9677, "drivever-fp32": _variant(0.9533, -0.0144, -0.0323, -0.0009)}},
            "constant-velocity": {"pdms": {"original": 0.1365, "drivever-fp32": _variant(0.1473, 0.0107, -0.0001, 0.0322)}},
        },
        "unfiltered": {"constant-velocity": {"scenes": 9, "pdms": {
            "original": 0.5385, "drivever-fp32": _variant(0.5387, 0.0001, -0.0155, 0.0161, 9)}}},
    }


def test_rows_are_percent_and_signed_points_in_the_benchmark_planner_order():
    lines = summary_rows(_report()).splitlines()
    assert "all 9 navtest scenes" in lines[0]
    # constant velocity comes before the human (the tables' planner order), whatever the report's key order
    assert lines[2] == "| constant velocity | 13.65 | +1.07 [-0.01, +3.22] | 53.85 | +0.01 [-1.55, +1.61] |"
    assert lines[3] == "| human | 96.77 | -1.44 [-3.23, -0.09] |  |  |"


def test_not_a_report_and_missing_file_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="not a benchmark report: no 'planners'"):
        summary_rows({"scenes": {}})
    with pytest.raises(FileNotFoundError, match="report.json"):
        main([str(tmp_path / "nope.json")])
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        main([str(bad)])


def test_main_prints_the_table(tmp_path, capsys):
    f = tmp_path / "report.json"
    f.write_text(json.dumps(_report()))
    assert main([str(f)]) == 0
    assert "| constant velocity | 13.65 |" in capsys.readouterr().out


def test_wide_rows_add_int8_refined_share_no_gate_and_blank_cameras():
    r = _report()
    cv = r["planners"]["constant-velocity"]
    cv["refined_rate"] = 0.975
    cv["pdms"]["drivever-int8"] = _variant(0.1473, 0.0107, -0.0001, 0.0322)
    cv["pdms"]["no-confidence"] = _variant(0.16, 0.0226, 0.0121, 0.0344)
    cv["pdms"]["no-images"] = _variant(0.18, 0.0341, 0.0198, 0.0492)
    lines = summary_rows(r, wide=True).splitlines()
    assert lines[0].count("|") == lines[2].count("|") == 9
    assert lines[2] == ("| constant velocity | 13.65 | +1.07 [-0.01, +3.22] | +1.07 [-0.01, +3.22] | 97.5% | "
                        "+2.26 [+1.21, +3.44] | +3.41 [+1.98, +4.92] | 53.85 / +0.01 [-1.55, +1.61] |")
    assert lines[3].endswith("|  |  |  |  |  |")  # the human has no INT8/no-gate/blank rows nor unfiltered entry here
