"""`calibrate(onnx_dir, data_root, split)`: static INT8 of the encoder (and INT8 heads where they pay), checked
against FP32 on held-out scenes, with a fallback ladder until a configuration passes.

Ladder (first that passes is kept): the requested static config for the encoder with INT8 heads of each kind
in HEAD_KINDS (static as the encoder, dynamic per-channel, blockwise 8-bit weights: calibration/quantize.py), each
only where it is faster than FP32 there and the fastest first, then the requested config with FP32 heads,
per-channel weights, the layers the QDQ debugger flags as worst kept in float, and dynamic quantization. A rung
passes when it meets the acceptance on every engine of `engines` (runtime/engines.py: the INT8 graphs run on each,
the FP32 reference on ONNX Runtime). Every rung's metrics, per engine, go to the report, and the accepted rung's
per-engine acceptance to the manifest's precision_notes.int8.engines. When the first rung fails, the report lists
the layers that hurt (`onnxruntime.quantization.qdq_loss_debug`: per-tensor SQNR of the INT8 model against FP32,
and per-weight SQNR).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from calibration.accuracy import compare_precisions, markdown as accuracy_markdown
from calibration.choices import HEAD_CHOICES
from calibration.data import load_samples, pick_tokens, split_scene_tokens, split_tokens
from calibration.quantize import QuantConfig, preprocess, quantize_graph
from calibration.reader import EncoderReader, HeadsReader, encode_all, scene_kv_all
from calibration.staged_copy import staged_copy
from runtime.contract import GRAPH_NAMES, HEAD_GRAPHS, SCENE_KV_GRAPH, TRAJECTORY
from scenes.atomic import atomic_write_bytes

INT8_FILES = {g: f"{g}.int8.onnx" for g in GRAPH_NAMES}
HEADS = HEAD_GRAPHS
DEBUG_WORST_FRACTION = 0.25  # share of quantized MatMul/Gemm inputs (lowest SQNR) the debugger rung keeps in float
DEBUG_SAMPLES = 2  # scenes the QDQ layer debugger runs
DYNAMIC_HEADS = QuantConfig(name="dynamic-per-channel", mode="dynamic", per_channel=True)
BLOCKWISE_HEADS = QuantConfig(name="blockwise-8bit", mode="blockwise")
HEAD_KINDS = ("static", "dynamic", "blockwise")  # the INT8 head rungs, in this order when not timed (`heads` int8)
# ORT's QDQ debugger holds every float tensor of both graphs for every sample at once: above this it is skipped
# (the paper encoder would hold tens of GB: four 1.5 GB attention tensors per layer per sample), the ladder goes on
DEBUG_MAX_BYTES = 2 * 1024 ** 3


@dataclass(frozen=True)
class Rung:
    """One step of the fallback ladder: the encoder's quantization and the heads' (None: FP32 heads).

    `encoder` None marks the debugger step, whose exclusions are known only when it is reached."""

    label: str
    encoder: QuantConfig | None
    heads: QuantConfig | None


def calibrate(onnx_dir, data_root, split: str, *, out: str | os.PathLike | None, method: str, samples: int,
              per_channel: bool, eval_split: str | None, eval_samples: int, candidates: int, heads: str,
              threads: int, seed: int, report: str | os.PathLike | None, debug_layers: bool,
              scene_filter: str | None, engines: tuple[str, ...], log: Callable[[str], None],
              command: str | None, code_revision: str | None) -> dict[str, Any]:
    """Quantize, check, register `int8` in the manifest; returns the report (also written as JSON + Markdown).

    `out` None: the INT8 graphs go into `onnx_dir`; else into a copy of it written to `out`, which appears whole
    or not at all (calibration/staged_copy.py). `report` None: OUT_OR_ONNX_DIR/calibration_report.json. The
    parameters are `drivever calibrate`'s (stages/calibrate.py, where their defaults are); `command` (the command
    line that ran) and `code_revision` head the report with the date.
    """
    from runtime.engines import parse_engine
    from runtime.manifest import read_manifest

    onnx_dir = Path(onnx_dir)
    read_manifest(onnx_dir)  # a bad onnx_dir fails before anything is copied
    if not engines:
        raise ValueError("engines: name at least one engine to accept INT8 on")
    for e in engines:
        parse_engine(e)
    if heads not in HEAD_CHOICES:
        raise ValueError(f"heads {heads!r} is not one of {HEAD_CHOICES}")
    target = onnx_dir if out is None else Path(out)
    report = Path(report) if report is not None else target / "calibration_report.json"
    inside = _relative_to(report, target)  # a report inside the calibrated folder is written with it
    with (nullcontext(onnx_dir) if out is None else staged_copy(onnx_dir, target)) as folder:
        result = quantize_and_check(folder, target, data_root, split, method=method, samples=samples,
                                    per_channel=per_channel, eval_split=eval_split, eval_samples=eval_samples,
                                    candidates=candidates, heads=heads, threads=threads, seed=seed,
                                    debug_layers=debug_layers, scene_filter=scene_filter, engines=tuple(engines),
                                    log=log)
        result.update(command=command, code_revision=code_revision,
                      date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
        if inside is not None:
            write_report(result, folder / inside)
    if inside is None:
        write_report(result, report)
    log(f"wrote {report} and {report.with_suffix('.md')}")
    return result


def _relative_to(path: Path, folder: Path) -> Path | None:
    """`path` relative to `folder` when it lies inside it, else None."""
    try:
        return path.resolve().relative_to(folder.resolve())
    except ValueError:
        return None


def quantize_and_check(onnx_dir: Path, shown: Path, data_root, split: str, *, method: str, samples: int,
                       per_channel: bool, eval_split: str | None, eval_samples: int, candidates: int, heads: str,
                       threads: int, seed: int, debug_layers: bool, scene_filter: str | None,
                       engines: tuple[str, ...], log: Callable[[str], None]) -> dict[str, Any]:
    """The calibration of the onnx_dir `onnx_dir` (named `shown` in the report): its report, not yet written.

    Steps: pick the calibration and held-out scenes, quantize on demand (`Quantizer`), decide whether INT8 heads
    pay (`heads_pay`), climb the fallback ladder (`fallback_ladder`, `climb`) and register the accepted rung.
    """
    from runtime.manifest import read_manifest
    from runtime.preprocess import Preprocessing

    m = read_manifest(onnx_dir)
    t_start = time.perf_counter()
    calib_tok, eval_tok, eval_split = pick_scenes(data_root, split, samples, eval_split, eval_samples, seed,
                                                  scene_filter)
    log(f"calibration: {len(calib_tok)} scenes of {split}; evaluation: {len(eval_tok)} scenes of {eval_split}")
    calib = load_samples(data_root, split, m.camera_order, calib_tok)
    held = load_samples(data_root, eval_split, m.camera_order, eval_tok)
    pre = Preprocessing.from_manifest(m)
    base = QuantConfig(name=f"static-{method}" + ("-per-channel" if per_channel else ""), method=method,
                       per_channel=per_channel)

    work = Path(tempfile.mkdtemp(prefix=".calib.", dir=onnx_dir))
    try:
        enc_reader = EncoderReader(calib, pre)
        tokens_fp32 = encode_all(m.graph_path("fp32", "encoder"), enc_reader, threads)
        kv = scene_kv_all(m.graph_path("fp32", SCENE_KV_GRAPH), tokens_fp32, threads) if m.scene_kv_shape else None
        heads_reader = HeadsReader(calib, tokens_fp32, candidates, seed, scene_kv=kv)
        q = Quantizer(m, work, enc_reader, heads_reader, log)
        head_timing = None
        kinds = HEAD_KINDS if heads == "int8" else ()
        if heads == "auto":
            head_timing = heads_pay(m, q, base, threads, log)
            kinds = paying_kinds(head_timing)
        rungs = fallback_ladder(base, kinds)
        tried, chosen, debug = climb(rungs, base, q, held, onnx_dir, m, candidates, threads, work, engines, log)
        if debug_layers and debug is None:
            debug = q.debug(base)
        result: dict[str, Any] = {
            "onnx_dir": str(shown), "profile": m.raw.get("profile"), "data": str(data_root),
            "calibration_split": split, "calibration_scenes": len(calib), "evaluation_split": eval_split,
            "evaluation_scenes": len(held), "method": method, "per_channel": per_channel,
            "n_candidates_calibration": candidates, "threads": threads, "engines": list(engines),
            "heads_timing": head_timing, "tried": tried, "layer_debug": debug,
            "quantization": {f"{g}/{c.name}": {k: v for k, v in info.items() if k != "path"}
                             for (g, c), info in q.cache.items() if c is not None},
        }
        if chosen is None:
            result["accepted"] = None
            log("no INT8 configuration passed; the manifest is unchanged")
        else:
            result["accepted"] = register(onnx_dir, m, chosen, tried[-1]["metrics"], split, len(calib), candidates)
            log(f"wrote INT8 graphs ({chosen[0].label}) and listed them in {shown / 'manifest.json'}")
        result["seconds"] = round(time.perf_counter() - t_start, 1)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return result


def pick_scenes(data_root, split: str, samples: int, eval_split: str | None, eval_samples: int, seed: int,
                scene_filter: str | None) -> tuple[list[str], list[str], str]:
    """(calibration tokens, held-out tokens, held-out split): disjoint scenes of `split` unless `eval_split`."""
    tokens = split_scene_tokens(data_root, split, scene_filter=scene_filter)
    if eval_split is None or eval_split == split:
        calib_tok, eval_tok = split_tokens(tokens, samples, eval_samples, seed)
        eval_split = split
    else:
        calib_tok = pick_tokens(tokens, samples, seed)
        eval_tok = pick_tokens(split_scene_tokens(data_root, eval_split, scene_filter=scene_filter), eval_samples,
                               seed + 1)
    if not eval_tok:
        raise ValueError(f"no held-out scenes: split {split!r} has {len(tokens)} scenes, all used for calibration "
                         "(lower --samples or pass --eval-split)")
    return calib_tok, eval_tok, eval_split


class Quantizer:
    """Quantized graphs built on demand, once per (graph, config), in the scratch folder `work`."""

    def __init__(self, m, work: Path, enc_reader: EncoderReader, heads_reader: HeadsReader,
                 log: Callable[[str], None]):
        self.m, self.work, self.enc_reader, self.heads_reader, self.log = m, work, enc_reader, heads_reader, log
        self.prepped = {g: preprocess(m.graph_path("fp32", g), work / f"{g}.pre.onnx") for g in INT8_FILES}
        self.cache: dict[tuple, dict] = {}

    def build(self, graph: str, cfg: QuantConfig) -> dict:
        """quantize_graph's info for `graph` under `cfg`, with "path" (the INT8 file) and "seconds"."""
        key = (graph, cfg)
        if key not in self.cache:
            out = self.work / f"{graph}.{len(self.cache)}.int8.onnx"
            t0 = time.perf_counter()
            reader = self.enc_reader if graph == "encoder" else self.heads_reader
            info = quantize_graph(self.m.graph_path("fp32", graph), out, cfg, reader, pre_path=self.prepped[graph])
            info["seconds"] = round(time.perf_counter() - t0, 2)
            info["path"] = str(out)
            self.cache[key] = info
            self.log(f"  quantized {graph} ({cfg.name}): {info['matmul_gemm_quantized']}/"
                     f"{info['matmul_gemm_total']} MatMul/Gemm in INT8, {info['seconds']} s")
        return self.cache[key]

    def path(self, graph: str, cfg: QuantConfig) -> Path:
        return Path(self.build(graph, cfg)["path"])

    def debug(self, cfg: QuantConfig) -> dict[str, Any]:
        """The QDQ layer debugger on the encoder quantized with `cfg`, or a "skipped" record (and no suggested
        exclusions) when it would hold more than DEBUG_MAX_BYTES of activations."""
        need = debug_activation_bytes(self.prepped["encoder"], min(DEBUG_SAMPLES, len(self.enc_reader)))
        if need > DEBUG_MAX_BYTES:
            self.log(f"  layer debugger skipped: it would hold ~{need / 2 ** 30:.1f} GiB of activations "
                     f"(limit {DEBUG_MAX_BYTES / 2 ** 30:.1f} GiB)")
            return {"graph": "encoder", "skipped": "activation memory", "estimated_bytes": need,
                    "limit_bytes": DEBUG_MAX_BYTES, "exclude_suggestion": []}
        return debug_layers_report(self.prepped["encoder"], self.path("encoder", cfg), self.enc_reader,
                                   DEBUG_SAMPLES)


