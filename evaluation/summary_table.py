"""The README's summary rows of a benchmark run, read from its report.json so that no figure is retyped.

`python -m evaluation.summary_table RUN/report/report.json [--wide]` prints one Markdown row per planner: PDMS on
the filtered navtest, DriveVer's ΔPDMS there (FP32, the manifest's gate), and the same two on the unfiltered split
where the run evaluated it; `--wide` adds INT8, the share refined, no gate and DriveVer on blank cameras. Values
in %, Δ in points with the report's 95% paired bootstrap interval.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from evaluation.tables import PLANNER_LABEL

HEADER = ("| planner | challenging navtest | + DriveVer: ΔPDMS | all {n_all} navtest scenes | + DriveVer: ΔPDMS |\n"
          "|---|---:|---:|---:|---:|")
WIDE_HEADER = ("| planner | PDMS | + DriveVer FP32: ΔPDMS | INT8: ΔPDMS | refined | no gate: ΔPDMS | "
               "DriveVer on blank cameras: ΔPDMS | all {n_all} navtest scenes: PDMS / ΔPDMS |\n"
               "|---|---:|---:|---:|---:|---:|---:|---:|")


def _delta(entry: dict | None) -> str:
    """'+1.07 [-0.01, +3.22]' from a report variant entry {'mean', 'delta': {'mean', 'low', 'high'}}."""
    if not entry or "delta" not in entry:
        return ""
    d = entry["delta"]
    return f"{100 * d['mean']:+.2f} [{100 * d['low']:+.2f}, {100 * d['high']:+.2f}]"


def _pct(x: float | None) -> str:
    return "" if x is None or not math.isfinite(x) else f"{100 * x:.2f}"


def summary_rows(report: dict, wide: bool = False) -> str:
    """The Markdown table (header and one row per planner, in the benchmark tables' planner order)."""
    for key in ("planners", "scenes"):
        if key not in report:
            raise ValueError(f"not a benchmark report: no {key!r} key (expected RUN/report/report.json)")
    unfiltered = report.get("unfiltered") or {}
    n_all = next((u["scenes"] for u in unfiltered.values()), "unfiltered")
    lines = [(WIDE_HEADER if wide else HEADER).format(n_all=n_all)]
    order = [p for p in PLANNER_LABEL if p in report["planners"]] + \
        sorted(p for p in report["planners"] if p not in PLANNER_LABEL)
    for name in order:
        pdms = report["planners"][name]["pdms"]
        u = unfiltered.get(name, {}).get("pdms", {})
        label, base, fp32 = PLANNER_LABEL.get(name, name), _pct(pdms.get("original")), _delta(pdms.get("drivever-fp32"))
        if wide:
            rate = report["planners"][name].get("refined_rate")
            refined = "" if rate is None or not math.isfinite(rate) else f"{100 * rate:.1f}%"
            everything = f"{_pct(u.get('original'))} / {_delta(u.get('drivever-fp32'))}" if u else ""
            lines.append(f"| {label} | {base} | {fp32} | {_delta(pdms.get('drivever-int8'))} | {refined} | "
                         f"{_delta(pdms.get('no-confidence'))} | {_delta(pdms.get('no-images'))} | {everything} |")
        else:
            lines.append(f"| {label} | {base} | {fp32} | {_pct(u.get('original'))} | {_delta(u.get('drivever-fp32'))} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="a benchmark run's report/report.json")
    ap.add_argument("--wide", action="store_true", help="add INT8, refined share, no gate and blank-camera columns")
    args = ap.parse_args(argv)
    if not args.report.is_file():
        raise FileNotFoundError(f"{args.report}: no such report (drivever benchmark / quickstart writes "
                                "RUN/report/report.json)")
    try:
        report = json.loads(args.report.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{args.report}: not JSON ({e})") from None
    print(summary_rows(report, wide=args.wide))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
