"""Preprocessing of four camera JPEGs, stage by stage and old vs new, interleaved in one process.

    python perf/preprocess_stages.py --size 126x224 --source 1920x1080 [--old-rev main] [--threads 2] [--out F.json]
    python perf/preprocess_stages.py --size 126x224 --data /tmp/w20 --split navtest   # a world's camera JPEGs

Stages (one camera at a time, summed over the four; each timed on its own): read the file bytes, DCT-reduced
decode at the reduction `runtime.preprocess.reduction_factor` picks (and a full decode for scale), BGR -> RGB,
resize to the model input (INTER_AREA and INTER_LINEAR), normalise + HWC -> CHW. Then the whole
`Preprocessing.__call__` of this checkout ("new") against `runtime/preprocess.py` as it is at `--old-rev`
("old", loaded from git into its own module), interleaved round by round; medians and the new / old ratio.
The JPEGs are `profiling.synthetic_inputs.synthetic_jpegs` (textured noise, quality 90: ~750 kB at 1920x1080, larger
files than camera frames, so decode times are on the pessimistic side: Huffman decoding, which no DCT reduction
skips, scales with the compressed bytes), or with --data/--split the first scene's four camera JPEGs of a
`drivever world` split (rendered, ~90 kB at 1920x1080). Not a test: pytest does not collect it.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _hw(text: str) -> tuple[int, int]:
    a, b = (int(v) for v in text.lower().split("x"))
    return a, b


def old_module(rev: str, work: Path):
    """runtime/preprocess.py at git revision `rev`, imported as its own module (it imports runtime.manifest)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:runtime/preprocess.py"], check=True,
                         capture_output=True, text=True).stdout
    path = work / f"preprocess_{rev.replace('/', '_')}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def interleaved(fns: dict, rounds: int, warmup: int = 3) -> dict:
    """{name: fn} -> {name: {p50, p90 [ms], rounds}}, each round calling every fn once, the order rotated by
    one each round (so no fn always runs first, after the others' cache and scheduler effects)."""
    for f in fns.values():
        for _ in range(warmup):
            f()
    times = {k: [] for k in fns}
    names = list(fns)
    for r in range(rounds):
        for k in names[r % len(names):] + names[:r % len(names)]:
            t0 = time.perf_counter()
            fns[k]()
            times[k].append(time.perf_counter() - t0)
    return {k: {"p50": 1e3 * float(np.median(v)), "p90": 1e3 * float(np.percentile(v, 90)), "rounds": len(v)}
            for k, v in times.items()}


def stage_fns(paths: dict, target: tuple[int, int]) -> dict:
    """{stage: fn over the four cameras}, each stage on the previous stage's output (made once here)."""
    import cv2

    from runtime.preprocess import _REDUCED_FLAGS, reduction_factor

    h, w = target
    data = {c: np.fromfile(p, dtype=np.uint8) for c, p in paths.items()}
    full_hw = cv2.imdecode(next(iter(data.values())), cv2.IMREAD_COLOR).shape[:2]
    r = reduction_factor(full_hw, target)
    flag = _REDUCED_FLAGS[r]
    bgr = {c: cv2.imdecode(d, flag) for c, d in data.items()}
    rgb = {c: cv2.cvtColor(b, cv2.COLOR_BGR2RGB) for c, b in bgr.items()}
    small = {c: cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for c, x in rgb.items()}
    mul = np.float32(1 / (255 * 0.226))
    return {
        "read_bytes": lambda: [np.fromfile(p, dtype=np.uint8) for p in paths.values()],
        f"decode_reduced_{r}": lambda: [cv2.imdecode(d, flag) for d in data.values()],
        "decode_full": lambda: [cv2.imdecode(d, cv2.IMREAD_COLOR) for d in data.values()],
        "bgr_to_rgb": lambda: [cv2.cvtColor(b, cv2.COLOR_BGR2RGB) for b in bgr.values()],
        "resize_area": lambda: [cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for x in rgb.values()],
        "resize_linear": lambda: [cv2.resize(x, (w, h), interpolation=cv2.INTER_LINEAR) for x in rgb.values()],
        "normalise_transpose": lambda: [np.ascontiguousarray((x.astype(np.float32) * mul - 2.0).transpose(2, 0, 1))
                                        for x in small.values()],
    }, r