def head_config(kind: str, base: QuantConfig) -> QuantConfig:
    """The heads' QuantConfig of an INT8 head kind (HEAD_KINDS): static heads follow the encoder's `base`."""
    return {"static": base, "dynamic": DYNAMIC_HEADS, "blockwise": BLOCKWISE_HEADS}[kind]


def heads_pay(m, q: Quantizer, base: QuantConfig, threads, log: Callable[[str], None]) -> dict[str, dict]:
    """Per head: FP32 and every INT8 head kind, p50 [ms] at N = 1 and N = 64 (`_time_head`), and which kinds pay."""
    timing = {}
    for g in HEADS:
        paths = {"fp32": m.graph_path("fp32", g), **{k: q.path(g, head_config(k, base)) for k in HEAD_KINDS}}
        timing[g] = _time_head(paths, q.heads_reader.feeds[0], threads)
    for kind in HEAD_KINDS:
        pays = all(t["pays"][kind] for t in timing.values())
        log(f"  {kind} INT8 heads {'pay' if pays else 'do not pay'}: " + "; ".join(
            f"{g} N=1 {t['fp32_ms'][0]:.2f}/{t[kind + '_ms'][0]:.2f} ms, N=64 {t['fp32_ms'][1]:.2f}/"
            f"{t[kind + '_ms'][1]:.2f} ms" for g, t in timing.items()))
    return timing


