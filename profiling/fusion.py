"""Node counts of an onnx_dir's graphs as exported and after ONNX Runtime's load-time fusions.

    python -m profiling.fusion ONNX_DIR [--precision fp32|int8] [--out FUSION.md]

ORT optimises every graph when a session is created (basic: constant folding, redundant nodes; extended: Gelu,
LayerNorm, MatMul+Add -> Gemm / FusedMatMul, QDQ -> QLinear* / MatMulIntegerToFloat; all: + layout). The graph it
actually runs is saved with `optimized_model_filepath` and counted per op type, so "what fused and what did not"
is read off the table rather than assumed.
"""
from __future__ import annotations

import argparse
import collections
import sys
import tempfile
from pathlib import Path
from typing import Any

from scenes.atomic import atomic_write_bytes

LEVELS = ("exported", "basic", "extended", "all")


def op_counts(path: str | Path) -> collections.Counter:
    import onnx

    return collections.Counter(n.op_type for n in onnx.load(str(path), load_external_data=False).graph.node)


def optimized_counts(path: str | Path, level: str) -> collections.Counter:
    """Op counts of the graph ORT runs at `level` (basic | extended | all), saved by a throwaway session."""
    from runtime.session import inference_session, session_options

    if level not in LEVELS[1:]:
        raise ValueError(f"level {level!r} is not one of {LEVELS[1:]}")
    with tempfile.TemporaryDirectory() as tmp:
        # quiet: the "hardware specific" notice of level all is expected here
        inference_session(path, session_options(1, optimization=level, optimized_model_path=Path(tmp) / "opt.onnx",
                                                quiet=True))
        return op_counts(Path(tmp) / "opt.onnx")


def fusion_report(onnx_dir, precision: str = "fp32") -> dict[str, Any]:
    """{graph: {level: {op: count}}} for every graph of `precision` in the manifest."""
    from runtime.manifest import read_manifest

    m = read_manifest(onnx_dir)
    if precision not in m.graphs:
        raise ValueError(f"{onnx_dir} lists no {precision} graphs (has {list(m.graphs)})")
    out: dict[str, Any] = {}
    for g in m.graphs[precision]:
        path = m.graph_path(precision, g)
        out[g] = {"exported": dict(op_counts(path))}
        for level in LEVELS[1:]:
            out[g][level] = dict(optimized_counts(path, level))
    return out


def markdown(report: dict[str, Any], title: str) -> str:
    lines = [f"# Node counts: {title}", ""]
    for g, levels in report.items():
        ops = sorted({op for c in levels.values() for op in c}, key=lambda op: -levels["exported"].get(op, 0))
        lines += [f"## {g}", "", "| op | " + " | ".join(LEVELS) + " |", "|---|" + "---|" * len(LEVELS),
                  "| **total** | " + " | ".join(str(sum(levels[lv].values())) for lv in LEVELS) + " |"]
        lines += [f"| {op} | " + " | ".join(str(levels[lv].get(op, 0)) for lv in LEVELS) + " |" for op in ops]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("onnx_dir", type=Path)
    p.add_argument("--precision", default="fp32")
    p.add_argument("--out", type=Path, default=None, help="write the Markdown table here (default: print it)")
    args = p.parse_args(argv)
    md = markdown(fusion_report(args.onnx_dir, args.precision), f"`{args.onnx_dir}` ({args.precision})")
    if args.out:
        atomic_write_bytes(args.out, md.encode())
    else:
        print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
