"""Both heads at N = 1, as the Verifier runs them: FP32 and the calibration ladder's INT8 head kinds (static,
dynamic per-channel, blockwise: calibration/calibrate.py HEAD_KINDS), one after the other and with
`concurrent_heads=True`, in one process on ONNX Runtime: one Verifier per (precision, mode) timed in a block of
its own, so that the caches hold what a deployment's would, in passes that spread a drift over every block; prints
p50 (p10 / p90) per cell, and with --out writes a report (markdown + json) that names its command and revision.

    python perf/concurrent_heads.py [--onnx ONNX_DIR | --size 126x224 [--shared-kv]] [--rounds 200] [--threads 2]
                                    [--precisions fp32,int8-dynamic] [--no-e2e] [--out docs/perf]

Without --onnx it exports the random-weight edge architecture at --size (with --shared-kv: heads that read
scene_kv.onnx's keys/values) with timing INT8 graphs, as `drivever profile --edge-sizes` does, into a temp folder,
and adds the other head kinds as precisions `int8-dynamic` and `int8-blockwise` (the `int8` encoder with those
heads). With --onnx it times the precisions that onnx_dir lists.
Stages: `heads` (scene known: a shared-K/V Verifier reuses its K/V), `heads_new_scene` (shared K/V only: the K/V
remade every call) and `e2e_open` (four 1920x1080 JPEGs to the refined trajectory, gate open; its encoder runs
evict the heads' weights from the caches between head calls, as in a real scene loop; `--no-e2e` leaves it out).
On a shared machine a few dozen rounds swing the p50 by up to 1.5x; hence the default of 200.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

HEADS_GOAL_MS = 2.0  # the edge goal for both heads at N = 1 (p50)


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


def _peaks(threads: int) -> dict[str, float]:
    """{fp32, int8: GMAC/s} of one ORT matmul (the profile's measure of how busy the machine is)."""
    from profiling.edge_size import PEAK_SECONDS
    from profiling.roofline import matmul_peak

    return {d: matmul_peak(d, threads, seconds=PEAK_SECONDS)["gmacs_per_s"] for d in ("fp32", "int8")}


PASSES = 4  # the rounds are split into this many passes over the (precision, mode) blocks


def time_cells(onnx: Path, precisions: list[str], stages: tuple[str, ...], threads: int, rounds: int,
               images: dict) -> dict[tuple[str, str, bool], dict[str, float]]:
    """{(precision, stage, concurrent): {p10, p50, p90} [ms]} over `rounds` calls per cell.

    One Verifier per (precision, concurrent) block, as a deployment holds one: a block's cells run back to back
    (its stages alternating), after two warm-up calls each, so another block's weights never evict its own from
    the caches. Drift is spread by PASSES passes over the blocks, in alternating order."""
    from profiling.stage_timers import VerifierStages

    blocks = {}
    for precision in precisions:
        for concurrent in (False, True):
            st = VerifierStages(onnx, precision, threads, images, concurrent_heads=concurrent)
            blocks[(precision, concurrent)] = {stage: st.make(stage, 1) for stage in stages}
    times = {(p, s, c): [] for (p, c), fns in blocks.items() for s in fns}
    passes = min(PASSES, rounds)
    for i in range(passes):
        for (precision, concurrent), fns in (list(blocks.items()) if i % 2 == 0 else list(blocks.items())[::-1]):
            for f in fns.values():
                f(), f()
            for r in range(rounds // passes + (i < rounds % passes)):
                for stage in (list(fns) if r % 2 == 0 else list(fns)[::-1]):
                    t0 = time.perf_counter()
                    fns[stage]()
                    times[(precision, stage, concurrent)].append(1e3 * (time.perf_counter() - t0))
    return {k: {"p10": float(sorted(t)[len(t) // 10]), "p50": float(statistics.median(t)),
                "p90": float(sorted(t)[(9 * len(t)) // 10])} for k, t in times.items()}


def report_rows(cells: dict[tuple[str, str, bool], dict[str, float]]) -> list[dict[str, Any]]:
    """One row per (precision, stage): its sequential and concurrent percentiles."""
    return [{"precision": p, "stage": s, "sequential": cells[(p, s, False)], "concurrent": cells[(p, s, True)]}
            for p, s in dict.fromkeys((p, s) for p, s, _ in cells)]


def fastest_heads(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The fastest `heads` cell (lowest p50): precision, mode, p50, and whether it meets HEADS_GOAL_MS."""
    best = min(((r["precision"], mode, r[mode]["p50"]) for r in rows if r["stage"] == "heads"
                for mode in ("sequential", "concurrent")), key=lambda c: c[2])
    return {"precision": best[0], "mode": best[1], "p50_ms": best[2], "goal_ms": HEADS_GOAL_MS,
            "meets_goal": best[2] <= HEADS_GOAL_MS}


def markdown(r: dict[str, Any]) -> str:
    m, f = r["machine"], r["fastest_heads"]
    peaks = ", ".join(f"FP32 {p['fp32']:.0f}, INT8 {p['int8']:.0f} {when}" for when, p in r["matmul_peaks"].items())
    machine = (f"Machine: {m['cpu']}, {m['logical_cpus']} logical CPUs (class {m['cpu_class']}); onnxruntime "
               f"{m['onnxruntime']}, numpy {m['numpy']}, Python {m['python']}; {r['threads']} threads; load average "
               f"{m['load_average'][0]:.2f} before, {r['load_average_after'][0]:.2f} after; measured matmul peak "
               f"(one ONNX Runtime MatMul / MatMulInteger 1024^3, best run, as `drivever profile`) [GMAC/s]: {peaks} "
               "(a lower peak than the machine class's means a busy machine).")
    graphs = (f"Graphs: {r['onnx']}. `Verifier.refine` of one candidate on ONNX Runtime, gate open; `heads`: scene "
              "tokens given (a shared-K/V Verifier reuses the scene's K/V), `heads_new_scene`: new tokens every call "
              "(the K/V graph runs too), `e2e_open`: four 1920x1080 JPEGs to the refined trajectory. Concurrent: "
              "`concurrent_heads=True` (each head on one intra-op thread, the refinement beside the gate). "
              f"{r['rounds']} calls per cell, one Verifier per (precision, mode) timed in blocks of its own (no other "
              f"block evicts its weights) over {PASSES} passes; p50 (p10 / p90) in ms.")
    lines = [f"# Both heads at N = 1 on {m['cpu_class']} ({m['cpu']})", "",
             f"Written by `{r['command']}` at code revision {r['code_revision']} on {r['date']}.", "", machine, "",
             graphs, "", "| precision | stage | one after the other | concurrent | speed-up |", "|---|---|---|---|---|"]
    for row in r["rows"]:
        s, c = row["sequential"], row["concurrent"]
        lines.append(f"| {row['precision']} | {row['stage']} | {s['p50']:.2f} ({s['p10']:.2f} / {s['p90']:.2f}) | "
                     f"{c['p50']:.2f} ({c['p10']:.2f} / {c['p90']:.2f}) | {s['p50'] / c['p50']:.2f}x |")
    verdict = (f"**Fastest heads:** {f['precision']}, {f['mode']}, {f['p50_ms']:.2f} ms p50: "
               f"{'meets' if f['meets_goal'] else 'misses'} the {f['goal_ms']:g} ms goal.")
    lines += ["", verdict, ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from evaluation.results_writer import code_revision
    from profiling.edge_size import build_edge_dir, parse_size
    from profiling.profile import E2E_SOURCE, machine_info
    from profiling.stage_timers import NEW_SCENE_HEADS
    from profiling.synthetic_inputs import synthetic_jpegs
    from runtime.manifest import read_manifest
    from scenes.atomic import atomic_write_bytes
    from stages.argtypes import positive_int

    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--onnx", type=Path, help="an onnx_dir (default: a random-weight edge export at --size)")
    ap.add_argument("--size", default="126x224", help="HxW of the random-weight edge export (default 126x224)")
    ap.add_argument("--shared-kv", action="store_true", help="the random-weight export shares the scene K/V")
    ap.add_argument("--rounds", type=positive_int, default=200, help="timed calls per cell (default 200)")
    ap.add_argument("--threads", type=positive_int, default=2)
    ap.add_argument("--precisions", help="comma-separated precisions to time (default: every one the dir lists)")
    ap.add_argument("--no-e2e", action="store_true", help="time the heads only (their weights stay in the caches)")
    ap.add_argument("--out", type=Path,
                    help="a folder: write heads-<cpu class>[-shared-kv][-no-e2e].md and .json there")
    a = ap.parse_args(argv)
    if a.onnx is not None and not (a.onnx / "manifest.json").is_file():
        ap.error(f"--onnx {a.onnx} is not an onnx_dir (no manifest.json there)")
    info = machine_info()
    peaks = {"before": _peaks(a.threads)}
    warnings.simplefilter("ignore")  # random weights: the UntrainedModelWarning is expected
    with tempfile.TemporaryDirectory() as tmp:
        onnx = a.onnx
        if onnx is None:
            onnx = build_edge_dir(Path(tmp) / "edge", parse_size(a.size), shared_kv=a.shared_kv)
            add_head_kinds(onnx)
        m = read_manifest(onnx)
        precisions = list(m.graphs) if a.precisions is None else a.precisions.split(",")
        unknown = [p for p in precisions if p not in m.graphs]
        if unknown:
            ap.error(f"--precisions {','.join(unknown)}: not in {onnx} (it lists {', '.join(m.graphs)})")
        images = synthetic_jpegs(Path(tmp) / "jpegs", E2E_SOURCE)
        stages = ("heads",) + ((NEW_SCENE_HEADS,) if m.scene_kv_shape else ()) + (() if a.no_e2e else ("e2e_open",))
        cells = time_cells(onnx, precisions, stages, a.threads, a.rounds, images)
    peaks["after"] = _peaks(a.threads)
    kv = " (shared scene K/V)" if m.scene_kv_shape else ""
    rows = report_rows(cells)
    print(f"{onnx}{kv}: p50 (p10 / p90) [ms] over {a.rounds} calls per cell, ONNX Runtime, {a.threads} threads, "
          "one candidate")
    for row in rows:
        s, c = row["sequential"], row["concurrent"]
        print(f"  {row['precision']:14s} {row['stage']:15s}: one after the other {s['p50']:7.2f} ({s['p10']:6.2f} / "
              f"{s['p90']:6.2f}), concurrent {c['p50']:7.2f} ({c['p10']:6.2f} / {c['p90']:6.2f}) "
              f"({s['p50'] / c['p50']:.2f}x)")
    fastest = fastest_heads(rows)
    print(f"fastest heads: {fastest['precision']} {fastest['mode']} {fastest['p50_ms']:.2f} ms p50 "
          f"({'meets' if fastest['meets_goal'] else 'misses'} {HEADS_GOAL_MS:g} ms)")
    if a.out is not None:
        out_md = a.out / (f"heads-{info['cpu_class']}{'-shared-kv' if m.scene_kv_shape else ''}"
                          f"{'-no-e2e' if a.no_e2e else ''}.md")
        where = (f"`{a.onnx}`" if a.onnx is not None else
                 f"random-weight edge export at {a.size}{kv}, timing INT8 graphs (static QDQ encoder) with the "
                 "head kinds `int8` (static), `int8-dynamic` and `int8-blockwise`")
        report = {"command": "python perf/concurrent_heads.py " + shlex.join(argv),
                  "code_revision": code_revision(ignore=(out_md, out_md.with_suffix(".json"))),
                  "date": time.strftime("%Y-%m-%d"), "machine": info, "load_average_after": list(os.getloadavg()),
                  "onnx": where, "threads": a.threads, "rounds": a.rounds, "matmul_peaks": peaks, "rows": rows,
                  "fastest_heads": fastest}
        a.out.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(out_md.with_suffix(".json"), json.dumps(report, indent=1).encode())
        atomic_write_bytes(out_md, markdown(report).encode())
        print(f"wrote {out_md} and {out_md.with_suffix('.json').name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