def paying_kinds(timing: dict[str, dict]) -> tuple[str, ...]:
    """The INT8 head kinds that pay for every head, the fastest at N = 1 (summed over the heads) first."""
    kinds = [k for k in HEAD_KINDS if all(t["pays"][k] for t in timing.values())]
    return tuple(sorted(kinds, key=lambda k: sum(t[k + "_ms"][0] for t in timing.values())))


def fallback_ladder(base: QuantConfig, head_kinds: tuple[str, ...] = ()) -> list[Rung]:
    """The rungs in order: `base` with INT8 heads of each of `head_kinds`, in that order, then with FP32 heads,
    per-channel weights, the debugger's worst layers kept in float, dynamic quantization."""
    rungs = [Rung(f"{base.name}, {'' if k == 'static' else k + ' '}INT8 heads", base, head_config(k, base))
             for k in head_kinds]
    rungs.append(Rung(f"{base.name}, FP32 heads", base, None))
    if not base.per_channel:
        pc = replace(base, name=base.name + "-per-channel", per_channel=True)
        rungs.append(Rung(f"{pc.name}, FP32 heads", pc, None))
    rungs.append(Rung("debugger", None, None))  # filled in when reached
    rungs.append(Rung("dynamic, FP32 heads", QuantConfig(name="dynamic", mode="dynamic", per_channel=base.per_channel),
                      None))
    return rungs


