"""What `drivever --reproducible` costs in training time: mini-drivor trained with and without the mode,
alternating, on the same data and thread count; prints the median seconds per epoch of each and their ratio.

    python perf/reproducible_cost.py --data DATA --split navtrain --epochs 3 --rounds 3 [--planner mini-drivor]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def epoch_seconds(data: Path, split: str, planner: str, epochs: int, reproducible: bool, work: Path) -> list[float]:
    out = work / f"{planner}-{int(reproducible)}.pt"
    cmd = [sys.executable, "-m", "drivever.cli", *(["--reproducible"] if reproducible else []), "train-planner",
           "--data", str(data), "--split", split, "--planner", planner, "--out", str(out), "--run-dir",
           str(work / f"run-{int(reproducible)}"), "--epochs", str(epochs), "--threads", "2", "--device", "cpu",
           "--scene-filter", "all", "--quiet"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    import torch

    rows = torch.load(out, map_location="cpu", weights_only=False)["metrics"]
    return [float(r["seconds"]) for r in rows[1:]]  # the first epoch carries one-off costs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--split", default="navtrain")
    ap.add_argument("--planner", default="mini-drivor")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path, help="also write the raw seconds here")
    a = ap.parse_args(argv)
    seconds = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(a.rounds):
            for mode in (False, True):
                seconds[mode] += epoch_seconds(a.data, a.split, a.planner, a.epochs, mode, Path(tmp))
    free, pinned = statistics.median(seconds[False]), statistics.median(seconds[True])
    print(f"{a.planner}, 2 threads, median seconds per epoch over {len(seconds[False])} epochs each: "
          f"default {free:.2f}, --reproducible {pinned:.2f}, ratio {pinned / free:.2f}x")
    if a.json:
        a.json.write_text(json.dumps({"default": seconds[False], "reproducible": seconds[True]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
