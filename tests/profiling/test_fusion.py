"""`python -m profiling.fusion`: node counts of the graphs as exported and as ONNX Runtime runs them."""
from __future__ import annotations

import pytest

from profiling.fusion import LEVELS, fusion_report, main, optimized_counts


def test_counts_per_level(tiny_fp32, tmp_path):
    report = fusion_report(tiny_fp32)
    assert set(report) == {"encoder", "confidence", "refinement"}
    for g, levels in report.items():
        assert tuple(levels) == LEVELS
        # the export has ONNX ops only; ORT's extended level fuses Gelu with its bias Add (BiasGelu, a contrib op)
        assert "MatMul" in levels["exported"] and "BiasGelu" not in levels["exported"]
        assert "BiasGelu" not in levels["basic"] and levels["extended"].get("BiasGelu", 0) > 0, g
        assert sum(levels["extended"].values()) < sum(levels["exported"].values())
    assert main([str(tiny_fp32), "--out", str(tmp_path / "f.md")]) == 0
    md = (tmp_path / "f.md").read_text()
    assert "## encoder" in md and "| **total** |" in md


def test_bad_level_and_precision(tiny_fp32):
    with pytest.raises(ValueError, match="level 'fast' is not one of"):
        optimized_counts(tiny_fp32 / "encoder.onnx", "fast")
    with pytest.raises(ValueError, match="lists no int8 graphs"):
        fusion_report(tiny_fp32, "int8")