def debugger_rung(base: QuantConfig, debug: dict[str, Any]) -> Rung | None:
    """The debugger step: `base` with the suggested layers kept in float (None when it suggests none)."""
    worst = debug["exclude_suggestion"]
    if not worst:
        return None
    cfg = replace(base, name=base.name + "-debug-excluded", extra_exclude=tuple(worst))
    return Rung(f"{cfg.name} ({len(worst)} layers in float), FP32 heads", cfg, None)


def climb(rungs: list[Rung], base: QuantConfig, q: Quantizer, held, onnx_dir: Path, m, n_candidates: int, threads,
          work: Path, engines: tuple[str, ...], log: Callable[[str], None]):
    """Evaluate the rungs in order until one is accepted -> (tried, (rung, files) or None, layer debug or None).

    The debugger report is made when the first rung fails (and for the debugger rung itself)."""
    tried: list[dict] = []
    debug = None
    for rung in rungs:
        if rung.encoder is None:
            if debug is None:
                debug = q.debug(base)
            rung = debugger_rung(base, debug)
            if rung is None:
                continue
        files = {"encoder": str(q.path("encoder", rung.encoder))}
        for g in HEADS:
            files[g] = str(q.path(g, rung.heads)) if rung.heads is not None else None
        metrics = _evaluate_variant(onnx_dir, m, files, held, n_candidates, threads, work, engines)
        tried.append({"label": rung.label, "encoder": rung.encoder.to_dict(),
                      "heads": rung.heads.to_dict() if rung.heads else "fp32", "metrics": metrics})
        log(f"  {rung.label}: " + "; ".join(
            f"{e}: gate agreement {100 * x['gate_agreement']:.2f} %, direction cosine "
            f"{x['direction_cosine_mean']:.5f}, token cosine {x['scene_token_cosine_mean']:.5f}"
            for e, x in metrics["engines"].items()) + f" -> {'accepted' if metrics['accepted'] else 'rejected'}")
        if metrics["accepted"]:
            return tried, (rung, files), debug
        if debug is None:
            debug = q.debug(base)
    return tried, None, debug


