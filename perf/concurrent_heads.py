"""Both heads at N = 1, as the Verifier runs them: FP32 and the calibration ladder's INT8 head kinds (static,
dynamic per-channel, blockwise: calibration/calibrate.py HEAD_KINDS), one after the other and with
`concurrent_heads=True`, timed interleaved in one process on ONNX Runtime (a drift hits every cell alike); prints
p50 (p10) per cell.

    python perf/concurrent_heads.py [--onnx ONNX_DIR | --size 126x224 [--shared-kv]] [--rounds 40] [--threads 2]
                                    [--no-e2e]

Without --onnx it exports the random-weight edge architecture at --size (with --shared-kv: heads that read
scene_kv.onnx's keys/values) with timing INT8 graphs, as `drivever profile --edge-sizes` does, into a temp folder,
and adds the other head kinds as precisions `int8-dynamic` and `int8-blockwise` (the `int8` encoder with those
heads). With --onnx it times the precisions that onnx_dir lists.
Stages: `heads` (scene known: a shared-K/V Verifier reuses its K/V), `heads_new_scene` (shared K/V only: the K/V
remade every call) and `e2e_open` (four 1920x1080 JPEGs to the refined trajectory, gate open; its encoder runs
evict the heads' weights from the caches between head calls, as in a real scene loop; `--no-e2e` leaves it out).
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path


def add_head_kinds(onnx_dir: Path) -> None:
    """List the `int8` encoder with dynamic and with blockwise INT8 heads as precisions `int8-<kind>` (neither
    needs calibration data)."""
    from calibration.calibrate import head_config
    from calibration.quantize import QuantConfig, quantize_graph
    from runtime.contract import HEAD_GRAPHS
    from runtime.manifest import add_precision_variant, read_manifest

    m = read_manifest(onnx_dir)
    for kind in ("dynamic", "blockwise"):
        cfg = head_config(kind, QuantConfig())
        files = {g: e.file for g, e in m.graphs["int8"].items()}
        for g in HEAD_GRAPHS:
            files[g] = f"{g}.{kind}.onnx"
            quantize_graph(m.graph_path("fp32", g), onnx_dir / files[g], cfg)
        add_precision_variant(onnx_dir, f"int8-{kind}", files, {"configuration": f"{cfg.name} heads (for timing)"})


def main(argv=None) -> int:
    from profiling.edge_size import build_edge_dir, parse_size
    from profiling.profile import E2E_SOURCE
    from profiling.stage_timers import NEW_SCENE_HEADS, VerifierStages
    from profiling.synthetic_inputs import synthetic_jpegs
    from runtime.manifest import read_manifest

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--onnx", type=Path, help="an onnx_dir (default: a random-weight edge export at --size)")
    ap.add_argument("--size", default="126x224", help="HxW of the random-weight edge export (default 126x224)")
    ap.add_argument("--shared-kv", action="store_true", help="the random-weight export shares the scene K/V")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-e2e", action="store_true", help="time the heads only (their weights stay in the caches)")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # random weights: the UntrainedModelWarning is expected
    with tempfile.TemporaryDirectory() as tmp:
        onnx = a.onnx
        if onnx is None:
            onnx = build_edge_dir(Path(tmp) / "edge", parse_size(a.size), shared_kv=a.shared_kv)
            add_head_kinds(onnx)
        m = read_manifest(onnx)
        images = synthetic_jpegs(Path(tmp) / "jpegs", E2E_SOURCE)
        stages = ("heads",) + ((NEW_SCENE_HEADS,) if m.scene_kv_shape else ()) + (() if a.no_e2e else ("e2e_open",))
        cells = {}
        for precision in m.graphs:
            for concurrent in (False, True):
                st = VerifierStages(onnx, precision, a.threads, images, concurrent_heads=concurrent)
                for stage in stages:
                    cells[(precision, stage, concurrent)] = st.make(stage, 1)
        for f in cells.values():
            f(), f()
        times = {k: [] for k in cells}
        for r in range(a.rounds):
            for k in (list(cells) if r % 2 == 0 else list(cells)[::-1]):
                t0 = time.perf_counter()
                cells[k]()
                times[k].append(time.perf_counter() - t0)
    print(f"{onnx}{' (shared scene K/V)' if m.scene_kv_shape else ''}: p50 (p10) [ms] over {a.rounds} interleaved "
          f"rounds, ONNX Runtime, {a.threads} threads, one candidate")
    for precision, stage in dict.fromkeys((p, s) for p, s, _ in cells):
        (seq, seq10), (conc, conc10) = (
            (1e3 * statistics.median(t), 1e3 * sorted(t)[len(t) // 10]) for t in
            (times[(precision, stage, c)] for c in (False, True)))
        print(f"  {precision:14s} {stage:15s}: one after the other {seq:7.2f} ({seq10:6.2f}), "
              f"concurrent {conc:7.2f} ({conc10:6.2f}) ({seq / conc:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
