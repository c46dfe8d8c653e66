"""`drivever profile --onnx NEW --compare OLD --out REPORT.md`: two onnx_dirs timed interleaved in one process.

Every round runs each stage once for OLD and once for NEW, back to back, so host drift (other jobs on a shared
2-core VM) hits both alike; the table gives both p50s and the ratio NEW / OLD from that one run. Each dir runs
with its own manifest (image size, JPEG decode mode, precisions); the precision timed is INT8 when both list it,
else FP32. Stages: preprocess of four camera JPEGs (1920x1080 by default), encoder, both heads with reused scene
tokens (gate open) at each N, both heads with new scene tokens every call at each N, and `Verifier.refine` end to
end from the JPEG paths with the gate open.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable

from profiling.profile import machine_info, percentiles
from profiling.roofline import graph_macs, lora_in_graph, matmul_peak
from profiling.stage_timers import NEW_SCENE_HEADS, VerifierStages
from profiling.synthetic_inputs import synthetic_jpegs
from scenes.atomic import atomic_write_bytes

COMPARE_SOURCE = (1920, 1080)  # (W, H): NAVSIM's camera JPEGs


def _stage_fns(st: VerifierStages, n_values) -> dict[str, Callable[[], Any]]:
    fns = {"preprocess": st.make("preprocess"), "encoder": st.make("encoder")}
    for n in n_values:
        fns[f"heads N={n}"] = st.make("heads", n)
    for n in n_values:
        fns[f"heads new scene N={n}"] = st.make(NEW_SCENE_HEADS, n)
    fns["e2e_open N=1"] = st.make("e2e_open", 1)
    return fns


def compare(new_dir, old_dir, out_md, *, threads: int, rounds: int, n_values: tuple[int, ...], max_seconds: float,
            log: Callable[[str], None], precision: str | None = None, source_size=COMPARE_SOURCE,
            warmup: int = 3) -> dict[str, Any]:
    """Interleaved p50s of every stage for both dirs and their ratio (NEW / OLD); writes Markdown + JSON.

    threads, rounds, n_values, max_seconds and log are `drivever profile --compare`'s (stages/profile.py); the
    precision timed (None: INT8 when both dirs list it, else FP32), the JPEG size and the warm-up calls are not
    options of the command."""
    from runtime.manifest import read_manifest

    dirs = {"old": Path(old_dir), "new": Path(new_dir)}
    man = {k: read_manifest(d) for k, d in dirs.items()}
    if precision is None:
        precision = "int8" if all("int8" in m.graphs for m in man.values()) else "fp32"
    for k, m in man.items():
        if precision not in m.graphs:
            raise ValueError(f"{dirs[k]} lists no {precision} graphs (has {list(m.graphs)})")
    info = machine_info()
    log(f"comparing {dirs['new']} (new) with {dirs['old']} (old), {precision}, {threads} threads, on {info['cpu']}")
    peaks = {d: matmul_peak(d, threads, seconds=1.0) for d in (("fp32", "int8") if precision == "int8" else ("fp32",))}
    work = Path(out_md).with_suffix("")
    jpegs = synthetic_jpegs(work.parent / (work.name + "_jpegs"), source_size)
    st = {k: VerifierStages(d, precision, threads, jpegs) for k, d in dirs.items()}
    fns = {k: _stage_fns(s, n_values) for k, s in st.items()}
    for k in fns:
        for f in fns[k].values():
            for _ in range(warmup):
                f()
    times: dict[str, dict[str, list[float]]] = {k: {s: [] for s in fns[k]} for k in fns}
    t_end = time.perf_counter() + max_seconds
    done = 0
    for r in range(rounds):
        for stage in fns["new"]:
            for k in ("old", "new") if r % 2 == 0 else ("new", "old"):  # alternate who goes first
                t0 = time.perf_counter()
                fns[k][stage]()
                times[k][stage].append(time.perf_counter() - t0)
        done = r + 1
        if time.perf_counter() > t_end and done >= 3:
            break
    rows = []
    for stage in fns["new"]:
        p = {k: percentiles(times[k][stage]) for k in fns}
        row = {"stage": stage, "old": p["old"], "new": p["new"], "ratio_p50": p["new"]["p50"] / p["old"]["p50"]}
        graph, n = _graph_of(stage)
        if graph is not None:
            for k in fns:  # each graph against the peak of the kernels it runs (an INT8 variant may reuse FP32 heads)
                secs = 0.0
                # a shared-K/V dir reuses the scene's K/V across "heads N=" calls: those MACs are not run
                kv_run = man[k].scene_kv_shape is None or stage.startswith("heads new scene")
                for g in graph:
                    macs = graph_macs(man[k].raw["model_config"], g, n, lora_in_graph(man[k].raw), kv_run)
                    dtype = "int8" if ".int8." in man[k].graphs[precision][g].file else "fp32"
                    secs += macs / (peaks[dtype]["gmacs_per_s"] * 1e9)
                row[f"{k}_fraction_of_peak"] = secs / (p[k]["p50"] * 1e-3)
        rows.append(row)
        log(f"  {stage}: old {p['old']['p50']:.2f} ms, new {p['new']['p50']:.2f} ms, new/old {row['ratio_p50']:.3f}")
    info["load_average_after"] = list(os.getloadavg())
    report = {"old": str(dirs["old"]), "new": str(dirs["new"]), "precision": precision, "threads": threads,
              "rounds": done, "source_size": list(source_size), "machine": info, "peaks": peaks, "rows": rows,
              "image_size": {k: list(m.image_size) for k, m in man.items()},
              "jpeg_decode": {k: m.jpeg_decode for k, m in man.items()},
              "graphs": {k: {g: m.graphs[precision][g].file for g in m.graphs[precision]} for k, m in man.items()}}
    out_md = Path(out_md)
    atomic_write_bytes(out_md, markdown(report).encode())
    atomic_write_bytes(out_md.with_suffix(".json"), json.dumps(report, indent=1).encode())
    log(f"wrote {out_md} and {out_md.with_suffix('.json').name}")
    return report


def _graph_of(stage: str) -> tuple[tuple[str, ...] | None, int]:
    if stage == "encoder":
        return ("encoder",), 1
    if stage.startswith("heads"):
        return ("confidence", "refinement"), int(stage.split("=")[1])
    return None, 1


def markdown(r: dict[str, Any]) -> str:
    mi = r["machine"]
    lines = [f"# DriveVer profile comparison: new `{r['new']}` vs old `{r['old']}`", "",
             f"{r['precision'].upper()}, {r['threads']} threads, {r['rounds']} interleaved rounds (old and new back to "
             f"back in every round, alternating which goes first), four {r['source_size'][0]}x{r['source_size'][1]} "
             f"JPEGs. Image per camera: old {r['image_size']['old'][0]}x{r['image_size']['old'][1]} "
             f"({r['jpeg_decode']['old']} JPEG decode), new {r['image_size']['new'][0]}x{r['image_size']['new'][1]} "
             f"({r['jpeg_decode']['new']} JPEG decode). Machine: {mi['cpu']}, {mi['logical_cpus']} logical CPUs "
             f"({', '.join(mi['isa'])}); load average {mi['load_average'][0]:.2f} before, "
             f"{mi['load_average_after'][0]:.2f} after (other jobs share the machine). Measured matmul peak "
             "(1024^3, best run): " + ", ".join(f"{d.upper()} {v['gmacs_per_s']:.0f} GMAC/s"
                                                for d, v in r["peaks"].items()) + ".", "",
             "| stage | old p50 / p90 [ms] | new p50 / p90 [ms] | new / old (p50) | % of peak old / new |",
             "|---|---|---|---|---|"]
    for row in r["rows"]:
        o, n = row["old"], row["new"]
        peak = (f"{100 * row['old_fraction_of_peak']:.0f} % / {100 * row['new_fraction_of_peak']:.0f} %"
                if "old_fraction_of_peak" in row else "")
        lines.append(f"| {row['stage']} | {o['p50']:.2f} / {o['p90']:.2f} | {n['p50']:.2f} / {n['p90']:.2f} | "
                     f"{row['ratio_p50']:.3f} | {peak} |")
    lines += ["", "heads = confidence + refinement of every candidate with reused scene tokens (gate open); heads new "
              "scene = the same with different scene tokens every call (a shared-K/V onnx_dir remakes the scene K/V "
              "each time; one without shared K/V projects them inside each head either way); "
              "e2e_open = `Verifier.refine` from the JPEG paths, gate open, one candidate. % of peak: the time the "
              "analytic MACs (profiling/roofline.py) would take at the measured peak of the kernels each graph "
              "runs (INT8 for `*.int8.onnx`, else FP32), over the p50."]
    return "\n".join(lines) + "\n"


def ratio_table(report: dict[str, Any]) -> str:
    """The rows as plain text, for the terminal."""
    w = max(len(r["stage"]) for r in report["rows"])
    out = [f"{'stage':<{w}}  {'old p50':>9}  {'new p50':>9}  new/old"]
    out += [f"{r['stage']:<{w}}  {r['old']['p50']:>7.2f}ms  {r['new']['p50']:>7.2f}ms  {r['ratio_p50']:.3f}"
            for r in report["rows"]]
    return "\n".join(out)