def register(onnx_dir: Path, m, chosen, metrics: dict, split: str, n_scenes: int, n_candidates: int) -> dict:
    """Copy the accepted rung's INT8 graphs into the onnx_dir and list them as precision `int8`."""
    from runtime.manifest import add_precision_variant

    rung, files = chosen
    listed = {}
    for g in m.graph_names:
        if files.get(g) is None:
            listed[g] = m.graphs["fp32"][g].file  # the FP32 graph is reused
        else:
            shutil.copyfile(files[g], onnx_dir / INT8_FILES[g])
            listed[g] = INT8_FILES[g]
    notes = {"configuration": rung.label, "encoder": rung.encoder.to_dict(),
             "heads": rung.heads.to_dict() if rung.heads else "fp32",
             "calibration": {"split": split, "scenes": n_scenes, "method": rung.encoder.method,
                             "n_candidates": n_candidates},
             "accuracy": {k: metrics[k] for k in ("gate_agreement", "direction_cosine_mean", "confidence_mae",
                                                  "refined_l2_mean_m")},
             "engines": metrics["engines"]}
    add_precision_variant(onnx_dir, "int8", listed, notes)
    return {"configuration": rung.label, "files": listed, "metrics": metrics}


def _time_head(paths: dict[str, Path], feed: dict, threads, rounds: int = 30) -> dict[str, Any]:
    """Interleaved p50 [ms] of each graph in `paths` ("fp32" and INT8 kinds) at N = 1 and N = 64, as
    "<kind>_ms" [N = 1, N = 64], and "pays" {kind: `int8_heads_pay`} for every kind but fp32."""
    from calibration.data import fixed_candidates
    from runtime.session import inference_session, session_options

    sess = {k: inference_session(path, session_options(threads)) for k, path in paths.items()}
    res: dict[str, Any] = {f"{k}_ms": [] for k in sess}
    for n in (1, 64):
        f = {**feed, TRAJECTORY: fixed_candidates(feed[TRAJECTORY], n)}
        times = {k: [] for k in sess}
        for k, s in sess.items():
            for _ in range(3):
                s.run(None, f)
        for _ in range(rounds):
            for k, s in sess.items():
                t0 = time.perf_counter()
                s.run(None, f)
                times[k].append(time.perf_counter() - t0)
        for k in sess:
            res[f"{k}_ms"].append(1e3 * float(np.median(times[k])))
    res["pays"] = {k: int8_heads_pay(res["fp32_ms"], res[f"{k}_ms"]) for k in sess if k != "fp32"}
    return res


