"""`drivever profile --edge-sizes 98x168,126x224,...`: the largest edge input size that meets the budget on this
machine, measured (not estimated): what a user runs on the target machine before exporting at that size.

For each per-camera size (H x W) it exports the edge architecture (the paper preset) with seeded random weights at
that size (export.onnx_export.export_random, image_size), adds INT8 graphs quantized with the project's recipe on
synthetic camera JPEGs (`int8_for_timing`: the speed of an INT8 graph does not depend on its scales; `drivever
calibrate` makes the real ones), and times every (engine, precision) of `engines` interleaved in one process:
preprocess of four 1920x1080 JPEGs, the encoder (with its GMAC/s and share of the measured matmul peak of its
dtype), both heads for one candidate and `Verifier.refine` end to end with the gate open for one candidate. A size
meets the budget when its fastest backend's end-to-end p50 does; the answer is the largest such size, and the
report says which engine and precision got there and the export command for it.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from profiling.profile import E2E_SOURCE, backend_label, engine_versions, machine_info, percentiles, split_backend
from profiling.roofline import encoder_macs, lora_in_graph, matmul_peak
from profiling.synthetic_inputs import synthetic_jpegs
from scenes.atomic import atomic_write_bytes

SWEEP_STAGES = ("encoder", "heads", "e2e_open")  # per backend; "preprocess" is timed once per size
CALIBRATION_SAMPLES = 4  # synthetic scenes the timing INT8 graphs are calibrated on
PEAK_SECONDS = 2.0  # each matmul-peak measurement (best run), before and after the sizes


def size_text(hw: Sequence[int]) -> str:
    return f"{int(hw[0])}x{int(hw[1])}"


def parse_size(text: str) -> tuple[int, int]:
    """"126x224" -> (126, 224) (H, W); ValueError naming the bad text."""
    try:
        h, w = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"image size {text!r} is not HxW, e.g. 126x224") from None
    if h < 1 or w < 1:
        raise ValueError(f"image size {text!r} must be positive")
    return h, w


def synthetic_samples(camera_order, n: int, out_dir, size=E2E_SOURCE):
    """n calibration SceneSamples over synthetic JPEGs of `size` (W, H), when no rendered split is at hand."""
    from calibration.data import SceneSample
    from profiling.synthetic_inputs import candidates

    out_dir = Path(out_dir)
    samples = []
    for i in range(n):
        imgs = synthetic_jpegs(out_dir / str(i), size, seed=i)
        samples.append(SceneSample(f"synthetic{i}", "synthetic", {c: imgs[c] for c in camera_order},
                                   np.array([8.0, 0.0, 0.1, 0.0], np.float32), i % 3, candidates(2, seed=i), None))
    return samples


def int8_for_timing(onnx_dir, samples, cfg=None, heads: bool = True, n_candidates: int = 16) -> dict:
    """Static INT8 of the encoder (and heads) of `onnx_dir` on `samples`, listed as `int8` in its manifest with no
    accuracy check: graphs to time, not to drive with (calibration/calibrate.py is the checked path)."""
    from calibration.calibrate import INT8_FILES
    from calibration.quantize import QuantConfig, quantize_graph
    from calibration.reader import EncoderReader, HeadsReader, encode_all, scene_kv_all
    from runtime.contract import HEAD_GRAPHS, SCENE_KV_GRAPH
    from runtime.manifest import add_precision_variant, read_manifest
    from runtime.preprocess import Preprocessing

    onnx_dir = Path(onnx_dir)
    cfg = cfg or QuantConfig()
    m = read_manifest(onnx_dir)
    enc = EncoderReader(samples, Preprocessing.from_manifest(m))
    info = {"encoder": quantize_graph(m.graph_path("fp32", "encoder"), onnx_dir / INT8_FILES["encoder"], cfg, enc)}
    files = {"encoder": INT8_FILES["encoder"]}
    if heads:
        tokens = encode_all(m.graph_path("fp32", "encoder"), enc, 2)
        kv = scene_kv_all(m.graph_path("fp32", SCENE_KV_GRAPH), tokens, 2) if m.scene_kv_shape else None
        hr = HeadsReader(samples, tokens, n_candidates, scene_kv=kv)
        for g in HEAD_GRAPHS:
            info[g] = quantize_graph(m.graph_path("fp32", g), onnx_dir / INT8_FILES[g], cfg, hr)
            files[g] = INT8_FILES[g]
    files.update({g: m.graphs["fp32"][g].file for g in m.graph_names if g not in files})  # FP32 heads, scene_kv
    add_precision_variant(onnx_dir, "int8", files, {"configuration": cfg.name + " (for timing, synthetic JPEGs, "
                                                    "no accuracy check)"})
    return info


def build_edge_dir(out_dir, size: tuple[int, int], seed: int = 0, log: Callable[[str], None] = lambda s: None,
                   shared_kv: bool = False) -> Path:
    """A random-weight edge onnx_dir at `size` (H, W) with FP32 and timing INT8 graphs (`shared_kv`: the heads
    read scene_kv.onnx's keys/values, export.kv_graphs)."""
    from export.onnx_export import export_random
    from runtime.manifest import read_manifest

    import warnings

    from runtime.verifier import UntrainedModelWarning

    out_dir = Path(out_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UntrainedModelWarning)  # random weights on purpose
        export_random(out_dir, "edge", seed, check_encoder=False, image_size=size, shared_kv=shared_kv,
                      log=lambda s: None)
    samples = synthetic_samples(read_manifest(out_dir).camera_order, CALIBRATION_SAMPLES, out_dir / "calibration")
    int8_for_timing(out_dir, samples)
    shutil.rmtree(out_dir / "calibration", ignore_errors=True)
    log(f"  built {size_text(size)}: FP32 + timing INT8 graphs")
    return out_dir


def time_size(onnx_dir, engines: Sequence[str], threads: int, images: dict, rounds: int, max_seconds: float,
              warmup: int = 2, concurrent_heads: bool = False) -> dict[str, Any]:
    """Interleaved timings of one onnx_dir: preprocess once, then every (engine, precision) x SWEEP_STAGES."""
    import warnings

    from profiling.stage_timers import VerifierStages
    from runtime.manifest import read_manifest

    m = read_manifest(onnx_dir)
    backends = [backend_label(e, p) for e in engines for p in ("fp32", "int8") if p in m.graphs]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random weights: the UntrainedModelWarning is expected
        st = {b: VerifierStages(onnx_dir, split_backend(b)[1], threads, images, engine=split_backend(b)[0],
                                concurrent_heads=concurrent_heads) for b in backends}
    fns = {("preprocess", backends[0]): st[backends[0]].make("preprocess")}
    fns.update({(s, b): st[b].make(s, 1) for s in SWEEP_STAGES for b in backends})
    for f in fns.values():
        for _ in range(warmup):
            f()
    times: dict[tuple, list[float]] = {k: [] for k in fns}
    t_end = time.perf_counter() + max_seconds
    for r in range(rounds):
        keys = list(fns) if r % 2 == 0 else list(fns)[::-1]  # alternate the order: drift hits all alike
        for k in keys:
            t0 = time.perf_counter()
            fns[k]()
            times[k].append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and r >= 2:
            break
    chosen = {b: s.verifier.engine_choice for b, s in st.items() if s.verifier.engine_choice is not None}
    return {"backends": backends, "auto_choice": chosen,
            "timings": {f"{s}|{b}": percentiles(v) for (s, b), v in times.items()}}


def edge_size_sweep(out_md, *, sizes: Sequence[str], engines: Sequence[str], threads: int, rounds: int,
                    max_seconds: float, budget_ms: float, data, split: str | None, command: str,
                    log: Callable[[str], None], concurrent_heads: bool) -> dict[str, Any]:
    """Measure every size of `sizes` ("HxW") with every engine spec; write the report (Markdown + JSON).

    The parameters are `drivever profile --edge-sizes`'s (stages/profile.py); `command` is the command line that
    ran, written into the report."""
    from evaluation.results_writer import code_revision

    sizes_hw = [parse_size(s) for s in sizes]
    out_md = Path(out_md)
    info = machine_info()
    log(f"edge sizes {', '.join(sizes)} on {info['cpu']} ({info['cpu_class']}), engines {', '.join(engines)}, "
        f"{threads} threads, load {info['load_average'][0]:.2f}")
    peaks_before = {d: matmul_peak(d, threads, seconds=PEAK_SECONDS) for d in ("fp32", "int8")}
    work = Path(tempfile.mkdtemp(prefix="drivever-edge-sizes."))
    rows = []
    try:
        source = None
        if data is not None and split is not None:
            from calibration.data import load_samples, split_scene_tokens
            from runtime.contract import CAMERA_ORDER

            source = load_samples(data, split, CAMERA_ORDER, split_scene_tokens(data, split)[:1])[0].images
        images = synthetic_jpegs(work / "jpegs", E2E_SOURCE, source=source)
        for hw in sizes_hw:
            t0 = time.perf_counter()
            d = build_edge_dir(work / size_text(hw), hw, log=log)
            from runtime.manifest import read_manifest

            m = read_manifest(d)
            t = time_size(d, engines, threads, images, rounds, max_seconds, concurrent_heads=concurrent_heads)
            macs = encoder_macs(m.raw["model_config"], lora=lora_in_graph(m.raw))
            row = {"size": list(hw), "encoder_gmacs": macs / 1e9, **t, "load_average": list(os.getloadavg())}
            row["preprocess_ms"] = t["timings"][f"preprocess|{t['backends'][0]}"]["p50"]
            per = {}
            for b in t["backends"]:
                enc = t["timings"][f"encoder|{b}"]
                dtype = split_backend(b)[1]
                rate = macs / (enc["p50"] * 1e-3) / 1e9
                per[b] = {"encoder_ms": enc["p50"], "encoder_min_ms": enc["min"], "encoder_gmacs_per_s": rate,
                          "fraction_of_peak": rate / peaks_before[dtype]["gmacs_per_s"],
                          "heads_ms": t["timings"][f"heads|{b}"]["p50"],
                          "e2e_p50_ms": t["timings"][f"e2e_open|{b}"]["p50"],
                          "e2e_p90_ms": t["timings"][f"e2e_open|{b}"]["p90"]}
            row["backend"] = per
            best = min(per, key=lambda b: per[b]["e2e_p50_ms"])
            row.update({"best": best, "best_e2e_p50_ms": per[best]["e2e_p50_ms"],
                        "meets_budget": per[best]["e2e_p50_ms"] <= budget_ms,
                        "seconds": round(time.perf_counter() - t0, 1)})
            rows.append(row)
            log(f"{size_text(hw)}: " + "; ".join(
                f"{b} encoder {v['encoder_ms']:.1f} ms ({100 * v['fraction_of_peak']:.0f} % of peak), e2e "
                f"{v['e2e_p50_ms']:.1f} ms" for b, v in per.items()) + f" -> best {best} {row['best_e2e_p50_ms']:.1f} "
                f"ms, {'meets' if row['meets_budget'] else 'misses'} {budget_ms:g} ms (load {os.getloadavg()[0]:.1f})")
            shutil.rmtree(d, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    peaks_after = {d: matmul_peak(d, threads, seconds=PEAK_SECONDS) for d in ("fp32", "int8")}
    for row in rows:  # against the better of the two peak measurements (a busy machine lowers either)
        for b, v in row["backend"].items():
            dtype = split_backend(b)[1]
            v["fraction_of_peak"] = v["encoder_gmacs_per_s"] / max(peaks_before[dtype]["gmacs_per_s"],
                                                                   peaks_after[dtype]["gmacs_per_s"])
    ok = [r for r in rows if r["meets_budget"]]
    answer = max(ok, key=lambda r: r["size"][0] * r["size"][1]) if ok else None
    info["load_average_after"] = list(os.getloadavg())
    report = {"command": command, "code_revision": code_revision(ignore=(out_md, out_md.with_suffix(".json"))),
              "date": time.strftime("%Y-%m-%d"), "machine": info, "engines": list(engines), "threads": threads,
              "concurrent_heads": concurrent_heads,
              "budget_ms": budget_ms, "source": list(E2E_SOURCE), "jpegs": "scene" if data else "synthetic",
              "peaks_before": peaks_before, "peaks_after": peaks_after,
              "rows": rows, "answer": answer and {"size": answer["size"], "backend": answer["best"],
                                                  "e2e_p50_ms": answer["best_e2e_p50_ms"]}}
    report["answer_text"] = answer_text(report)
    atomic_write_bytes(out_md, sweep_markdown(report).encode())
    atomic_write_bytes(out_md.with_suffix(".json"), json.dumps(report, indent=1).encode())
    log(f"wrote {out_md} and {out_md.with_suffix('.json').name}")
    log(report["answer_text"])
    return report


def answer_text(r: dict[str, Any]) -> str:
    a = r["answer"]
    if a is None:
        return (f"no size tried meets {r['budget_ms']:g} ms end to end on this machine (smallest tried: "
                f"{size_text(min((x['size'] for x in r['rows']), key=lambda s: s[0] * s[1]))}); try smaller sizes")
    s = size_text(a["size"])
    return (f"largest edge size within {r['budget_ms']:g} ms here: {s} ({a['backend']}, end to end p50 "
            f"{a['e2e_p50_ms']:.1f} ms); export it with `drivever export --checkpoint V.pt --profile edge "
            f"--image-size {s} --out ONNX_DIR`")


def sweep_markdown(r: dict[str, Any]) -> str:
    mi = r["machine"]
    pk = lambda p: ", ".join(f"{d.upper()} {v['gmacs_per_s']:.0f}" for d, v in p.items())  # noqa: E731
    lines = [f"# DriveVer edge sizes on {mi['cpu_class']} ({mi['cpu']})", "",
             f"Written by `{r['command']}` at code revision {r['code_revision']} on {r['date']}.", "",
             f"Machine: {mi['cpu']}, {mi['logical_cpus']} logical CPUs ({', '.join(mi['isa'])}; class "
             f"{mi['cpu_class']}); {engine_versions(mi)}, numpy {mi['numpy']}, Python {mi['python']}; "
             f"{r['threads']} threads; load average {mi['load_average'][0]:.2f} before, "
             f"{mi['load_average_after'][0]:.2f} after (other jobs may share the machine: the backends are timed "
             "interleaved in one process, so a drift hits them alike). Measured matmul peak (one ONNX Runtime "
             f"MatMul / MatMulInteger 1024^3, best run) [GMAC/s]: {pk(r['peaks_before'])} before, "
             f"{pk(r['peaks_after'])} after.", "",
             f"**Answer:** {r['answer_text']}.", "",
             f"Random-weight edge model (paper architecture) exported at each size, INT8 by the static QDQ recipe "
             f"on synthetic JPEGs; four {r['source'][0]}x{r['source'][1]} JPEGs ({r['jpegs']}); one candidate; "
             + ("heads concurrent on ONNX Runtime (`--concurrent-heads`: one thread each, the refinement beside the "
                "gate), one after the other on OpenVINO; "
                if r.get("concurrent_heads") else "heads one after the other; ") +
             "e2e = `Verifier.refine` from the JPEG paths with the gate open (preprocess + encoder + both heads). "
             "p50 in ms; % of peak = the encoder's analytic MACs over its p50, against the measured peak of its "
             "dtype (INT8 graphs against the INT8 peak; the better of the before and after measurements). With bf16 float "
             "math (`:bf16`) an FP32 graph is held to the FP32 peak and may exceed it.", "",
             "| size | encoder GMAC | backend | encoder p50 (min) | GMAC/s | % of peak | heads N=1 | e2e p50 / p90 "
             "| preprocess |", "|---|---|---|---|---|---|---|---|---|"]
    for row in r["rows"]:
        for b, v in row["backend"].items():
            mark = " **best**" if b == row["best"] else ""
            lines.append(f"| {size_text(row['size'])} | {row['encoder_gmacs']:.2f} | {b}{mark} | "
                         f"{v['encoder_ms']:.1f} ({v['encoder_min_ms']:.1f}) | {v['encoder_gmacs_per_s']:.0f} | "
                         f"{100 * v['fraction_of_peak']:.0f} % | {v['heads_ms']:.2f} | "
                         f"{v['e2e_p50_ms']:.1f} / {v['e2e_p90_ms']:.1f} | {row['preprocess_ms']:.1f} |")
    lines += ["", "| size | fastest backend | e2e p50 [ms] | meets the budget | load after |", "|---|---|---|---|---|"]
    for row in r["rows"]:
        lines.append(f"| {size_text(row['size'])} | {row['best']} | {row['best_e2e_p50_ms']:.1f} | "
                     f"{'yes' if row['meets_budget'] else 'no'} | {row['load_average'][0]:.2f} |")
    for row in r["rows"]:
        for b, c in row.get("auto_choice", {}).items():
            lines.append(f"\n`{b}` at {size_text(row['size'])}: auto chose {c['chosen']} ({c['reason']}).")
    return "\n".join(lines) + "\n"
