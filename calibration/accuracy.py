"""INT8 against FP32 on held-out scenes: gate agreement, confidence error, direction cosine, refined-trajectory
difference and the PDMS of the refined trajectories (human + constant-velocity candidates).

Acceptance (issue): gate agreement >= 99 % and mean direction cosine >= 0.99. The precision under test runs on a
given engine (runtime/engines.py: ONNX Runtime, OpenVINO, OpenVINO with bf16 float math); the reference always on
ONNX Runtime in f32, whose FP32 graphs are the ones the export checked against torch.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from calibration.data import SceneSample, fixed_candidates

MIN_GATE_AGREEMENT = 0.99
MIN_DIRECTION_COSINE = 0.99


def compare_precisions(onnx_dir, samples: list[SceneSample], precision: str = "int8", reference: str = "fp32",
                       n_candidates: int = 16, threads: int | None = 2, metric: str = "pdms-v1.1",
                       score: bool = True, engine: str = "onnxruntime") -> dict[str, Any]:
    """Metrics of `precision` on the engine spec `engine` (runtime.engines.parse_engine) against `reference` on
    ONNX Runtime, on `samples` (see the module docstring)."""
    from runtime import Verifier
    from runtime.engines import parse_engine

    if not samples:
        raise ValueError("no evaluation samples")
    name, inference_precision = parse_engine(engine)
    # the key of the precision under test: its name, or "fp32 (openvino:bf16)" beside an ONNX Runtime "fp32"
    test = precision if precision != reference or (name, inference_precision) == ("onnxruntime", "f32") else \
        f"{precision} ({engine})"
    ver = {reference: Verifier(onnx_dir, precision=reference, threads=threads, memory_arena=False),
           test: Verifier(onnx_dir, precision=precision, threads=threads, memory_arena=False, engine=name,
                          inference_precision=inference_precision)}
    th = ver[reference].threshold
    gate_eq, conf_err, cos, token_cos, l2, l2_open = [], [], [], [], [], []
    gin: dict[str, list] = {reference: [], test: []}
    p_all: dict[str, list] = {reference: [], test: []}
    pdms: dict[str, list[float]] = {k: [] for k in ("input", f"{reference}", f"{test}",
                                                    f"{reference}_open", f"{test}_open")}
    pdms_failed = 0
    for i, s in enumerate(samples):
        x = ver[reference].preprocess(s.images)
        tok = {p: v.encode(x) for p, v in ver.items()}  # the same preprocessed input for both
        a, b = tok[reference].ravel(), tok[test].ravel()
        token_cos.append(float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30)))
        cands = fixed_candidates(s.candidates, max(n_candidates, len(s.candidates)), seed=1000 + i)
        p = {k: v.confidence(tok[k], s.ego_status, s.command, cands) for k, v in ver.items()}
        gate_eq.append((p[reference] > th) == (p[test] > th))
        for k in gin:
            gin[k].append(p[k] > th)
            p_all[k].append(p[k])
        conf_err.append(np.abs(p[reference] - p[test]))
        d = {k: v.direction(tok[k], s.ego_status, s.command, cands) for k, v in ver.items()}
        cos.append(np.sum(d[reference] * d[test], axis=(1, 2)) /
                   (np.linalg.norm(d[reference], axis=(1, 2)) * np.linalg.norm(d[test], axis=(1, 2)) + 1e-30))
        refined = {k: v.refine(None, s.ego_status, s.command, cands, scene_tokens=tok[k]).trajectory
                   for k, v in ver.items()}
        l2.append(np.linalg.norm(refined[reference][..., :2] - refined[test][..., :2], axis=-1).mean(axis=1))
        l2_open.append(ver[reference].alpha * np.linalg.norm(d[reference][..., :2] - d[test][..., :2],
                                                            axis=-1).mean(axis=1))
        if score and s.cache_path is not None:
            try:
                pdms_scene = _score_scene(s, ver, tok, reference, test, metric)
            except ValueError:
                pdms_failed += 1
            else:
                for k, v in pdms_scene.items():
                    pdms[k].append(v)
    gate_eq, conf_err, cos = np.concatenate(gate_eq), np.concatenate(conf_err), np.concatenate(cos)
    l2, l2_open = np.concatenate(l2), np.concatenate(l2_open)
    out = {
        "reference": reference, "precision": precision, "engine": engine, "label": test, "scenes": len(samples),
        "candidates": int(gate_eq.size), "candidates_per_scene": int(gate_eq.size // len(samples)),
        "threshold": th,
        "gate_agreement": float(gate_eq.mean()),
        "gated_in_rate": {k: float(np.concatenate(v).mean()) for k, v in gin.items()},
        # A random-weight (or well-calibrated) gate may sit far from p_th: agreement at the reference's median p is
        # the hardest threshold (half the candidates on each side); informative, not part of the acceptance.
        "gate_agreement_at_median_p": _agreement_at_median(np.concatenate(p_all[reference]),
                                                           np.concatenate(p_all[test])),
        "confidence_mae": float(conf_err.mean()), "confidence_max_abs": float(conf_err.max()),
        "direction_cosine_mean": float(cos.mean()), "direction_cosine_min": float(cos.min()),
        "direction_cosine_p01": float(np.percentile(cos, 1)),
        "scene_token_cosine_mean": float(np.mean(token_cos)), "scene_token_cosine_min": float(np.min(token_cos)),
        "refined_l2_mean_m": float(l2.mean()), "refined_l2_max_m": float(l2.max()),
        "refined_l2_gate_open_mean_m": float(l2_open.mean()), "refined_l2_gate_open_max_m": float(l2_open.max()),
        "pdms_metric": metric, "pdms_scenes": len(pdms["input"]), "pdms_failed_scenes": pdms_failed,
        "pdms": {k: (float(np.mean(v)) if v else None) for k, v in pdms.items()},
    }
    out["accepted"] = bool(out["gate_agreement"] >= MIN_GATE_AGREEMENT
                           and out["direction_cosine_mean"] >= MIN_DIRECTION_COSINE)
    return out


def _agreement_at_median(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    t = float(np.median(a))
    return {"threshold": t, "agreement": float(np.mean((a > t) == (b > t)))}


def _score_scene(s: SceneSample, ver, tok, reference: str, precision: str, metric: str) -> dict[str, float]:
    """Mean PDMS over the scene's base candidates: as given, refined by each precision (manifest gate and open)."""
    from scenes.metric_cache import load_metric_cache
    from scoring.pdm_score import score_candidates

    cache = load_metric_cache(s.cache_path)
    base = s.candidates
    sets = {"input": base}
    for k in (reference, precision):
        sets[k] = ver[k].refine(None, s.ego_status, s.command, base, scene_tokens=tok[k]).trajectory
        # threshold 0: every candidate gated in, the refinement's own effect on the score
        sets[f"{k}_open"] = ver[k].refine(None, s.ego_status, s.command, base, scene_tokens=tok[k],
                                          threshold=0.0).trajectory
    allc = np.concatenate([sets[k] for k in sets]).astype(np.float64)
    res = score_candidates(cache, allc, metric)
    sc = np.asarray(res.score, np.float64).reshape(len(sets), len(base))
    return {k: float(np.mean(sc[i])) for i, k in enumerate(sets)}