def int8_heads_pay(fp32_ms: list[float], int8_ms: list[float]) -> bool:
    """(N = 1, N = 64) p50s: INT8 heads pay when >= 10 % faster than FP32 at one N and at most 10 % slower at the
    other (one planner trajectory per scene is the common call, a candidate set the batch one)."""
    faster = [i < 0.9 * f for f, i in zip(fp32_ms, int8_ms)]
    not_slower = [i < 1.1 * f for f, i in zip(fp32_ms, int8_ms)]
    return bool(any(faster) and all(not_slower))


ENGINE_SUMMARY = ("gate_agreement", "direction_cosine_mean", "direction_cosine_min", "scene_token_cosine_mean",
                  "confidence_mae", "refined_l2_mean_m", "accepted")  # per engine, in the report and the manifest


def _evaluate_variant(onnx_dir: Path, m, files: dict, held, n_candidates, threads, work: Path,
                      engines: tuple[str, ...]) -> dict:
    """Metrics of one candidate INT8 configuration, in a scratch copy of the onnx_dir (manifest untouched): the
    first engine's in full (PDMS included), every engine's summary under "engines"; accepted when every engine
    accepts."""
    from runtime.manifest import add_precision_variant

    scratch = Path(tempfile.mkdtemp(prefix="variant.", dir=work))
    try:
        listed = {}
        for g in m.graph_names:  # a shared-K/V dir's scene_kv graph stays FP32
            int8 = files.get(g) is not None
            src = Path(files[g]) if int8 else m.graph_path("fp32", g)
            dst = scratch / (INT8_FILES[g] if int8 else m.graphs["fp32"][g].file)
            _link_or_copy(src, dst)
            listed[g] = dst.name
        for g in m.graph_names:  # the FP32 graphs, for the reference
            dst = scratch / m.graphs["fp32"][g].file
            if not dst.exists():
                _link_or_copy(m.graph_path("fp32", g), dst)
        _link_or_copy(m.path, scratch / m.path.name, copy=True)
        add_precision_variant(scratch, "int8", listed)
        per = {e: compare_precisions(scratch, held, "int8", "fp32", n_candidates=n_candidates, threads=threads,
                                     score=i == 0, engine=e) for i, e in enumerate(engines)}
        out = dict(per[engines[0]])
        out["engines"] = {e: {"precision": "int8", **{k: x[k] for k in ENGINE_SUMMARY},
                              "gate_agreement_at_median_p": x["gate_agreement_at_median_p"]["agreement"]}
                          for e, x in per.items()}
        out["accepted"] = all(x["accepted"] for x in per.values())
        return out
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _link_or_copy(src: Path, dst: Path, copy: bool = False) -> None:
    if not copy:
        try:
            os.link(src, dst)
            return
        except OSError:
            pass
    shutil.copyfile(src, dst)


def debug_activation_bytes(fp32_pre: Path, samples: int) -> int:
    """Bytes ORT's QDQ debugger holds for `samples` samples: every float tensor the pre-processed graph's shape
    inference sized (value_info + outputs; a symbolic dimension counts 1), twice (FP32 and QDQ graph)."""
    import onnx

    g = onnx.load(str(fp32_pre), load_external_data=False).graph
    total = 0
    for vi in list(g.value_info) + list(g.output):
        t = vi.type.tensor_type
        if t.elem_type == onnx.TensorProto.FLOAT:
            total += 4 * int(np.prod([d.dim_value if d.dim_value > 0 else 1 for d in t.shape.dim]))
    return 2 * samples * total