def resize_error(paths: dict, target: tuple[int, int], interpolation: str) -> dict:
    """|reduced decode + `interpolation` - full decode + INTER_AREA (the reference)| in uint8 grey levels."""
    import cv2

    from runtime.preprocess import decode_rgb, read_rgb

    h, w = target
    flag = getattr(cv2, interpolation)
    d = np.concatenate([np.abs(cv2.resize(decode_rgb(p, target_hw=target)[0], (w, h), interpolation=flag)
                               .astype(np.int16) - cv2.resize(read_rgb(p), (w, h), interpolation=cv2.INTER_AREA))
                        .ravel() for p in paths.values()])
    return {"mean": float(d.mean()), "p99": float(np.percentile(d, 99)), "max": float(d.max())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=_hw, default=(126, 224), help="model input HxW (default 126x224)")
    p.add_argument("--source", type=_hw, default=(1920, 1080), help="JPEG WxH (default 1920x1080)")
    p.add_argument("--old-rev", default="main", help="git revision of the old runtime/preprocess.py")
    p.add_argument("--threads", type=int, default=2, help="decode threads of the new Preprocessing")
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--data", type=Path, help="data root of a world: time its first scene's JPEGs instead")
    p.add_argument("--split", help="with --data: the split")
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)

    from dataclasses import replace

    from profiling.cpu import cpu_description
    from profiling.synthetic_inputs import synthetic_jpegs
    from runtime.contract import CAMERA_ORDER, IMAGE_MEAN, IMAGE_STD
    from runtime.preprocess import Preprocessing

    work = Path(tempfile.mkdtemp(prefix="preprocess_stages."))
    if args.data is not None:
        from calibration.data import load_samples, split_scene_tokens

        paths = load_samples(args.data, args.split, CAMERA_ORDER, split_scene_tokens(args.data, args.split)[:1])[0].images
    else:
        paths = synthetic_jpegs(work / "jpegs", args.source)
    kb = {c: os.path.getsize(p) / 1024 for c, p in paths.items()}
    stages, r = stage_fns(paths, args.size)
    st = interleaved(stages, args.rounds)
    old = old_module(args.old_rev, work).Preprocessing(args.size, CAMERA_ORDER, IMAGE_MEAN, IMAGE_STD)
    new = Preprocessing(args.size, CAMERA_ORDER, IMAGE_MEAN, IMAGE_STD)
    fns = {"old": lambda: old(paths), "new_1_thread": lambda: replace(new, threads=1)(paths)}
    fns["new"] = (lambda pre=replace(new, threads=args.threads): pre(paths))
    whole = interleaved(fns, args.rounds)
    diff = np.abs(fns["new"]() - fns["old"]())
    accuracy = {interp: resize_error(paths, args.size, interp) for interp in ("INTER_AREA", "INTER_LINEAR")}
    out = {"size_hw": list(args.size), "source_wh": list(args.source), "jpegs": {c: str(p) for c, p in paths.items()}, "jpeg_kb": kb, "reduction": r,
           "threads": args.threads, "stages_ms": st, "whole_ms": whole,
           "ratio_new_over_old_p50": whole["new"]["p50"] / whole["old"]["p50"],
           "max_abs_diff_new_vs_old": float(diff.max()),
           "vs_full_decode_inter_area_grey_levels": accuracy, "load_average": list(os.getloadavg()),
           "cpu": cpu_description().model}
    for k, v in {**st, **whole}.items():
        print(f"{k:>22}: p50 {v['p50']:7.2f} ms  p90 {v['p90']:7.2f} ms  ({v['rounds']} rounds)")
    print(f"new / old p50 = {out['ratio_new_over_old_p50']:.3f}; max |new - old| = {out['max_abs_diff_new_vs_old']:.3g}"
          f"; reduction 1/{r}; JPEG sizes {', '.join(f'{v:.0f}' for v in kb.values())} kB; "
          f"load {os.getloadavg()[0]:.2f}")
    for k, v in accuracy.items():
        print(f"reduced decode + {k} vs full decode + INTER_AREA: mean {v['mean']:.3f}, p99 {v['p99']:.1f}, "
              f"max {v['max']:.0f} grey levels")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
