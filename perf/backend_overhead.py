"""Wall time of `drivever dataset` on one split with the local and the ray backend, 1 and 2 workers, interleaved.

    python perf/backend_overhead.py --work /tmp/backend_bench --logs 20 --rounds 3 --out backend_overhead.json

Writes (once) a `--logs`-log navtrain world with `drivever world`, then per round runs, in a rotated order:
`drivever dataset` with `--backend local --workers 1|2` and `--backend ray --workers 1|2` (each starts its own
single-machine Ray instance), and a bare Ray start + shutdown (the fixed cost inside the ray runs). Also measures
the per-scene costs that size a cluster run: world CPU seconds per scene (its summary), dataset seconds per scene
and stage (the shards' timings), and `drivever score` of every scene's 64 exported candidates, one worker.
Prints medians; every figure goes into the JSON.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

VARIANTS = {
    "local-1": ["--backend", "local", "--workers", "1"],
    "local-2": ["--backend", "local", "--workers", "2"],
    "ray-1": ["--backend", "ray", "--workers", "1"],
    "ray-2": ["--backend", "ray", "--workers", "2"],
}
RAY_START = "import logging, ray; ray.init(num_cpus=1, include_dashboard=False, logging_level=logging.WARNING); " \
            "ray.get(ray.remote(lambda: 0).remote()); ray.shutdown()"


def _timed(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def _dataset_per_scene(ds: Path) -> dict:
    per = [json.loads(p.read_text()) for p in sorted((ds / "timings").glob("*.json"))]
    scenes = sum(t["scenes_in_log"] for t in per)
    stages = {k: sum(t["seconds"][k] for t in per) / scenes for k in per[0]["seconds"]}
    return {"scenes": scenes, "seconds_per_scene": stages, "total_per_scene": sum(stages.values())}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, required=True, help="scratch folder (the world is kept and reused)")
    p.add_argument("--logs", type=int, default=20)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", type=Path, required=True, help="JSON with every run")
    a = p.parse_args(argv)
    dv = [sys.executable, "-m", "drivever.cli"]
    data = a.work / "data"
    res: dict = {"logs": a.logs, "rounds": a.rounds, "runs": {k: [] for k in list(VARIANTS) + ["ray-start"]}}
    if not (data / "world_summary_navtrain.json").is_file():
        res["world_wall_s"] = _timed(dv + ["world", "--out", str(data), "--split", "navtrain", "--logs", str(a.logs),
                                           "--seed", "0", "--workers", "2", "--quiet"])
    ws = json.loads((data / "world_summary_navtrain.json").read_text())
    res["world"] = {"scenes": ws["num_scenes"], "cpu_seconds": ws["cpu_seconds"],
                    "cpu_seconds_per_scene": sum(ws["cpu_seconds"].values()) / ws["num_scenes"]}
    names = list(VARIANTS) + ["ray-start"]
    for r in range(a.rounds):
        order = names[r % len(names):] + names[: r % len(names)]
        for name in order:
            if name == "ray-start":
                res["runs"][name].append(_timed([sys.executable, "-c", RAY_START]))
                continue
            out = a.work / f"ds-{name}-{r}"
            shutil.rmtree(out, ignore_errors=True)
            res["runs"][name].append(_timed(dv + ["dataset", "--data", str(data), "--split", "navtrain", "--out",
                                                  str(out), "--quiet"] + VARIANTS[name]))
            if name == "local-1" and "dataset" not in res:
                res["dataset"] = _dataset_per_scene(out)
            else:
                shutil.rmtree(out)
            print(f"round {r} {name}: {res['runs'][name][-1]:.1f} s", flush=True)
    cand = a.work / "candidates.npz"
    subprocess.run(dv + ["dataset", "--data", str(data), "--split", "navtrain", "--out", str(a.work / "ds-export"),
                         "--export-candidates", str(cand), "--quiet"], check=True, stdout=subprocess.DEVNULL)
    t = _timed(dv + ["score", "--data", str(data), "--split", "navtrain", "--trajectories", str(cand), "--metric",
                     "pdms", "--out", str(a.work / "score64.csv"), "--quiet"])
    res["score64"] = {"wall_s": t, "scenes": ws["num_scenes"], "seconds_per_scene": t / ws["num_scenes"]}
    res["median_s"] = {k: statistics.median(v) for k, v in res["runs"].items()}
    m = res["median_s"]
    res["ray_overhead_per_task_s"] = (m["ray-1"] - m["local-1"] - m["ray-start"]) / a.logs
    a.out.write_text(json.dumps(res, indent=1))
    print(json.dumps({k: res[k] for k in ("median_s", "ray_overhead_per_task_s", "world", "dataset", "score64")},
                     indent=1))


if __name__ == "__main__":
    main()