def debug_layers_report(fp32_pre: Path, qdq: Path, reader: EncoderReader, max_samples: int = DEBUG_SAMPLES,
                        top: int = 10) -> dict[str, Any]:
    """Which layers hurt: per-activation SQNR (INT8 model vs FP32) and per-weight SQNR, worst first.

    Uses `onnxruntime.quantization.qdq_loss_debug` on the pre-processed FP32 graph and the QDQ graph (the same
    tensor names). `exclude_suggestion` names the MatMul/Gemm nodes whose quantized input is in the worst
    DEBUG_WORST_FRACTION of activations.
    """
    import onnx
    from onnxruntime.quantization.qdq_loss_debug import (collect_activations, compute_activation_error,
                                                         compute_weight_error, create_activation_matching,
                                                         create_weight_matching,
                                                         modify_model_output_intermediate_tensors)

    from calibration.quantize import QUANT_OPS

    sub = EncoderReader(reader.samples[:max_samples], reader.preprocessing)
    with tempfile.TemporaryDirectory(dir=qdq.parent) as tmp:
        aug_f, aug_q = Path(tmp) / "f.onnx", Path(tmp) / "q.onnx"
        modify_model_output_intermediate_tensors(str(fp32_pre), str(aug_f))
        modify_model_output_intermediate_tensors(str(qdq), str(aug_q))
        acts_f = collect_activations(str(aug_f), sub)
        sub.rewind()
        acts_q = collect_activations(str(aug_q), sub)
    matched = create_activation_matching(acts_q, acts_f)
    act_err = compute_activation_error(matched)
    rows = sorted(({"tensor": t, "sqnr_db_vs_fp32": float(e.get("xmodel_err", np.nan)),
                    "sqnr_db_quantization": float(e.get("qdq_err", np.nan))} for t, e in act_err.items()),
                  key=lambda r: (np.inf if np.isnan(r["sqnr_db_vs_fp32"]) else r["sqnr_db_vs_fp32"]))
    w_err = compute_weight_error(create_weight_matching(str(fp32_pre), str(qdq)))
    weights = sorted(({"weight": k, "sqnr_db": float(v)} for k, v in w_err.items()), key=lambda r: r["sqnr_db"])
    model = onnx.load(str(fp32_pre))
    consumers: dict[str, list[str]] = {}
    for n in model.graph.node:
        if n.op_type in QUANT_OPS:
            for i in n.input[:1]:
                consumers.setdefault(i, []).append(n.name)
    quant_inputs = [r for r in rows if r["tensor"] in consumers and not np.isnan(r["sqnr_db_vs_fp32"])]
    k = max(1, int(round(DEBUG_WORST_FRACTION * len(quant_inputs)))) if quant_inputs else 0
    suggestion = sorted({n for r in quant_inputs[:k] for n in consumers[r["tensor"]]})
    worst = [dict(r, consumers=consumers.get(r["tensor"], [])) for r in rows[:top]]
    return {"graph": "encoder", "samples": len(sub), "worst_activations": worst, "worst_weights": weights[:top],
            "exclude_suggestion": suggestion}


