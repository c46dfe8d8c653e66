"""Score the human and constant velocity in every scene of logs forced to one scenario (a scenario's tuning check),
or of logs drawn from the world's scenario mix.

    python perf/scenario_scan.py --scenario merge [--split navtest --seed 123 --logs 0:40] [--out scan.json]
    python perf/scenario_scan.py --scenario mix --logs 0:60   # the mix `drivever world` draws, totals per scenario

For each log (no images, PDM-Closed reference as the world command writes it): its scenes, how many the
`challenging` rule keeps (constant velocity PDMS < 0.8, human >= 0.8), the scenes where the human fails and the
ego collisions the simulator counted. Logs without a route have no scenes and are listed as such. Not a test.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _logs(text: str) -> range:
    a, sep, b = text.partition(":")
    if not sep or not a.isdigit() or not b.isdigit() or int(b) <= int(a):
        raise argparse.ArgumentTypeError(f"--logs wants START:STOP with STOP > START (log indices), got {text!r}")
    return range(int(a), int(b))


def scan_log(scenario: str | None, split: str, seed: int, index: int) -> dict:
    """One log forced to `scenario` (None: drawn from the mix): per-scene human and constant-velocity PDMS v1.1 and
    the log's statistics."""
    from scoring.episode_scores import episode_scores

    with tempfile.TemporaryDirectory() as d:
        stats, human, cv = episode_scores(d, split, seed, index, scenario=scenario)
    return {"index": index, "log_name": stats["log_name"], "scenario": stats["scenario"], "route": stats["route"],
            "scenes": int(len(human)),
            "kept": int(((cv < 0.8) & (human >= 0.8)).sum()), "cv_fails": int((cv < 0.8).sum()),
            "human_fails": [(i, round(float(h), 3)) for i, h in enumerate(human) if h < 0.8],
            "collisions": int(stats["collisions"]), "lane_changes": int(stats["lane_changes"])}


def main(argv=None) -> int:
    from scenes.world.scenarios import SCENARIOS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, help=f"'mix' (the world's weights) or one of {', '.join(SCENARIOS)}")
    p.add_argument("--split", default="navtest")
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--logs", type=_logs, default=range(0, 20), help="log indices START:STOP (default 0:20)")
    p.add_argument("--out", type=Path, default=None, help="also write the per-log rows and the totals as JSON")
    args = p.parse_args(argv)
    if args.scenario != "mix" and args.scenario not in SCENARIOS:
        p.error(f"unknown scenario {args.scenario!r}, expected 'mix' or one of {', '.join(SCENARIOS)}")

    rows = []
    for i in args.logs:
        r = scan_log(None if args.scenario == "mix" else args.scenario, args.split, args.seed, i)
        rows.append(r)
        print(json.dumps(r), flush=True)
    scored = [r for r in rows if r["scenes"]]
    scenes = sum(r["scenes"] for r in scored)
    total = {"scenario": args.scenario, "split": args.split, "seed": args.seed, "logs": len(rows),
             "logs_with_scenes": len(scored), "scenes": scenes, "kept": sum(r["kept"] for r in scored),
             "keep_rate": sum(r["kept"] for r in scored) / max(scenes, 1),
             "cv_fails": sum(r["cv_fails"] for r in scored),
             "human_fail_scenes": sum(len(r["human_fails"]) for r in scored),
             "logs_with_human_fails": sum(bool(r["human_fails"]) for r in scored),
             "logs_with_collisions": sum(r["collisions"] > 0 for r in scored)}
    print(json.dumps(total))
    by = {}
    for r in scored:
        b = by.setdefault(r["scenario"], {"scenes": 0, "kept": 0, "cv_fails": 0, "human_fail_scenes": 0})
        for k in ("scenes", "kept", "cv_fails"):
            b[k] += r[k]
        b["human_fail_scenes"] += len(r["human_fails"])
    total["per_scenario"] = dict(sorted(by.items()))
    for name, b in total["per_scenario"].items():
        print(f"{name:26s} scenes {b['scenes']:4d}  kept {b['kept']:4d} ({b['kept'] / b['scenes']:6.1%})  "
              f"human fails {b['human_fail_scenes']:3d} ({b['human_fail_scenes'] / b['scenes']:5.1%})")
    if args.out:
        from scenes.atomic import write_json

        write_json(args.out, {"total": total, "logs": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
