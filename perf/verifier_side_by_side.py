"""DriveVer's two trainings (direction, residual) one after another vs side by side: wall time on this machine.

    python perf/verifier_side_by_side.py --dataset RUN/dataset --encoder RUN/planners/mini-drivor.pt \
        [--epochs 2] [--batch-size 32] [--rounds 1] [--out X.json]
    python perf/verifier_side_by_side.py --steps --candidates 17 [--batch-size 32] [--n 30] [--hogs 1]

Why: the benchmark trains both verifiers on the same token cache; their steps are small matmuls, and on 2 cores one
torch process with 2 threads waits at every parallel region, so two 1-thread processes side by side may finish
sooner than two 2-thread runs in a row. This runs the benchmark's own code path (evaluation.stage_cache: a stage
group run one after another with the load-following thread count, or side by side in two spawned processes with one
thread each) on a real verification dataset, alternating the two modes per round, and prints the wall time of each,
the ratio, and the trained verifiers' held-out metrics (the modes must train equally good verifiers; threads change
float sums, so they are not bit-identical). `--steps` needs no run: it times training steps of the tiny DriveVer on
random inputs of the given shape (the full scale keeps 17 candidates per scene, 32 scenes per step) with 2 threads
alone, 1 thread alone, and two 1-thread processes at once, optionally beside `--hogs` busy processes (a shared
machine). Not a test: pytest does not collect it.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGETS = ("direction", "residual")


def _train(options) -> None:
    """One DriveVer training (module level: the side-by-side runner pickles it)."""
    from stages.train import run

    run(options)


def _specs(dataset: Path, encoder: Path, work: Path, epochs: int, batch_size: int, threads: int):
    from evaluation.stage_cache import Output, StageSpec
    from models.options import VerifierTrainOptions
    from stages.train import TrainOptions

    specs = []
    for target in TARGETS:
        opts = TrainOptions(dataset=dataset, out=work / f"{target}.pt", encoder=encoder, target=target,
                            loop=VerifierTrainOptions(epochs=epochs, batch_size=batch_size),
                            run_dir=work / f"train-{target}", device="cpu", threads=threads)
        specs.append(StageSpec(f"train-{target}", {}, [Output(dataset)], [Output(opts.out)], partial(_train, opts)))
    return specs


def _val_metrics(path: Path) -> dict:
    from models.checkpoint import load_checkpoint

    rows = load_checkpoint(path).extra.get("metrics") or []
    last = rows[-1] if rows else {}
    return {k: last.get(k) for k in ("val_auroc", "val_acc75", "val_cos", "seconds")}


def run_mode(mode: str, dataset: Path, encoder: Path, epochs: int, batch_size: int) -> dict:
    from parallel.threads import AUTO
    from evaluation.stage_cache import Run, one_after_another, side_by_side

    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        together = mode == "side-by-side"
        specs = _specs(dataset, encoder, work, epochs, batch_size, 1 if together else AUTO)
        run = Run(work / "run", log=lambda m: None)
        t0 = time.perf_counter()
        run.stage_group("verifiers" if together else None, specs,
                        (lambda p: side_by_side(p, workers=2)) if together else one_after_another)
        wall = time.perf_counter() - t0
        return {"mode": mode, "wall_s": wall, **{t: _val_metrics(work / f"{t}.pt") for t in TARGETS}}


def step_seconds(threads: int, candidates: int, batch_size: int, n: int) -> float:
    """Median seconds of one DriveVer training step (forward, loss, backward, AdamW) on random inputs."""
    import torch

    from models.config import PRESETS
    from models.train import _loss
    from models.verifier import DriveVer

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = PRESETS["tiny"]()
    model = DriveVer(cfg).train()
    b, k = batch_size, candidates
    target = torch.nn.functional.normalize(torch.randn(b, k, 24), dim=-1).view(b, k, 8, 3)
    batch = {"scene_tokens": torch.randn(b, cfg.n_scene_tokens, cfg.d_model), "candidates": torch.randn(b, k, 8, 3),
             "ego_status": torch.randn(b, 4), "command": torch.randint(0, 4, (b,)),
             "p_gt": (torch.rand(b, k) > 0.5).float(), "target": target,
             "target_mask": torch.ones(b, k, dtype=torch.bool), "valid": None}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    times = []
    for _ in range(n + 2):  # the first two warm up
        t0 = time.perf_counter()
        opt.zero_grad()
        _loss(model, batch, 0.5)[1].total.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[2:])


def _step_procs(count: int, threads: int, a) -> list[float]:
    import subprocess

    cmd = [sys.executable, __file__, "--one-step-run", str(threads), "--candidates", str(a.candidates),
           "--batch-size", str(a.batch_size), "--n", str(a.n)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(count)]
    return [float(p.communicate()[0].strip().splitlines()[-1]) for p in procs]


def steps(a) -> None:
    import subprocess

    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(a.hogs)]
    try:
        two = _step_procs(1, 2, a)[0]
        one = _step_procs(1, 1, a)[0]
        pair = _step_procs(2, 1, a)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    both, alone = max(pair), min(one, two)  # one after another, each training would run at its better count
    print(f"{a.batch_size} scenes x {a.candidates} candidates per step, {a.hogs} busy process(es) beside: 2 threads "
          f"alone {two:.3f} s, 1 thread alone {one:.3f} s, two 1-thread processes at once {pair[0]:.3f} / "
          f"{pair[1]:.3f} s per step")
    print(f"two trainings: one after another ({1 if one < two else 2} thread(s), the faster) {2 * alone:.3f} s per "
          f"pair of steps, side by side {both:.3f} s: {2 * alone / both:.2f}x")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, help="a verification dataset with its token cache")
    ap.add_argument("--encoder", type=Path, help="the mini-drivor checkpoint that made the tokens")
    ap.add_argument("--steps", action="store_true", help="time steps on random inputs instead (no dataset)")
    ap.add_argument("--candidates", type=int, default=17, help="--steps: candidates per scene")
    ap.add_argument("--n", type=int, default=30, help="--steps: timed steps per process")
    ap.add_argument("--hogs", type=int, default=0, help="--steps: busy processes spinning beside the measurement")
    ap.add_argument("--one-step-run", type=int, help=argparse.SUPPRESS)  # internal: one process of --steps
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=32, help="scenes per step (the full scale's 32)")
    ap.add_argument("--rounds", type=int, default=1, help="alternating rounds of both modes")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    a = ap.parse_args(argv)
    if a.one_step_run is not None:
        print(step_seconds(a.one_step_run, a.candidates, a.batch_size, a.n))
        return 0
    if a.steps:
        steps(a)
        return 0
    if a.dataset is None or a.encoder is None:
        ap.error("--dataset and --encoder are required (or --steps)")
    for p in (a.dataset, a.encoder):
        if not p.exists():
            raise FileNotFoundError(f"{p} does not exist (a benchmark run folder's dataset/ and planners/ hold them)")
    rows = []
    for r in range(a.rounds):
        for mode in ("one-after-another", "side-by-side") if r % 2 == 0 else ("side-by-side", "one-after-another"):
            row = run_mode(mode, a.dataset, a.encoder, a.epochs, a.batch_size)
            rows.append({"round": r, **row})
            print(json.dumps(rows[-1]), flush=True)
    med = {m: statistics.median(x["wall_s"] for x in rows if x["mode"] == m)
           for m in ("one-after-another", "side-by-side")}
    print(f"median wall: one after another {med['one-after-another']:.1f} s, side by side {med['side-by-side']:.1f} s: "
          f"{med['one-after-another'] / med['side-by-side']:.2f}x")
    if a.out:
        a.out.write_text(json.dumps({"rows": rows, "median_wall_s": med}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