def markdown(report: dict[str, Any]) -> str:
    """The accuracy part of the calibration report as Markdown."""
    def f(v, fmt="{:.4f}"):
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)

    r = report
    ref, prec = r["reference"], r.get("label", r["precision"])
    lines = [
        f"| metric ({prec} on {r.get('engine', 'onnxruntime')} vs {ref} on onnxruntime, {r['scenes']} held-out scenes x {r['candidates_per_scene']} candidates) | value | threshold |",
        "|---|---|---|",
        f"| gate-decision agreement (p > {r['threshold']}) | {f(100 * r['gate_agreement'], '{:.2f}')} % | >= {100 * MIN_GATE_AGREEMENT:.0f} % |",
        f"| gate agreement at the {ref} median p = {r['gate_agreement_at_median_p']['threshold']:.4f} (hardest threshold; informative) | {100 * r['gate_agreement_at_median_p']['agreement']:.2f} % | |",
        f"| gated-in rate {ref} / {prec} | {f(r['gated_in_rate'][ref], '{:.3f}')} / {f(r['gated_in_rate'][prec], '{:.3f}')} | |",
        f"| confidence mean abs error (max) | {f(r['confidence_mae'])} ({f(r['confidence_max_abs'])}) | |",
        f"| direction cosine mean (p01, min) | {f(r['direction_cosine_mean'], '{:.5f}')} ({f(r['direction_cosine_p01'], '{:.5f}')}, {f(r['direction_cosine_min'], '{:.5f}')}) | >= {MIN_DIRECTION_COSINE} |",
        f"| scene-token cosine mean (min) | {f(r['scene_token_cosine_mean'], '{:.5f}')} ({f(r['scene_token_cosine_min'], '{:.5f}')}) | |",
        f"| refined-trajectory L2, manifest gate: mean (max) [m] | {f(r['refined_l2_mean_m'])} ({f(r['refined_l2_max_m'])}) | |",
        f"| refined-trajectory L2, gate open: mean (max) [m] | {f(r['refined_l2_gate_open_mean_m'])} ({f(r['refined_l2_gate_open_max_m'])}) | |",
    ]
    p = r["pdms"]
    lines += ["", f"PDMS ({r['pdms_metric']}, mean over {r['pdms_scenes']} scenes of the human and constant-velocity "
              f"candidates; {r['pdms_failed_scenes']} scenes failed to score):", "",
              "| candidates | PDMS |", "|---|---|",
              f"| as given | {f(p['input'])} |",
              f"| refined by {ref} (manifest gate) | {f(p[ref])} |", f"| refined by {prec} (manifest gate) | {f(p[prec])} |",
              f"| refined by {ref} (gate open) | {f(p[ref + '_open'])} |",
              f"| refined by {prec} (gate open) | {f(p[prec + '_open'])} |"]
    return "\n".join(lines)
