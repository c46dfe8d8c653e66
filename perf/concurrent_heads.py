"""What `Verifier(concurrent_heads=True)` buys: both heads at N = 1 and one gate-open scene end to end, with and
without it, on ONNX Runtime, timed interleaved in one process (a drift hits both alike); prints p50 per cell.

    python perf/concurrent_heads.py [--onnx ONNX_DIR | --size 126x224] [--rounds 40] [--threads 2]

Without --onnx it exports the random-weight edge architecture at --size with timing INT8 graphs (as `drivever
profile --edge-sizes` does) into a temp folder.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path


def main(argv=None) -> int:
    from profiling.edge_size import build_edge_dir, parse_size
    from profiling.profile import E2E_SOURCE
    from profiling.stage_timers import VerifierStages
    from profiling.synthetic_inputs import synthetic_jpegs
    from runtime.manifest import read_manifest

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--onnx", type=Path, help="an onnx_dir (default: a random-weight edge export at --size)")
    ap.add_argument("--size", default="126x224", help="HxW of the random-weight edge export (default 126x224)")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # random weights: the UntrainedModelWarning is expected
    with tempfile.TemporaryDirectory() as tmp:
        onnx = a.onnx or build_edge_dir(Path(tmp) / "edge", parse_size(a.size))
        images = synthetic_jpegs(Path(tmp) / "jpegs", E2E_SOURCE)
        cells = {}
        for precision in (p for p in ("fp32", "int8") if p in read_manifest(onnx).graphs):
            for concurrent in (False, True):
                st = VerifierStages(onnx, precision, a.threads, images, concurrent_heads=concurrent)
                for stage in ("heads", "e2e_open"):
                    cells[(precision, stage, concurrent)] = st.make(stage, 1)
        for f in cells.values():
            f(), f()
        times = {k: [] for k in cells}
        for r in range(a.rounds):
            for k in (list(cells) if r % 2 == 0 else list(cells)[::-1]):
                t0 = time.perf_counter()
                cells[k]()
                times[k].append(time.perf_counter() - t0)
    print(f"{onnx}: p50 [ms] over {a.rounds} interleaved rounds, ONNX Runtime, {a.threads} threads, one candidate")
    for precision, stage in dict.fromkeys((p, s) for p, s, _ in cells):
        seq, conc = (1e3 * statistics.median(times[(precision, stage, c)]) for c in (False, True))
        print(f"  {precision} {stage:8s}: one after the other {seq:7.2f}, concurrent {conc:7.2f} ({seq / conc:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
