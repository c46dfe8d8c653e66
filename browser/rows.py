"""The index table's data: one row per (scene, planner) with the original and DriveVer scores and decisions."""
from __future__ import annotations

import math

import numpy as np

from browser.run_data import RunData
from evaluation.evaluate import METRICS
from scenes.dataclasses import COMMAND_NAMES

SUBSCORE_KEYS = tuple(f"{m}.{k}" for m, (_, subs) in METRICS.items() for k in subs)  # "pdms.NC", ...
SCORE_KEYS = tuple(f"{m}.score" for m in METRICS)
VALUE_KEYS = SCORE_KEYS + SUBSCORE_KEYS
REFINED_VARIANT = "drivever-fp32"  # the product path: what DriveVer did


def _num(x, digits: int = 4):
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def scene_page_name(index: int, token: str) -> str:
    """File name of a scene's page: the token when it is a safe file name, else its index."""
    safe = token.replace("-", "").replace("_", "").isalnum() and len(token) <= 80
    return f"{token}.html" if safe else f"scene-{index:05d}.html"


def values(ev: dict, i: int, variant: str) -> dict:
    """{key: value} of VALUE_KEYS for scene i and one variant (NaN where not scored)."""
    col = ev["names"].index(variant)
    out = {}
    for key in VALUE_KEYS:
        m, k = key.split(".")
        arr = ev["scores"].get(f"{m}/{k}")
        out[key] = float(arr[i, col]) if arr is not None else math.nan
    return out


def changed_keys(before: dict, after: dict, tol: float = 1e-9) -> list[str]:
    """Sub-scores whose value differs between the original and DriveVer's trajectory (NaN on one side counts)."""
    out = []
    for k in SUBSCORE_KEYS:
        b, a = before[k], after[k]
        if math.isnan(b) and math.isnan(a):
            continue
        if math.isnan(b) != math.isnan(a) or abs(a - b) > tol:
            out.append(k)
    return out


def table_rows(data: RunData, label_thr: float | None) -> list[dict]:
    """Rows in scene order, planners in run order within a scene (JSON-ready: NaN -> None)."""
    rows = []
    for sc in data.scenes:
        page = scene_page_name(sc.index, sc.token)
        for planner in data.planners:
            ev = data.evals[planner]
            i = sc.index
            b, a = values(ev, i, "original"), values(ev, i, REFINED_VARIANT)
            p = float(ev["p_fp32"][i])
            before = b["pdms.score"]
            needed = None if (label_thr is None or math.isnan(before)) else int(before <= label_thr)
            rows.append({
                "t": sc.token, "i": sc.index, "lg": sc.log_name, "sc": sc.scenario,
                "cmd": COMMAND_NAMES[sc.command], "v": round(sc.speed, 2), "pl": planner, "p": _num(p),
                "g": int(math.isfinite(p) and p > data.threshold), "r": int(bool(ev["gated_fp32"][i])),
                "f": int(bool(ev["failed_fp32"][i])) if "failed_fp32" in ev else 0, "nd": needed,
                "b": [_num(b[k]) for k in VALUE_KEYS], "a": [_num(a[k]) for k in VALUE_KEYS],
                "ch": changed_keys(b, a), "href": f"scenes/{page}#{planner}",
            })
    return rows


def event_steps(ev: dict, i: int, variant: str) -> dict:
    """{event: step} of one scene and variant (-1: none; NaN -> -1 when the variant was not scored)."""
    from evaluation.evaluate import EVENTS

    col = ev["names"].index(variant)
    out = {}
    for k in EVENTS:
        v = float(ev["events"][k][i, col])
        out[k] = int(v) if math.isfinite(v) else -1
    return out


def sim_path(ev: dict, i: int, variant: str) -> np.ndarray | None:
    names = [str(n) for n in ev["events"].get("path_variants", [])]
    if variant not in names or "path_xy" not in ev["events"]:
        return None
    return np.asarray(ev["events"]["path_xy"][i, names.index(variant)])
