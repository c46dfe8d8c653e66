"""Resident memory of one Verifier process over many `refine` calls from camera JPEGs (is it flat?).

    python perf/rss_refine.py --onnx ONNX_DIR [--precision int8 --engine openvino --calls 10000 --every 500] --out rss.json

Loads the Verifier, then calls `refine` from four synthetic JPEGs (1920x1080 by default, gate open, one
candidate; with --reuse-tokens from the scene tokens of one encode, the heads path only) and samples VmRSS from /proc/self/status every --every calls; the peak is VmHWM (the JPEGs are made in a child process, so it is the Verifier's). Not a test.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _status_kb(key: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--onnx", required=True, type=Path)
    p.add_argument("--precision", default="int8")
    p.add_argument("--engine", default="onnxruntime", help="engine spec (runtime.engines.parse_engine), e.g. openvino")
    p.add_argument("--calls", type=int, default=10_000)
    p.add_argument("--every", type=int, default=500)
    p.add_argument("--source", default="1920x1080", help="WxH of the synthetic camera JPEGs")
    p.add_argument("--reuse-tokens", action="store_true",
                   help="encode the JPEGs once and call refine(None, ..., scene_tokens=...): the heads path only")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)

    from profiling.synthetic_inputs import COMMAND, EGO, GATE_OPEN, candidates, synthetic_jpegs
    from runtime import Verifier
    from runtime.contract import CAMERA_ORDER
    from runtime.engines import parse_engine

    w, h = (int(v) for v in args.source.split("x"))
    jpeg_dir = Path(tempfile.gettempdir()) / f"drivever-rss-{w}x{h}"
    jpegs = {c: jpeg_dir / f"{c}_{w}x{h}.jpg" for c in CAMERA_ORDER}  # synthetic_jpegs' names
    if not all(p.is_file() for p in jpegs.values()):
        # made in a child process, so this process's peak (VmHWM) is the Verifier's and not the JPEG encoder's;
        # `/usr/bin/time -v` counts the child too: run once to make them, then time a second run
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            jpegs = pool.submit(synthetic_jpegs, jpeg_dir, (w, h)).result()
    rss = [{"calls": 0, "rss_mb": _status_kb("VmRSS") / 1024}]
    engine, inference_precision = parse_engine(args.engine)
    v = Verifier(args.onnx, precision=args.precision, threads=2, engine=engine, inference_precision=inference_precision)
    traj = candidates(1)[0]
    rss.append({"calls": 0, "rss_mb": _status_kb("VmRSS") / 1024, "after": "load"})
    tokens = v.encode(jpegs) if args.reuse_tokens else None
    images = None if args.reuse_tokens else jpegs
    t0 = time.perf_counter()
    for i in range(1, args.calls + 1):
        v.refine(images, EGO, COMMAND, traj, scene_tokens=tokens, threshold=GATE_OPEN)
        if i % args.every == 0 or i == args.calls:
            rss.append({"calls": i, "rss_mb": _status_kb("VmRSS") / 1024, "hwm_mb": _status_kb("VmHWM") / 1024,
                        "s": round(time.perf_counter() - t0, 1)})
            print(rss[-1], flush=True)
    after_warm = [r["rss_mb"] for r in rss if r["calls"] >= args.every]
    out = {"onnx_dir": str(args.onnx), "precision": args.precision, "engine": v.engine, "calls": args.calls,
           "source": [w, h],
           "reuse_tokens": args.reuse_tokens,
           "samples": rss, "peak_rss_mb": _status_kb("VmHWM") / 1024,
           "growth_after_first_sample_mb": (after_warm[-1] - after_warm[0]) if after_warm else None}
    print(json.dumps({k: out[k] for k in ("engine", "peak_rss_mb", "growth_after_first_sample_mb", "calls")}))
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
