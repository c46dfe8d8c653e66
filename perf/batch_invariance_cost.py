"""Cost of the batch-invariant simulator contractions: scorer time per call with them and with the BLAS matmuls
they replaced (`x @ M.T` and the strictly-upper-triangular prefix-sum matmul), interleaved in one process so that
the ratio is measured under the same machine load. Same scenes and candidates as test_scoring_throughput.py.

    python perf/batch_invariance_cost.py [--reps 30]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from scoring import simulation
from scoring.golden import default_golden_root, load_golden
from scoring.pdm_score import score_candidates

SCENES = {"pdms-v1.1": "pdms-v1.1/A1_stopped_car_3lane.json", "epdms-v2": "epdms-v2/F1_human_overtakes_parked_car.json"}
FIXED = (simulation.rowwise_apply, simulation._exclusive_cumsum)
BLAS = (lambda x, m: x @ m.T, lambda x: x @ np.triu(np.ones((x.shape[-1],) * 2), k=1))


def _use(variant) -> None:
    simulation.rowwise_apply, simulation._exclusive_cumsum = variant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=30, help="timed calls per variant and case (interleaved)")
    args = ap.parse_args()
    print("| metric | N | BLAS matmul (before) | fixed order (after) | after / before |\n|---|---:|---:|---:|---:|")
    for metric, rel in SCENES.items():
        scene = load_golden(default_golden_root() / rel)
        base = np.stack(list(scene.candidates.values()))
        for n in (1, 16, 64):
            rng = np.random.default_rng(0)
            jitter = rng.normal(0, 0.05, (n, 8, 3)) * (np.arange(n) >= len(base))[:, None, None]
            cands = base[np.arange(n) % len(base)] + jitter
            times = {"blas": [], "fixed": []}
            for _ in range(3):  # warm-up
                score_candidates(scene.cache, cands, metric)
            for _ in range(args.reps):
                for name, variant in (("blas", BLAS), ("fixed", FIXED)):
                    _use(variant)
                    t0 = time.perf_counter()
                    score_candidates(scene.cache, cands, metric)
                    times[name].append(time.perf_counter() - t0)
            _use(FIXED)
            b, f = np.median(times["blas"]), np.median(times["fixed"])
            print(f"| {metric} | {n} | {b * 1e3:.2f} ms ({n / b:,.0f}/s) | {f * 1e3:.2f} ms ({n / f:,.0f}/s) "
                  f"| {f / b:.3f} |")


if __name__ == "__main__":
    main()
