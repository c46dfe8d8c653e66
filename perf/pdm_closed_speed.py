"""PDM-Closed seconds per scene, this checkout against a baseline revision, and whether the trajectories agree.

The world stage computes PDM-Closed for every scene's metric cache, so its cost scales the benchmark. Both versions
run alternately on the same caches (the ratio is fair on a busy machine); the baseline module is read with
`git show REV:scoring/pdm_closed.py`. Run:
    python perf/pdm_closed_speed.py --data DATA --every 25 --baseline b339cf8
"""
from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import scoring.metrics  # noqa: F401  (imported here so neither timed version pays scipy's import)
import scoring.pdm_closed as current
from scenes.metric_cache import load_metric_cache


def _baseline(rev: str):
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:scoring/pdm_closed.py"], check=True,
                         capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as d:  # the module is compiled while the file exists
        path = Path(d) / "pdm_closed_baseline.py"
        path.write_text(src)
        spec = importlib.util.spec_from_file_location("pdm_closed_baseline", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
        spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="a world folder (holds metric_cache/)")
    p.add_argument("--every", type=int, default=25, help="take every k-th metric cache, sorted by path")
    p.add_argument("--baseline", required=True, help="git revision to compare with")
    p.add_argument("--repeats", type=int, default=3, help="alternating passes over the scenes")
    a = p.parse_args(argv)
    if a.every < 1 or a.repeats < 1:
        raise ValueError(f"--every and --repeats must be >= 1, got {a.every} and {a.repeats}")
    files = sorted((a.data / "metric_cache").glob("*/*.npz"))[::a.every]
    if not files:
        raise FileNotFoundError(f"no metric caches under {a.data / 'metric_cache'} (run `drivever world` first)")
    caches = [load_metric_cache(f) for f in files]
    versions = {"baseline": _baseline(a.baseline), "this checkout": current}
    seconds = {name: [] for name in versions}
    outputs = {}
    for _ in range(a.repeats):
        for name, module in versions.items():
            t = time.perf_counter()
            outputs[name] = np.stack([module.pdm_closed_trajectory(c) for c in caches])
            seconds[name].append((time.perf_counter() - t) / len(caches))
    base, cur = (statistics.median(seconds[n]) for n in versions)
    print(f"{len(caches)} scenes, {a.repeats} alternating passes; median s per scene: baseline {a.baseline} "
          f"{base:.3f}, this checkout {cur:.3f} ({base / cur:.2f}x)")
    same = np.array_equal(outputs["baseline"], outputs["this checkout"])
    print("trajectories identical:", same)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
