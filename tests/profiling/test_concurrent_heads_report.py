"""perf/concurrent_heads.py: the cells it times, the fastest-heads verdict, and the report it writes."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("concurrent_heads", ROOT / "perf" / "concurrent_heads.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _cell(p50: float) -> dict[str, float]:
    return {"p10": p50 - 0.1, "p50": p50, "p90": p50 + 0.1}


def test_fastest_heads_is_the_lowest_heads_p50_of_either_mode(script):
    rows = script.report_rows({("fp32", "heads", False): _cell(5.0), ("fp32", "heads", True): _cell(3.0),
                               ("int8", "heads", False): _cell(2.5), ("int8", "heads", True): _cell(1.9),
                               ("int8", "e2e_open", False): _cell(90.0), ("int8", "e2e_open", True): _cell(0.5)})
    assert [(r["precision"], r["stage"]) for r in rows] == [("fp32", "heads"), ("int8", "heads"), ("int8", "e2e_open")]
    best = script.fastest_heads(rows)  # an end-to-end cell never counts as heads
    assert (best["precision"], best["mode"], best["p50_ms"], best["meets_goal"]) == ("int8", "concurrent", 1.9, True)
    rows[1]["concurrent"] = _cell(2.2)
    assert script.fastest_heads(rows)["meets_goal"] is False  # 2.2 > 2 ms, and 2.5 sequential too


def test_report_of_a_real_dir(script, tiny_int8, tmp_path, capsys):
    out = tmp_path / "perf"
    assert script.main(["--onnx", str(tiny_int8), "--rounds", "3", "--precisions", "int8", "--no-e2e",
                        "--out", str(out)]) == 0
    (md,) = out.glob("heads-*.md")
    assert md.name.endswith("-no-e2e.md")  # heads alone: not the report of a run between end-to-end calls
    report = json.loads(md.with_suffix(".json").read_text())
    assert report["command"].startswith("python perf/concurrent_heads.py --onnx ")
    assert report["rounds"] == 3 and report["machine"]["cpu_class"] in md.name
    assert sorted(report["matmul_peaks"]) == ["after", "before"]
    assert all(v > 0 for p in report["matmul_peaks"].values() for v in p.values())
    (row,) = report["rows"]
    assert (row["precision"], row["stage"]) == ("int8", "heads")
    for mode in ("sequential", "concurrent"):
        c = row[mode]
        assert 0 < c["p10"] <= c["p50"] <= c["p90"]
    text = md.read_text()
    assert f"Written by `{report['command']}` at code revision" in text and "**Fastest heads:** int8," in text
    assert "fastest heads: int8" in capsys.readouterr().out


def test_unknown_precision_is_refused_by_name(script, tiny_int8, capsys):
    with pytest.raises(SystemExit):
        script.main(["--onnx", str(tiny_int8), "--precisions", "int4", "--no-e2e"])
    assert "--precisions int4: not in" in capsys.readouterr().err


def test_each_block_runs_alone_and_every_cell_gets_its_rounds(script, monkeypatch):
    """A (precision, mode) block's calls never interleave with another block's, and every cell is called `rounds`
    times besides two warm-up calls per pass."""
    import profiling.stage_timers as st

    calls = []

    class FakeStages:
        def __init__(self, onnx, precision, threads, images, concurrent_heads):
            self.block = (precision, concurrent_heads)

        def make(self, stage, n):
            return lambda: calls.append((self.block, stage))

    monkeypatch.setattr(st, "VerifierStages", FakeStages)
    rounds, stages = 7, ("heads", "e2e_open")
    cells = script.time_cells(Path("unused"), ["fp32", "int8"], stages, 2, rounds, {})
    assert sorted(cells) == sorted((p, s, c) for p in ("fp32", "int8") for s in stages for c in (False, True))
    visits = []  # runs of consecutive calls of one block
    for block, stage in calls:
        if not visits or visits[-1][0] != block:
            visits.append((block, []))
        visits[-1][1].append(stage)
    # every block once per pass; the alternating order makes a pass end with the block the next one starts with
    assert len(visits) == 4 * script.PASSES - (script.PASSES - 1)
    assert visits[0][1][:4] == ["heads", "heads", "e2e_open", "e2e_open"]  # warm-ups first
    for block in {b for b, _ in visits}:
        done = [s for b, r in visits if b == block for s in r]
        assert done.count("heads") == done.count("e2e_open") == 2 * script.PASSES + rounds  # warm-ups + rounds
