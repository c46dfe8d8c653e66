"""Choose the edge image size by measurement: INT8 end-to-end p50 for one candidate on 2 threads vs the budget.

    python perf/edge_sweep.py --data /tmp/navtest50 --split navtest --out edge_sweep.json [--sizes 168x294,...]

For each per-camera size (H x W, multiples of 14, about the paper's aspect ratio) it exports the paper-preset
encoder (random "lively" weights) at that size, quantizes it (static QDQ U8S8, MinMax on rendered scenes of the
split, the docs/onnx-notes.md recipe) and times, interleaved: preprocessing of the scene's four 640x360 JPEGs to
that size, the FP32 and INT8 encoder, and the INT8 heads for one candidate (confidence + refinement: the gate
open, the worst case). The estimate is the sum of the p50s; the chosen size is then checked end to end with
`drivever profile` on a full export. Not a test: pytest does not collect it.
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

SIZES = ((112, 196), (168, 294), (196, 336), (224, 378), (252, 434), (280, 476), (336, 574))


def _sizes(text):
    return [tuple(int(v) for v in s.split("x")) for s in text.split(",")]


def _session(path, threads=2):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # as the Verifier
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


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
    p.add_argument("--attention-int8", action="store_true", help="also time INT8 with the attention MatMuls quantized")
    args = p.parse_args(argv)

    import builders

    from calibration.data import load_samples, pick_tokens, split_scene_tokens
    from calibration.quantize import QuantConfig, quantize_graph
    from calibration.reader import EncoderReader, HeadsReader, encode_all, head_feeds
    from calibration.stages import candidates
    from export.onnx_export import export_graph, fold_layerscale, fold_lora
    from runtime.contract import HEAD_GRAPHS, IMAGE_MEAN, IMAGE_STD, IMAGES
    from runtime.preprocess import Preprocessing

    work = Path(tempfile.mkdtemp(prefix="edge_sweep."))
    model = builders.random_model("paper")
    cams = model.cfg.camera_order
    samples = load_samples(args.data, args.split, cams, pick_tokens(split_scene_tokens(args.data, args.split),
                                                                    args.samples + 1))
    probe, calib = samples[0], samples[1:]
    rows = []
    heads = None
    for h, w in args.sizes:
        t0 = time.perf_counter()
        m = builders.random_model("paper", (h, w))
        d = work / f"{h}x{w}"
        d.mkdir()
        export_graph(fold_layerscale(fold_lora(m)), "encoder", d / "encoder.onnx")  # as export_model does
        pre = Preprocessing((h, w), cams, IMAGE_MEAN, IMAGE_STD)
        reader = EncoderReader(calib, pre)
        qinfo = quantize_graph(d / "encoder.onnx", d / "encoder.int8.onnx", QuantConfig(), reader)
        sess = {"fp32": _session(d / "encoder.onnx"), "int8": _session(d / "encoder.int8.onnx")}
        if args.attention_int8:
            quantize_graph(d / "encoder.onnx", d / "encoder.int8att.onnx",
                           QuantConfig(name="attention-int8", exclude_attention=False), reader)
            sess["int8_attention"] = _session(d / "encoder.int8att.onnx")
        x = {IMAGES: pre(probe.images)[None]}
        if heads is None:  # the heads do not depend on the image size: export + quantize once
            for g in HEAD_GRAPHS:
                export_graph(m, g, work / f"{g}.onnx")
            toks = encode_all(d / "encoder.onnx", reader, 2)
            hr = HeadsReader(calib, toks, 16)
            for g in HEAD_GRAPHS:
                quantize_graph(work / f"{g}.onnx", work / f"{g}.int8.onnx", QuantConfig(), hr)
            tok = sess["fp32"].run(None, x)[0][0]
            feeds = head_feeds(tok, probe, candidates(1))
            hs = {f"{g}_{q}": _session(work / (f"{g}.int8.onnx" if q == "int8" else f"{g}.onnx"))
                  for g in HEAD_GRAPHS for q in ("fp32", "int8")}
            heads = interleaved({k: (lambda s=s: s.run(None, feeds)) for k, s in hs.items()}, 200, 20)
            print("heads N=1:", {k: round(v["p50"], 3) for k, v in heads.items()}, flush=True)
        fns = {"preprocess": lambda: pre(probe.images)}
        fns.update({f"encoder_{k}": (lambda s=s: s.run(None, x)) for k, s in sess.items()})
        t = interleaved(fns, args.rounds)
        heads_int8 = heads["confidence_int8"]["p50"] + heads["refinement_int8"]["p50"]
        est = t["preprocess"]["p50"] + t["encoder_int8"]["p50"] + heads_int8
        from calibration.roofline import encoder_macs

        row = {"size": [h, w], "patches_per_camera": (h // 14) * (w // 14),
               "encoder_gmacs": encoder_macs(replace(m.cfg).to_dict()) / 1e9,
               "timings_ms": t, "heads_int8_n1_ms": heads_int8, "estimate_e2e_int8_ms": est,
               "int8_speedup": t["encoder_fp32"]["p50"] / t["encoder_int8"]["p50"],
               "meets_budget": est <= args.budget_ms, "quantized": qinfo["matmul_gemm_quantized"],
               "load_average": list(os.getloadavg()), "seconds": round(time.perf_counter() - t0, 1)}
        rows.append(row)
        print(f"{h}x{w}: pre {t['preprocess']['p50']:.1f} ms, encoder fp32 {t['encoder_fp32']['p50']:.1f} / int8 "
              f"{t['encoder_int8']['p50']:.1f} ms" + (f" / int8+attention {t['encoder_int8_attention']['p50']:.1f}"
                                                      if args.attention_int8 else "") +
              f", heads {heads_int8:.2f} ms -> e2e ~{est:.1f} ms (load {os.getloadavg()[0]:.1f})", flush=True)
        del sess
    ok = [r for r in rows if r["meets_budget"]]
    best = max(ok, key=lambda r: r["size"][0] * r["size"][1]) if ok else None
    out = {"budget_ms": args.budget_ms, "heads_n1": heads, "rows": rows, "chosen": best and best["size"],
           "data": str(args.data), "split": args.split}
    args.out.write_text(json.dumps(out, indent=1))
    print("chosen:", out["chosen"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