def write_report(result: dict[str, Any], path: Path) -> None:
    path = Path(path)
    atomic_write_bytes(path, json.dumps(result, indent=1, default=_json_default).encode())
    atomic_write_bytes(path.with_suffix(".md"), report_markdown(result).encode())


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def report_markdown(r: dict[str, Any]) -> str:
    lines = [f"# INT8 calibration report: {r['onnx_dir']}", ""]
    if r.get("command"):
        lines += [f"Written by `{r['command']}` at code revision {r['code_revision']} on {r['date']}.", ""]
    lines += [f"Profile `{r['profile']}`; calibrated on {r['calibration_scenes']} scenes of `{r['calibration_split']}` "
              f"({r['method']}, per-channel {r['per_channel']}, {r['n_candidates_calibration']} candidates per scene "
              f"for the heads); evaluated on {r['evaluation_scenes']} held-out scenes of `{r['evaluation_split']}`; "
              f"{r['threads']} threads; {r['seconds']} s.", ""]
    acc = r["accepted"]
    if acc:
        eng = acc["metrics"].get("engines", {})
        lines += [f"**Accepted:** {acc['configuration']}, precision int8, on " +
                  (", ".join(f"`{e}`" for e in eng) or "`onnxruntime`") + " (files: " +
                  ", ".join(f"{g} `{f}`" for g, f in acc["files"].items()) + ")", "",
                  accuracy_markdown(acc["metrics"]), ""]
        if eng:
            lines += ["Per engine (INT8 graphs on the engine, FP32 reference on ONNX Runtime):", "",
                      "| engine | precision | gate agreement | at the median p (informative) | direction cosine mean "
                      "(min) | token cosine | accepted |", "|---|---|---|---|---|---|---|"]
            lines += [f"| {e} | {x['precision']} | {100 * x['gate_agreement']:.2f} % | "
                      f"{100 * x['gate_agreement_at_median_p']:.2f} % | "
                      f"{x['direction_cosine_mean']:.5f} ({x['direction_cosine_min']:.5f}) | "
                      f"{x['scene_token_cosine_mean']:.5f} | {x['accepted']} |" for e, x in eng.items()]
            lines.append("")
    else:
        lines += ["**No INT8 configuration passed** (gate agreement >= 99 % and direction cosine >= 0.99); the "
                  "manifest lists no int8 precision.", ""]
    if r.get("heads_timing"):
        kinds = [k for k in HEAD_KINDS if all(k in t["pays"] for t in r["heads_timing"].values())]
        lines += [f"## Do INT8 heads pay? (p50 [ms], FP32 / {' / '.join(kinds)} INT8)", "",
                  "| graph | N = 1 | N = 64 | " + " | ".join(f"{k} pays" for k in kinds) + " |",
                  "|---|---|---|" + "---|" * len(kinds)]
        for g, t in r["heads_timing"].items():
            cells = [" / ".join(f"{t[k + '_ms'][i]:.2f}" for k in ("fp32",) + tuple(kinds)) for i in (0, 1)]
            lines.append(f"| {g} | {cells[0]} | {cells[1]} | " + " | ".join(str(t["pays"][k]) for k in kinds) + " |")
        lines.append("")
    lines += ["## Configurations tried", "", "Gate agreement to refined L2: the first engine's; per engine: each "
              "engine's gate agreement / direction cosine; accepted: on every engine.", "",
              "| configuration | gate agreement | direction cosine | token cosine | conf. MAE | refined L2 [m] | "
              "per engine | accepted |", "|---|---|---|---|---|---|---|---|"]
    for t in r["tried"]:
        x = t["metrics"]
        per = ", ".join(f"{e} {100 * y['gate_agreement']:.2f} % / {y['direction_cosine_mean']:.5f}"
                        for e, y in x.get("engines", {}).items())
        lines.append(f"| {t['label']} | {100 * x['gate_agreement']:.2f} % | {x['direction_cosine_mean']:.5f} | "
                     f"{x['scene_token_cosine_mean']:.5f} | {x['confidence_mae']:.4f} | {x['refined_l2_mean_m']:.4f} | "
                     f"{per} | {x['accepted']} |")
    d = r.get("layer_debug")
    if d and d.get("skipped"):
        lines += ["", f"Layer debugger skipped ({d['skipped']}): it would hold ~{d['estimated_bytes'] / 2 ** 30:.1f} "
                  f"GiB of activations, above the {d['limit_bytes'] / 2 ** 30:.1f} GiB limit."]
    elif d:
        lines += ["", f"## Layers that hurt (encoder, QDQ debugger on {d['samples']} scenes)", "",
                  "| activation | SQNR vs FP32 [dB] | quantization SQNR [dB] | consumers |", "|---|---|---|---|"]
        for a in d["worst_activations"]:
            lines.append(f"| `{a['tensor']}` | {a['sqnr_db_vs_fp32']:.1f} | {a['sqnr_db_quantization']:.1f} | "
                         f"{', '.join(a['consumers'][:3])} |")
        lines += ["", "| weight | SQNR [dB] |", "|---|---|"]
        lines += [f"| `{w['weight']}` | {w['sqnr_db']:.1f} |" for w in d["worst_weights"]]
        lines += ["", f"Suggested float exclusions: {len(d['exclude_suggestion'])} nodes."]
    return "\n".join(lines) + "\n"
