"""Choose the edge image size by measurement: INT8 end-to-end p50 for one candidate on 2 threads vs the budget.

    drivever world --out /tmp/w1080 --split navtest --logs 4 --tiny --image-size 1920x1080
    python perf/edge_sweep.py --data /tmp/w1080 --split navtest --out edge_sweep.json [--sizes 126x224,...]

For each per-camera size (H x W, multiples of 14, about the paper's aspect ratio) it exports the paper-preset
encoder (random "lively" weights) at that size, quantizes it (static QDQ U8S8, MinMax on rendered scenes of the
split, the docs/onnx-notes.md recipe) and times, interleaved: preprocessing of four 1920x1080 camera JPEGs to
that size (runtime.preprocess: reduced decode, the cameras on `--threads` threads), the FP32 and INT8 encoder,
and end to end INT8 with the gate open (preprocess -> INT8 encoder -> INT8 confidence + refinement for one
candidate, the worst case, in one call). The JPEGs are the probe scene's (the split must have 1920x1080 images:
`drivever world --image-size 1920x1080`), or with --noise-jpegs `profiling.synthetic_inputs.synthetic_jpegs` textured
noise (~750 kB each, the pessimistic decode case). The chosen size is the largest whose end-to-end INT8 p50 fits
the budget. Not a test: pytest does not collect it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent / "verifier"))

SIZES = ((98, 168), (112, 196), (126, 224), (140, 238), (154, 266), (168, 294))
SOURCE_HW = (1080, 1920)  # NAVSIM's camera JPEGs


def _sizes(text):
    return [tuple(int(v) for v in s.split("x")) for s in text.split(",")]


def _session(path, threads=2):
    from runtime.session import inference_session, session_options

    return inference_session(path, session_options(threads))  # as the Verifier


def interleaved(fns: dict, rounds: int, warmup: int = 2, max_seconds: float = 60.0) -> dict:
    for f in fns.values():
        for _ in range(warmup):
            f()
    times = {k: [] for k in fns}
    t_end = time.perf_counter() + max_seconds
    for r in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and r >= 2:
            break
    return {k: {"p50": 1e3 * float(np.median(v)), "p90": 1e3 * float(np.percentile(v, 90)), "rounds": len(v)}
            for k, v in times.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--split", required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--sizes", type=_sizes, default=list(SIZES))
    p.add_argument("--samples", type=int, default=8, help="calibration scenes")
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--budget-ms", type=float, default=80.0)
    p.add_argument("--threads", type=int, default=2, help="ORT intra-op and preprocessing threads (default 2)")
    p.add_argument("--noise-jpegs", action="store_true",
                   help="time preprocessing on synthetic 1920x1080 noise JPEGs instead of the probe scene's")
    p.add_argument("--attention-int8", action="store_true", help="also time INT8 with the attention MatMuls quantized")
    args = p.parse_args(argv)

    import builders

    from calibration.data import load_samples, pick_tokens, split_scene_tokens
    from calibration.quantize import QuantConfig, quantize_graph
    from calibration.reader import EncoderReader, HeadsReader, encode_all, head_feeds
    from profiling.synthetic_inputs import candidates
    from export.onnx_export import export_graph, fold_layerscale, fold_lora
    from runtime.contract import HEAD_GRAPHS, IMAGE_MEAN, IMAGE_STD, IMAGES
    from runtime.preprocess import Preprocessing

    from profiling.roofline import matmul_peak

    work = Path(tempfile.mkdtemp(prefix="edge_sweep."))
    peak_before = matmul_peak("int8", args.threads, seconds=1.0)
    print(f"INT8 matmul peak: {peak_before['gmacs_per_s']:.1f} GMAC/s (load {os.getloadavg()[0]:.1f})", flush=True)
    model = builders.random_model("paper")
    cams = model.cfg.camera_order
    samples = load_samples(args.data, args.split, cams, pick_tokens(split_scene_tokens(args.data, args.split),
                                                                    args.samples + 1))
    probe, calib = samples[0], samples[1:]
    if args.noise_jpegs:
        from profiling.synthetic_inputs import synthetic_jpegs

        jpegs = synthetic_jpegs(work / "jpegs", SOURCE_HW[::-1])
    else:
        jpegs = probe.images
    from runtime.preprocess import jpeg_size

    for c, path in jpegs.items():
        if jpeg_size(Path(path).read_bytes()) != SOURCE_HW:
            raise ValueError(f"{path} ({c}) is not a {SOURCE_HW[1]}x{SOURCE_HW[0]} JPEG: write the split with "
                             "`drivever world --image-size 1920x1080` or pass --noise-jpegs")
    jpeg_kb = [round(os.path.getsize(p) / 1024) for p in jpegs.values()]
    rows = []
    heads = None
    for h, w in args.sizes:
        t0 = time.perf_counter()
        m = builders.random_model("paper", (h, w))
        d = work / f"{h}x{w}"
        d.mkdir()
        export_graph(fold_layerscale(fold_lora(m)), "encoder", d / "encoder.onnx")  # as export_model does
        pre = Preprocessing((h, w), cams, IMAGE_MEAN, IMAGE_STD, threads=args.threads)
        reader = EncoderReader(calib, pre)
        qinfo = quantize_graph(d / "encoder.onnx", d / "encoder.int8.onnx", QuantConfig(), reader)
        sess = {k: _session(d / f, args.threads) for k, f in (("fp32", "encoder.onnx"), ("int8", "encoder.int8.onnx"))}
        if args.attention_int8:
            quantize_graph(d / "encoder.onnx", d / "encoder.int8att.onnx",
                           QuantConfig(name="attention-int8", exclude_attention=False), reader)
            sess["int8_attention"] = _session(d / "encoder.int8att.onnx", args.threads)
        x = {IMAGES: pre(probe.images)[None]}
        if heads is None:  # the heads do not depend on the image size: export + quantize once
            for g in HEAD_GRAPHS:
                export_graph(m, g, work / f"{g}.onnx")
            toks = encode_all(d / "encoder.onnx", reader, 2)
            hr = HeadsReader(calib, toks, 16)
            for g in HEAD_GRAPHS:
                quantize_graph(work / f"{g}.onnx", work / f"{g}.int8.onnx", QuantConfig(), hr)
            tok = sess["fp32"].run(None, x)[0][0]
            cand = candidates(1)
            feeds = head_feeds(tok, probe, cand)
            hs = {f"{g}_{q}": _session(work / (f"{g}.int8.onnx" if q == "int8" else f"{g}.onnx"), args.threads)
                  for g in HEAD_GRAPHS for q in ("fp32", "int8")}
            heads = interleaved({k: (lambda s=s: s.run(None, feeds)) for k, s in hs.items()}, 200, 20)
            print("heads N=1:", {k: round(v["p50"], 3) for k, v in heads.items()}, flush=True)
        def e2e_int8(enc=sess["int8"]):  # gate open: both heads run on the one candidate
            tokens = enc.run(None, {IMAGES: pre(jpegs)[None]})[0][0]
            f = head_feeds(tokens, probe, cand)
            return [hs[f"{g}_int8"].run(None, f) for g in HEAD_GRAPHS]

        fns = {"preprocess": lambda: pre(jpegs)}
        fns.update({f"encoder_{k}": (lambda s=s: s.run(None, x)) for k, s in sess.items()})
        fns["e2e_int8"] = e2e_int8
        t = interleaved(fns, args.rounds)
        heads_int8 = heads["confidence_int8"]["p50"] + heads["refinement_int8"]["p50"]
        est = t["preprocess"]["p50"] + t["encoder_int8"]["p50"] + heads_int8
        e2e = t["e2e_int8"]["p50"]
        from profiling.roofline import encoder_macs

        row = {"size": [h, w], "patches_per_camera": (h // 14) * (w // 14),
               "encoder_gmacs": encoder_macs(replace(m.cfg).to_dict()) / 1e9,
               "timings_ms": t, "heads_int8_n1_ms": heads_int8, "sum_of_stage_p50s_ms": est,
               "e2e_int8_p50_ms": e2e, "int8_speedup": t["encoder_fp32"]["p50"] / t["encoder_int8"]["p50"],
               "meets_budget": e2e <= args.budget_ms, "quantized": qinfo["matmul_gemm_quantized"],
               "load_average": list(os.getloadavg()), "seconds": round(time.perf_counter() - t0, 1)}
        rows.append(row)
        print(f"{h}x{w}: pre {t['preprocess']['p50']:.1f} ms, encoder fp32 {t['encoder_fp32']['p50']:.1f} / int8 "
              f"{t['encoder_int8']['p50']:.1f} ms" + (f" / int8+attention {t['encoder_int8_attention']['p50']:.1f}"
                                                      if args.attention_int8 else "") +
              f", heads {heads_int8:.2f} ms (sum {est:.1f}) -> e2e int8 p50 {e2e:.1f} / p90 "
              f"{t['e2e_int8']['p90']:.1f} ms (load {os.getloadavg()[0]:.1f})", flush=True)
        del sess
    ok = [r for r in rows if r["meets_budget"]]
    best = max(ok, key=lambda r: r["size"][0] * r["size"][1]) if ok else None
    out = {"budget_ms": args.budget_ms, "heads_n1": heads, "rows": rows, "chosen": best and best["size"],
           "data": str(args.data), "split": args.split, "threads": args.threads, "jpeg_kb": jpeg_kb,
           "jpegs": "noise" if args.noise_jpegs else "probe scene",
           "int8_matmul_peak_before_after": [peak_before, matmul_peak("int8", args.threads, seconds=1.0)]}
    args.out.write_text(json.dumps(out, indent=1))
    print("chosen:", out["chosen"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
