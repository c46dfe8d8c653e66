"""Choose DriveVer's recipe on held-out navtrain logs (never on navtest): build the verification dataset of the
training logs, train each verifier variant on it, and verify the base planners' plans on the held-out logs.

    python -m evaluation.verifier_sweep --data RUN/data --planners SWEEP --out DIR [--variants direction,residual]

SWEEP is an `evaluation.recipe_sweep` folder: its `filters/challenging.json` (the training logs' challenging
scenes, with the held-out logs named in its rule), and the planners trained on the training logs only
(`--ego ego30 --md md30-ego30` by default). Those planners plan the held-out logs' challenging scenes (constant
velocity, PDM-Closed and the human beside them); their frozen mini-drivor encoder is the verifiers' (as in the
benchmark). Every variant is evaluated with the benchmark's evaluation and its paired 95% bootstrap ΔPDMS per
planner (direction variants also at other thresholds and steps) is printed and written to DIR/verifier_sweep.json.
Stages found done in DIR (a checkpoint, an onnx_dir, an evaluation) are reused.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SPLIT = "navtrain"
PLANNERS = ("constant-velocity", "ego-mlp", "mini-drivor", "pdm-closed", "human")
COLUMNS = ("drivever-fp32", "no-confidence", "thr-0.5", "thr-0.9", "thr-0.95", "alpha-0.25", "alpha-1")


@dataclass(frozen=True)
class Variant:
    target: str = "direction"
    epochs: int = 12  # the full scale's verifier_epochs
    lam: float = 0.5
    n_perturbed: int = 0  # the dataset's perturbed copies of the human per scene (dataset.perturb)


VARIANTS = {
    "direction": Variant("direction"),
    "residual": Variant("residual"),
    "direction-p24": Variant("direction", n_perturbed=24),
    "residual-p24": Variant("residual", n_perturbed=24),
}


def _heldout_filter(base: dict, held: set[str], path: Path) -> Path:
    """The challenging scenes of the logs the recipe sweep held out."""
    from scenes.scene_filters import filter_by_logs, write_scene_filter

    return write_scene_filter(path, filter_by_logs(base, held, True, {"name": "verifier-heldout"},
                                                   "verifier sweep: a training log"))


def _plan(data: Path, checkpoints: dict, out: Path, scene_filter: Path) -> None:
    """PLANS/<planner>.npz of every planner on the held-out scenes (the benchmark's `drivever plan` stage)."""
    from models.planners.plan import plan_split
    from scenes.plans import write_plans
    from scenes.scene_filters import resolve_scene_filter

    kept = resolve_scene_filter(data, SPLIT, str(scene_filter)).tokens
    for name in PLANNERS:
        tokens, traj = plan_split(checkpoints.get(name, name), data, SPLIT, batch_size=16, frame_interval=1,
                                  device="cpu", scene_tokens=kept, blank_cameras=False, progress=False)
        write_plans(out / f"{name}.npz", tokens, traj)


def sweep(data: Path, planners: Path, out: Path, names: list[str], ego: str, md: str) -> dict:
    from dataclasses import replace

    from dataset.build import build_dataset
    from dataset.config import DatasetConfig
    from evaluation.bootstrap import paired_bootstrap
    from evaluation.evaluate import EvalOptions, evaluate, load_planner_eval
    from export.onnx_export import export_onnx
    from models.options import VerifierTrainOptions
    from models.token_encoder import cache_tokens
    from models.verifier_training import train_verifier
    from parallel import Parallel
    from scenes.atomic import write_json
    from scenes.scene_filters import filter_path, read_scene_filter

    train_filter = planners / "filters" / "challenging.json"
    tf = read_scene_filter(train_filter)
    out.mkdir(parents=True, exist_ok=True)
    held = _heldout_filter(read_scene_filter(filter_path(data, SPLIT, "challenging")),
                           set(tf["rule"]["held_out_logs"]), out / "filters" / "heldout.json")
    encoder = planners / f"{md}.pt"

    def dataset(n_perturbed: int) -> Path:
        ds = out / ("dataset" if not n_perturbed else f"dataset-p{n_perturbed}")
        if not (ds / "manifest.json").is_file():
            build_dataset(data, SPLIT, ds, replace(DatasetConfig(), n_perturbed=n_perturbed,
                                                   scene_filter_file=str(train_filter.resolve())), progress=False)
        cache_tokens(data=data, split=SPLIT, encoder=encoder, out=ds, device="cpu", threads=0, parallel=Parallel(),
                     progress=False)
        return ds

    plans = out / "plans"
    if not (plans / "human.npz").is_file():
        plans.mkdir(parents=True, exist_ok=True)
        _plan(data, {"ego-mlp": planners / f"{ego}.pt", "mini-drivor": encoder}, plans, held)
    result = {"held_out_scenes": len(read_scene_filter(held)["tokens"]), "train_scenes": len(tf["tokens"]),
              "planners": {"ego-mlp": ego, "mini-drivor": md}, "variants": {}}
    ev = EvalOptions(thresholds=(0.5, 0.75, 0.9, 0.95), alphas=(0.25, 0.5, 1.0), max_steps=1, best_of=1)
    refined_of: dict[str, np.ndarray] = {}
    for name in names:
        v = VARIANTS[name]
        ckpt, onnx_dir, ev_dir = out / f"{name}.pt", out / "onnx" / name, out / "eval" / name
        if not ckpt.is_file():
            train_verifier(dataset=dataset(v.n_perturbed), out=ckpt, config="tiny", encoder=encoder, target=v.target,
                           loop=VerifierTrainOptions(epochs=v.epochs, lam=v.lam, seed=0), val_fraction=0.1,
                           run_dir=out / f"{name}.run", resume=False, stop_after=None, device="cpu", threads=0)
        if not (onnx_dir / "manifest.json").is_file():
            export_onnx(ckpt, onnx_dir)
        if not all((ev_dir / f"{p}.npz").is_file() for p in PLANNERS):
            evaluate(data=data, split=SPLIT, plans=plans, planners=PLANNERS, direction=onnx_dir, residual=None,
                     out=ev_dir, evaluation=ev, scene_filter=str(held), parallel=Parallel(), progress=False)
        rows = {}
        for p in PLANNERS:
            e = load_planner_eval(ev_dir / f"{p}.npz")
            score = e["scores"]["pdms/score"]
            base = score[:, e["names"].index("original")]
            refined = score[:, e["names"].index("drivever-fp32")]
            first = refined_of.setdefault(p, refined)  # the first variant's, which the others are compared with
            rows[p] = {"original": float(100 * base.mean()), "refined_share": float(np.mean(e["gated_fp32"]))}
            for c in COLUMNS if v.target == "direction" else COLUMNS[:1]:  # the sweeps step along a unit u
                iv = paired_bootstrap(100 * score[:, e["names"].index(c)], 100 * base)
                rows[p][c] = {"delta": iv.mean, "low": iv.low, "high": iv.high}
            iv = paired_bootstrap(100 * refined, 100 * first)
            rows[p]["minus_first"] = {"delta": iv.mean, "low": iv.low, "high": iv.high}
        result["variants"][name] = {**v.__dict__, "planners": rows}
        write_json(out / "verifier_sweep.json", result)
    return result


def format_table(result: dict) -> list[str]:
    lines = [f"held-out navtrain: {result['held_out_scenes']} challenging scenes; verifiers trained on "
             f"{result['train_scenes']} scenes of the other logs",
             "| variant | planner | original | refined | " + " | ".join(COLUMNS) + " |"]
    for name, v in result["variants"].items():
        for p, r in v["planners"].items():
            cells = [f"{r[c]['delta']:+.2f} [{r[c]['low']:+.2f}, {r[c]['high']:+.2f}]" if c in r else "—"
                     for c in COLUMNS]
            lines.append(f"| {name} | {p} | {r['original']:.2f} | {100 * r['refined_share']:.1f}% | "
                         + " | ".join(cells) + " |")
    names = list(result["variants"])
    for name in names[1:]:
        cells = [f"{p} {r['minus_first']['delta']:+.2f} [{r['minus_first']['low']:+.2f}, "
                 f"{r['minus_first']['high']:+.2f}]" for p, r in result["variants"][name]["planners"].items()]
        lines.append(f"{name} - {names[0]} (+ DriveVer, paired): " + ", ".join(cells))
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="a world's data root with navtrain and its filter")
    ap.add_argument("--planners", type=Path, required=True, help="a recipe_sweep --out folder")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--variants", default="direction,residual", help=f"comma-separated, of {sorted(VARIANTS)}")
    ap.add_argument("--ego", default="ego30", help="the sweep's ego-mlp variant (default ego30)")
    ap.add_argument("--md", default="md30-ego30", help="the sweep's mini-drivor variant (default md30-ego30)")
    a = ap.parse_args(argv)
    names = a.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown variants {unknown}; known {sorted(VARIANTS)}")
    for f in (a.planners / "filters" / "challenging.json", a.planners / f"{a.ego}.pt", a.planners / f"{a.md}.pt"):
        if not f.is_file():
            raise FileNotFoundError(f"{f} not found: run python -m evaluation.recipe_sweep --out {a.planners} "
                                    f"--variants {a.ego},{a.md} first")
    for line in format_table(sweep(a.data, a.planners, a.out, names, a.ego, a.md)):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
