"""Time each command of the recipe in docs/real-navsim.md on the stand-ins (tests/navsim_standin.py), for the
doc's cost table: `python tests/navsim_recipe_costs.py --config tiny|paper --out COSTS.json [--image-size 1920x1080]`.

The recipe's lines run one by one, as written, at the given preset (CFG, and the DrivoR stand-in's widths), on
cpu with `--workers`, plus the scale flags of `--scale-flags` (a JSON object: stage -> extra flags). Each line's
wall time and CPU time (user + system of its processes) are recorded with the scenes it handled, so a
per-1,000-scene cost is a linear extrapolation."""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import navsim_standin as ns


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", choices=("tiny", "paper"), required=True)
    p.add_argument("--out", type=Path, required=True, help="costs JSON")
    p.add_argument("--base", type=Path, required=True, help="folder for the stand-ins and the run (emptied)")
    p.add_argument("--image-size", default="320x180", help="stand-in camera JPEGs, WxH")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--scale-flags", default="{}", help="JSON: stage -> flags appended to its recipe line")
    p.add_argument("--stop-after", default=None, help="stop after the first line of this stage")
    a = p.parse_args()
    from models.config import PRESETS

    if a.base.exists():
        shutil.rmtree(a.base)
    w, h = (int(v) for v in a.image_size.split("x"))
    t0 = time.perf_counter()
    env = ns.standin_install(a.base, PRESETS[a.config](), image_size=(w, h),
                             cameras=tuple(PRESETS[a.config]().camera_order))
    standins_s = time.perf_counter() - t0
    replace = {"CFG=paper": f"CFG={a.config}", "--device cuda": "--device cpu", "--workers 8": f"--workers {a.workers}"}
    lines = ns.at_scale(ns.recipe_lines(), replace, json.loads(a.scale_flags))
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, **env, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    steps, prelude = [], []
    for ln in lines:
        if not ln.startswith("drivever "):
            prelude.append(ln)
            continue
        script = "set -euo pipefail\n" + "\n".join(prelude) + f"\n{ln}\n"
        t, cpu = time.perf_counter(), _children_cpu()
        r = subprocess.run(["bash", "-c", script], env=env, capture_output=True, text=True)
        seconds, cpu_s = time.perf_counter() - t, _children_cpu() - cpu
        (a.base / f"step{len(steps):02d}.log").write_text(f"$ {ln}\n{r.stdout}{r.stderr}")
        steps.append({"command": ln, "seconds": round(seconds, 2), "cpu_seconds": round(cpu_s, 2), "rc": r.returncode,
                      "load_average_1min": round(os.getloadavg()[0], 2)})  # the machine is shared
        print(f"{seconds:8.1f} s  {cpu_s:8.1f} cpu-s  rc {r.returncode}  {ln[:150]}", flush=True)
        if r.returncode != 0:
            print(r.stdout[-3000:], r.stderr[-3000:], file=sys.stderr)
            break
        prelude = [x for x in prelude if not x.startswith("ln ")]  # the links are made once
        if a.stop_after and ln.split()[1] == a.stop_after:
            break
    tokens = ns.expected_tokens()
    doc = {"config": a.config, "image_size": [w, h], "workers": a.workers, "scale_flags": json.loads(a.scale_flags),
           "scenes": {k: len(v) for k, v in tokens.items()}, "cache_files": sum(map(len, tokens.values())),
           "standins_s": round(standins_s, 1), "steps": steps,
           "machine": {"cpu": _cpu(), "cores": os.cpu_count(), "python": platform.python_version()}}
    a.out.write_text(json.dumps(doc, indent=1))
    return 0 if all(s["rc"] == 0 for s in steps) else 1


def _children_cpu() -> float:
    """User + system CPU seconds of the finished child processes so far (the machine is shared: wall time alone
    depends on the other load)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cpu() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


if __name__ == "__main__":
    sys.exit(main())
