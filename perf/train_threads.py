"""Torch training threads on a shared CPU: mini-drivor step time per thread count, alone and beside busy processes.

    python perf/train_threads.py --data DIR [--split navtrain] [--threads 1,2] [--hogs 0,1] [--rounds 5] --out X.json

Why: on 2 cores shared with one other busy process, quickstart's mini-drivor epochs were seen to take 90-108 s
instead of ~12 s with torch's default of one thread per core (each intra-op parallel region waits for the thread
that lost its core). This times the real training step (planner_loss, backward, AdamW) of the tiny mini-drivor on
real scenes of a split, for every thread count, with 0, 1, ... "hog" processes spinning on the CPU, interleaved in
rounds so the machine's other load hits every setting alike. It prints the median step time per setting and the
ratio to the default (threads = cores) in the same hog condition. Not a test: pytest does not collect it.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

HOG = "while True: pass"


def _hogs(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(n)]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
        p.wait()


def time_steps(data_root: Path, split: str, threads: list[int], hogs: list[int], rounds: int, steps: int,
               batch_size: int, log=print) -> dict:
    import torch

    from models.epoch_loop import to_device
    from models.planners import build_planner, load_planner_data, planner_config
    from models.planners.train import planner_loss

    pc = planner_config("mini-drivor", "tiny")
    data = load_planner_data(data_root, split, pc.model, with_images=True, with_bev=pc.bev_weight > 0,
                             progress=False)
    if len(data) == 0:
        raise ValueError(f"split {split!r} of {data_root} has no scenes to train on")
    torch.manual_seed(0)
    model = build_planner(pc)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    idx = torch.arange(batch_size) % len(data)
    batch = to_device(data.batch(idx), torch.device("cpu"))

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        planner_loss(model, batch)["loss"].backward()
        opt.step()

    times: dict[str, list[float]] = {}
    for r in range(rounds):
        for h in hogs:
            procs = _hogs(h)
            try:
                time.sleep(0.5)
                for t in threads:
                    torch.set_num_threads(t)
                    step()  # warm-up for this thread count
                    for _ in range(steps):
                        t0 = time.perf_counter()
                        step()
                        times.setdefault(f"threads={t} hogs={h}", []).append(time.perf_counter() - t0)
            finally:
                _stop(procs)
        log(f"round {r + 1}/{rounds} done")
    cores = os.cpu_count() or 1
    rows = []
    for h in hogs:
        ref = float(np.median(times[f"threads={min(cores, max(threads))} hogs={h}"]))
        for t in threads:
            ts = times[f"threads={t} hogs={h}"]
            med, p90 = (float(v) for v in np.percentile(ts, [50, 90]))
            rows.append({"threads": t, "hogs": h, "median_s": med, "p90_s": p90, "steps": len(ts),
                         "vs_default": med / ref})
    return {"data": str(data_root), "split": split, "batch_size": batch_size, "cores": cores,
            "loadavg_end": os.getloadavg(), "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="data root of a world (drivever world)")
    ap.add_argument("--split", default="navtrain")
    ap.add_argument("--threads", default="1,2", help="comma-separated torch intra-op thread counts")
    ap.add_argument("--hogs", default="0,1", help="comma-separated numbers of busy processes beside training")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=3, help="timed steps per setting and round")
    ap.add_argument("--batch-size", type=int, default=16, help="the planner trainer's default")
    ap.add_argument("--out", type=Path, help="write the table as JSON here")
    a = ap.parse_args(argv)
    threads = [int(x) for x in a.threads.split(",")]
    hogs = [int(x) for x in a.hogs.split(",")]
    if min(threads) < 1 or min(hogs) < 0 or a.rounds < 1 or a.steps < 1:
        raise ValueError("threads >= 1, hogs >= 0, rounds >= 1 and steps >= 1 are required")
    res = time_steps(a.data, a.split, threads, hogs, a.rounds, a.steps, a.batch_size)
    print("| threads | hogs | median step [s] | p90 [s] | vs threads=cores, same hogs |")
    print("|---:|---:|---:|---:|---:|")
    for r in res["rows"]:
        print(f"| {r['threads']} | {r['hogs']} | {r['median_s']:.3f} | {r['p90_s']:.3f} | {r['vs_default']:.2f} |")
    if a.out:
        a.out.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
