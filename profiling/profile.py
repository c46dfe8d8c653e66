"""`drivever profile`: p50/p90/p99 per stage from raw timings, latency versus N (PNG), roofline lines, machine
info and a verdict against the manifest's real-time budget (`realtime_budget_ms`, default 80 ms).

The verdict uses INT8 when the manifest lists it (else FP32): end to end from four JPEGs, one candidate, gate
open (both heads run, the worst case), on 2 threads.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from profiling.cpu import cpu_description
from profiling.roofline import graph_macs, lora_in_graph, matmul_peak
from profiling.stage_timers import N_STAGES, STAGES, VerifierStages, TorchStages, time_calls
from profiling.synthetic_inputs import synthetic_jpegs
from scenes.atomic import atomic_savefig, atomic_write_bytes

DEFAULT_BUDGET_MS = 80.0
SOURCE_SIZES = ((640, 360), (1920, 1080))  # (W, H) of the world's JPEGs and of NAVSIM's
E2E_SOURCE = (1920, 1080)  # the stage and end-to-end rows decode NAVSIM-size camera JPEGs
# The edge goal (80 ms p50 end to end at >= 126x224 per camera) is set for machines whose measured INT8 matmul
# peak reaches this; below it the verdict names the largest edge size that fits the budget on this machine.
INT8_PEAK_CLASS_GMACS = 300.0
GOAL_EDGE_SIZE = (126, 224)


def machine_info() -> dict[str, Any]:
    """The machine a profile ran on: CPU (profiling/cpu.py), versions (OpenVINO's where installed), load average."""
    import onnxruntime as ort

    from runtime.engines import OPENVINO, engine_version, openvino_available

    cpu = cpu_description()
    return {"cpu": cpu.model, "logical_cpus": os.cpu_count(), "python": platform.python_version(),
            "onnxruntime": ort.__version__, "openvino": engine_version(OPENVINO) if openvino_available() else None,
            "numpy": np.__version__, "isa": list(cpu.isa), "isa_class": cpu.isa_class, "cpu_class": cpu.class_name,
            "load_average": list(os.getloadavg()), "gpu": "none (CPU only)"}


def backend_label(engine: str, precision: str) -> str:
    """A timed backend: "ENGINE/PRECISION" (e.g. "openvino/int8", "openvino:bf16/fp32"), or "torch"."""
    return f"{engine}/{precision}"


def split_backend(label: str) -> tuple[str, str]:
    """(engine spec, precision) of a backend label; ("torch", "fp32") for torch eager."""
    if label == "torch":
        return "torch", "fp32"
    engine, _, precision = label.rpartition("/")
    return engine, precision


def percentiles(times_s: list[float]) -> dict[str, float]:
    a = 1e3 * np.asarray(times_s, np.float64)
    return {"p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)), "p99": float(np.percentile(a, 99)),
            "min": float(a.min()), "rounds": int(a.size)}


def profile(onnx_dir, out_md, *, n_values: tuple[int, ...], threads: tuple[int, ...], rounds: int,
            checkpoint, data, split: str | None, max_seconds: float, stages: tuple[str, ...], warmup: int | None,
            engines: tuple[str, ...], log: Callable[[str], None], concurrent_heads: bool) -> dict[str, Any]:
    """Measure every stage for every backend: each engine spec of `engines` (runtime.engines.parse_engine) with
    FP32 and, if listed, INT8, then torch eager if `checkpoint`.

    The parameters are `drivever profile`'s (stages/profile.py, where their defaults are)."""
    from runtime.manifest import read_manifest
    from runtime.preprocess import Preprocessing

    onnx_dir, out_md = Path(onnx_dir), Path(out_md)
    m = read_manifest(onnx_dir)
    budget = float(m.raw.get("realtime_budget_ms", DEFAULT_BUDGET_MS))
    info = machine_info()
    log(f"profiling {onnx_dir} on {info['cpu']} ({info['logical_cpus']} CPUs, load {info['load_average']})")
    peaks = {f"{d}@{t}": matmul_peak(d, t, seconds=0.7) for d in ("fp32", "int8") for t in threads}
    tmp = Path(tempfile.mkdtemp(prefix="drivever-profile."))
    try:  # the JPEGs are made in a temp folder, removed at the end
        source = None
        if data is not None and split is not None:
            from calibration.data import load_samples, split_scene_tokens

            source = load_samples(data, split, m.camera_order, split_scene_tokens(data, split)[:1])[0].images
        jpegs = {s: synthetic_jpegs(tmp / f"{s[0]}x{s[1]}", s, source=source) for s in SOURCE_SIZES}
        images = jpegs[E2E_SOURCE]
        backends = [backend_label(e, p) for e in engines for p in ("fp32", "int8") if p in m.graphs] + \
            (["torch"] if checkpoint else [])
        results: dict[str, Any] = {}
        chosen: dict[str, Any] = {}  # engine "auto": what it chose, per backend and thread count
        for t in threads:
            for b in backends:
                engine, precision = split_backend(b)
                st = TorchStages(checkpoint, onnx_dir, t, images) if b == "torch" else \
                    VerifierStages(onnx_dir, precision, t, images, engine=engine, concurrent_heads=concurrent_heads)
                if b != "torch" and st.verifier.engine_choice is not None:
                    chosen[f"{b}@{t}"] = {k: v for k, v in st.verifier.engine_choice.items()}
                    log(f"  {b}, {t} threads: auto chose {st.verifier.engine} ({st.verifier.engine_choice['reason']})")
                for stage in stages:
                    for n in (n_values if stage in N_STAGES else (None,)):
                        if stage == "preprocess" and b != backends[0]:
                            continue  # the same numpy/OpenCV code for every backend
                        fn = st.make(stage, n or 1)
                        slow = stage in ("encoder", "e2e_closed", "e2e_open")
                        w = warmup if warmup is not None else (2 if slow else 5)
                        times = time_calls(fn, rounds, warmup=w if slow else max(w, 2), max_seconds=max_seconds)
                        key = f"{b}|{t}|{stage}|{n or ''}"
                        results[key] = {"backend": b, "threads": t, "stage": stage, "n": n, "times_s": times,
                                        **percentiles(times)}
                        log(f"  {key}: p50 {results[key]['p50']:.2f} ms ({len(times)} rounds)")
                if b == backends[0]:
                    for s, paths in jpegs.items():
                        for mode in ("reduced", "full"):  # the JPEG decode modes of runtime.preprocess, side by side
                            key = f"pre|{t}|preprocess@{s[0]}x{s[1]} {mode} decode|"
                            if key not in results:
                                pre = replace(Preprocessing.from_manifest(m), jpeg_decode=mode)
                                times = time_calls(lambda: pre(paths), rounds, 3, max_seconds)
                                results[key] = {"backend": "numpy/OpenCV", "threads": t, "stage": key.split("|")[2],
                                                "n": None, "times_s": times, **percentiles(times)}
                del st
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    info["load_average_after"] = list(os.getloadavg())
    report = {"onnx_dir": str(onnx_dir), "profile": m.raw.get("profile"), "image_size": list(m.image_size),
              "budget_ms": budget, "machine": info, "peaks": peaks, "n_values": list(n_values),
              "threads": list(threads), "backends": backends, "engines": list(engines), "auto_choice": chosen,
              "concurrent_heads": concurrent_heads,
              "results": results,
              "model_config": m.raw["model_config"], "lora_in_graph": lora_in_graph(m.raw),
              "shared_scene_kv": m.scene_kv_shape is not None}
    report["roofline"] = roofline(report)
    report["verdict"] = verdict(report)
    png = out_md.with_suffix(".png")
    plot(report, png)
    atomic_write_bytes(out_md, markdown(report, png.name).encode())
    atomic_write_bytes(out_md.with_suffix(".json"), json.dumps(report, indent=1).encode())
    log(f"wrote {out_md}, {png.name} and {out_md.with_suffix('.json').name}: {report['verdict']['text']}")
    return report


def _get(report, backend, threads, stage, n=None):
    return report["results"].get(f"{backend}|{threads}|{stage}|{n or ''}")


def roofline(report) -> list[dict[str, Any]]:
    cfg = report["model_config"]
    rows = []
    for t in report["threads"]:
        for b in report["backends"]:
            peak = report["peaks"][f"{split_backend(b)[1]}@{t}"]["gmacs_per_s"]
            for g, n in (("encoder", None), ("confidence", 1), ("confidence", max(report["n_values"])),
                         ("refinement", 1), ("refinement", max(report["n_values"]))):
                r = _get(report, b, t, g, n)
                if r is None:
                    continue
                # shared K/V: the timed calls reuse one scene, whose K/V projection ran once, not per call
                macs = graph_macs(cfg, g, n or 1, report.get("lora_in_graph", True),
                                  not report.get("shared_scene_kv", False))
                rate = macs / (r["p50"] * 1e-3) / 1e9
                rows.append({"backend": b, "threads": t, "graph": g, "n": n, "gmacs": macs / 1e9, "p50_ms": r["p50"],
                             "gmacs_per_s": rate, "peak_gmacs_per_s": peak, "fraction_of_peak": rate / peak})
    return rows


def _e2e(report, b, t):
    """(p50 row of end to end gate open at N = 1 or the smallest N, or None; whether it is the sum of stages)."""
    r = _get(report, b, t, "e2e_open", 1) or _get(report, b, t, "e2e_open", min(report["n_values"]))
    if r is not None:
        return r, False
    parts = [_get(report, report["backends"][0], t, "preprocess"), _get(report, b, t, "encoder"),
             _get(report, b, t, "confidence", 1), _get(report, b, t, "refinement", 1)]
    if any(p is None for p in parts):
        return None, False
    return {"p50": sum(p["p50"] for p in parts)}, True


def verdict(report) -> dict[str, Any]:
    """The fastest ONNX backend (engine and precision) end to end and whether it meets the budget; INT8 against
    FP32 per engine (where INT8 is slower, the FP32 graphs are the ones to run there)."""
    t = 2 if 2 in report["threads"] else max(report["threads"])
    onnx = [b for b in report["backends"] if b != "torch"]
    e2e = {b: _e2e(report, b, t) for b in onnx}
    timed = {b: v for b, v in e2e.items() if v[0] is not None}
    if not timed:
        return {"backend": onnx[-1] if onnx else None, "threads": t, "ok": False, "p50_ms": None,
                "text": "no end-to-end timing"}
    b = min(timed, key=lambda k: timed[k][0]["p50"])
    r, estimate = timed[b]
    ok = r["p50"] <= report["budget_ms"]
    slower = [f"{e}: INT8 {timed[e + '/int8'][0]['p50']:.1f} ms vs FP32 {timed[e + '/fp32'][0]['p50']:.1f} ms"
              for e in report.get("engines", ()) if e + "/int8" in timed and e + "/fp32" in timed
              and timed[e + "/int8"][0]["p50"] > timed[e + "/fp32"][0]["p50"]]
    if estimate:
        text = (f"fastest {b}, {t} threads, one candidate: sum of the stage p50s (preprocess + encoder + confidence "
                f"+ refinement) {r['p50']:.1f} ms vs budget {report['budget_ms']:.0f} ms -> "
                f"{'MEETS' if ok else 'MISSES'} the budget (estimate: no end-to-end rows were measured)")
    else:
        text = (f"fastest {b}, {t} threads, one candidate, gate open, from 4 {E2E_SOURCE[0]}x{E2E_SOURCE[1]} JPEGs: "
                f"p50 {r['p50']:.1f} ms (p90 {r['p90']:.1f}, p99 {r['p99']:.1f}) vs budget "
                f"{report['budget_ms']:.0f} ms -> {'MEETS' if ok else 'MISSES'} the budget")
    if len(timed) > 1:
        text += " (end-to-end p50: " + ", ".join(f"{k} {v[0]['p50']:.1f} ms" for k, v in timed.items()) + ")"
    if slower:
        text += "; INT8 is slower than FP32 here on " + "; ".join(slower) + ": run FP32 there"
    out = {"backend": b, "threads": t, "ok": bool(ok), "p50_ms": r["p50"], "text": text,
           "int8_slower_than_fp32": slower, "e2e_p50_ms": {k: v[0]["p50"] for k, v in timed.items()}}
    if estimate:
        out["estimate"] = True
        return out
    peak = report["peaks"].get(f"int8@{t}", {}).get("gmacs_per_s")
    fit = largest_fitting_size(report, b, t, r["p50"])
    out.update({"int8_peak_gmacs_per_s": peak, "largest_fitting_size": fit and fit["size"], "size_estimate": fit})
    if peak is not None and peak < INT8_PEAK_CLASS_GMACS:
        out["slow_machine"] = True
        out["text"] += (f". This machine's measured INT8 matmul peak is {peak:.0f} GMAC/s, below the "
                        f"{INT8_PEAK_CLASS_GMACS:.0f} GMAC/s class the edge goal (80 ms at >= {GOAL_EDGE_SIZE[0]}x"
                        f"{GOAL_EDGE_SIZE[1]}) is set for")
        out["text"] += (f"; the largest edge size that fits {report['budget_ms']:.0f} ms here is "
                        f"{fit['size'][0]}x{fit['size'][1]} (estimated {fit['estimate_ms']:.1f} ms: this run's "
                        f"end to end with its encoder time scaled by analytic MACs; `drivever profile --edge-sizes "
                        f"...` measures it)" if fit else
                        "; no edge size fits the budget here (even the smallest grid's estimate is over it)")
    return out


def edge_sizes(patch: int, aspect: float = 1148 / 672, max_rows: int = 48) -> list[tuple[int, int]]:
    """Candidate per-camera sizes (H, W): whole patches, about the paper's aspect ratio, smallest first."""
    return [(patch * k, patch * max(1, round(k * aspect))) for k in range(3, max_rows + 1)]


def largest_fitting_size(report, backend: str, threads: int, e2e_p50: float) -> dict[str, Any] | None:
    """The largest `edge_sizes` entry whose estimated end-to-end p50 fits the budget on this machine.

    Estimate: the measured end to end minus the measured encoder plus the encoder scaled by its analytic MACs at
    the other size (profiling.roofline.encoder_macs), i.e. the same fraction of the matmul peak; preprocessing
    and the heads are taken as measured (they hardly depend on the image size once the decode is reduced).
    """
    from profiling.roofline import encoder_macs

    enc = _get(report, backend, threads, "encoder")
    if enc is None:
        return None
    cfg = dict(report["model_config"])
    lora = report.get("lora_in_graph", True)
    base = encoder_macs(cfg, lora=lora)
    rest = e2e_p50 - enc["p50"]
    best = None
    for size in edge_sizes(cfg["patch_size"]):
        est = rest + enc["p50"] * encoder_macs(dict(cfg, image_size=list(size)), lora=lora) / base
        if est <= report["budget_ms"]:
            best = {"size": list(size), "estimate_ms": est, "encoder_ms_measured": enc["p50"],
                    "measured_size": list(cfg["image_size"])}
    return best


def plot(report, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = list(N_STAGES)
    fig, axes = plt.subplots(1, len(stages), figsize=(4 * len(stages), 3.6), squeeze=False)
    for ax, stage in zip(axes[0], stages):
        for t in report["threads"]:
            for b in report["backends"]:
                pts = [(n, _get(report, b, t, stage, n)) for n in report["n_values"]]
                pts = [(n, r["p50"], r["p90"]) for n, r in pts if r]
                if pts:
                    n, p50, p90 = zip(*pts)
                    line, = ax.plot(n, p50, marker="o", label=f"{b} {t}T p50")
                    ax.plot(n, p90, ls=":", color=line.get_color())
        if stage.startswith("e2e"):
            ax.axhline(report["budget_ms"], color="red", lw=0.8, label="budget")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_title(stage)
        ax.set_xlabel("candidates N")
        ax.set_ylabel("ms (p50 solid, p90 dotted)")
        ax.grid(alpha=0.3)
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{report['profile']} {report['image_size'][0]}x{report['image_size'][1]}: latency vs N")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=90)
    plt.close(fig)


def engine_versions(machine: dict[str, Any]) -> str:
    """"onnxruntime X, openvino Y" (OpenVINO where it was installed)."""
    return f"onnxruntime {machine['onnxruntime']}" + (f", openvino {machine['openvino']}" if machine.get("openvino")
                                                        else ", openvino not installed")


def _cell(r):
    return "-" if r is None else f"{r['p50']:.2f} / {r['p90']:.2f} / {r['p99']:.2f}"


def markdown(report, png_name: str) -> str:
    mi = report["machine"]
    lines = [f"# DriveVer profile: `{report['onnx_dir']}`", "",
             f"Profile `{report['profile']}`, {report['image_size'][0]}x{report['image_size'][1]} per camera. "
             f"Machine: {mi['cpu']}, {mi['logical_cpus']} logical CPUs ({', '.join(mi['isa'])}; class "
             f"{mi.get('cpu_class', mi['isa_class'])}), no GPU; {engine_versions(mi)}, numpy {mi['numpy']}, Python "
             f"{mi['python']}; load average {mi['load_average'][0]:.2f} before, {mi['load_average_after'][0]:.2f} "
             "after (other jobs share the machine). Heads: " + (
                 "concurrent on ONNX Runtime (`--concurrent-heads`: one thread each, one candidate's refinement beside "
                 "the gate), one after the other on OpenVINO."
                 if report.get("concurrent_heads") else "one after the other."),
             "", f"**Verdict:** {report['verdict']['text']}.", ""]
    for key, c in (report.get("auto_choice") or {}).items():
        lines += [f"Engine `auto` ({key}): chose **{c['chosen']}**, {c['reason']}.", ""]
    lines += [
             "Matrix-multiply peak (one ORT MatMul / MatMulInteger 1024^3, best run): " +
             ", ".join(f"{k} {v['gmacs_per_s']:.0f} GMAC/s" for k, v in report["peaks"].items()) + ".", ""]
    for t in report["threads"]:
        lines += [f"## Stages, {t} threads, N = 1 (ms, p50 / p90 / p99)", "",
                  "| stage | " + " | ".join(report["backends"]) + " |", "|---|" + "---|" * len(report["backends"])]
        for stage in STAGES:
            n = 1 if stage in N_STAGES else None
            cells = [_cell(_get(report, b, t, stage, n) or (_get(report, report["backends"][0], t, stage, n)
                                                            if stage == "preprocess" else None))
                     for b in report["backends"]]
            lines.append(f"| {stage} | " + " | ".join(cells) + " |")
        for key, r in report["results"].items():
            if key.startswith(f"pre|{t}|"):
                lines.append(f"| {r['stage']} (JPEG source) | {_cell(r)} |" + " |" * (len(report["backends"]) - 1))
        lines += ["", f"## Latency versus N, {t} threads (p50 ms)", "",
                  "| stage | backend | " + " | ".join(f"N={n}" for n in report["n_values"]) + " |",
                  "|---|---|" + "---|" * len(report["n_values"])]
        for stage in N_STAGES:
            for b in report["backends"]:
                vals = [_get(report, b, t, stage, n) for n in report["n_values"]]
                lines.append(f"| {stage} | {b} | " + " | ".join("-" if v is None else f"{v['p50']:.2f}" for v in vals) + " |")
        lines.append("")
    lines += ["## Roofline (analytic MACs per call / p50, against the measured peak of the same dtype)", "",
              "| graph | N | backend | threads | GMAC per call | p50 ms | GMAC/s | % of peak |", "|---|---|---|---|---|---|---|---|"]
    for r in report["roofline"]:
        lines.append(f"| {r['graph']} | {r['n'] or ''} | {r['backend']} | {r['threads']} | {r['gmacs']:.3f} | "
                     f"{r['p50_ms']:.2f} | {r['gmacs_per_s']:.1f} | {100 * r['fraction_of_peak']:.1f} % |")
    lines += ["", f"![latency versus N]({png_name})", "",
              f"Stages: preprocess = decode + resize + normalise of 4 {E2E_SOURCE[0]}x{E2E_SOURCE[1]} JPEGs (the "
              "runtime's code and the manifest's JPEG decode); heads = confidence "
              "+ refinement of every candidate with reused scene tokens (encoder skipped); e2e = `Verifier.refine` "
              "from JPEG paths with the gate closed (no candidate refined) or open (all refined)."]
    return "\n".join(lines) + "\n"
