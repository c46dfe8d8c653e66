"""Tune a base planner's recipe on held-out navtrain logs (never on navtest): train each variant on the other logs,
then plan and score the held-out logs' challenging scenes (PDMS v1.1), with the cameras and blank.

    python -m evaluation.recipe_sweep --data RUN/data --out DIR [--held-out 0.25] [--variants md10,md30,...]

Variants (name: planner, epochs, BEV weight, training scenes, seed offset, ego-mlp prior): see VARIANTS. Training
scenes `challenging` are the challenging filter's kept scenes of the training logs, `all` every scene of the
training logs (more data, but easy scenes too). A variant trains with seed --seed + its seed offset (the held-out
logs are drawn with --seed alone, so every variant meets the same ones); one with an ego-mlp prior starts from the
ego variant it names, which must come earlier in --variants. Writes DIR/<variant>.pt, DIR/filters/*.json,
DIR/sweep.json (rows added as variants finish; each with its per-scene PDMS) and, at the end, paired 95% bootstrap
intervals of every mini-drivor variant against each ego variant and against itself with blank cameras.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from models.options import MD_RECIPE, PlannerRecipe

SPLIT = "navtrain"


@dataclass(frozen=True)
class Variant:
    planner: str
    epochs: int
    bev_weight: float = 0.5
    scenes: str = "challenging"  # training scenes: challenging | all (of the training logs)
    lr: float = 1e-3
    recipe: PlannerRecipe = PlannerRecipe()  # warm-up, gradient clip, head init and loss (models.options)
    seed_offset: int = 0  # training seed = --seed + this
    ego_prior: str | None = None  # mini-drivor: the ego variant (trained earlier in the sweep) frozen as its prior


VARIANTS = {
    "ego20": Variant("ego-mlp", 20),
    "md10": Variant("mini-drivor", 10),
    "md30": Variant("mini-drivor", 30),
    "md10-all": Variant("mini-drivor", 10, scenes="all"),
    "md10-nobev": Variant("mini-drivor", 10, bev_weight=0.0),
    "md30-nobev": Variant("mini-drivor", 30, bev_weight=0.0),
    "md30-bev2": Variant("mini-drivor", 30, bev_weight=2.0),
    "ego-all": Variant("ego-mlp", 20, scenes="all"),
    "ego30": Variant("ego-mlp", 30),  # the benchmark's ego-mlp recipe
    "md10-s1": Variant("mini-drivor", 10, seed_offset=1),
    "md10-ego30": Variant("mini-drivor", 10, ego_prior="ego30"),
    "md30-ego30": Variant("mini-drivor", 30, ego_prior="ego30"),
    # start-up variants of md30-ego30 (README, "mini-drivor's start"): a 5% warm-up and gradient clipping at 1;
    # those and a head starting at std 0.002; those and the squared-error loss
    "md30-ego30-stab": Variant("mini-drivor", 30, ego_prior="ego30", recipe=PlannerRecipe(warmup=0.05, grad_clip=1.0)),
    "md30-ego30-init": Variant("mini-drivor", 30, ego_prior="ego30",
                               recipe=PlannerRecipe(warmup=0.05, grad_clip=1.0, head_init_std=0.002)),
    "md30-ego30-l2": Variant("mini-drivor", 30, ego_prior="ego30", recipe=MD_RECIPE),  # the benchmark's
}


def _train_filter(base: dict, held: set[str], scenes: str, path: Path) -> Path:
    """A filter file keeping the training logs' scenes (challenging ones, or all) and none of the held-out logs."""
    from scenes.scene_filters import filter_by_logs, write_scene_filter

    return write_scene_filter(path, filter_by_logs(base, held, False, {"name": f"recipe-{scenes}"},
                                                   "recipe sweep: not a training scene",
                                                   only_base_kept=scenes != "all"))


def _pdms(data: Path, tokens, traj: np.ndarray, logs: dict) -> np.ndarray:
    """PDMS v1.1 of each scene's one trajectory; `logs`: token -> log name."""
    from dataset.scores import score_with_scorer
    from scenes.metric_cache import cache_path, load_metric_cache

    return np.array([score_with_scorer(load_metric_cache(cache_path(data, logs[t], t)), traj[i][None], "pdms-v1.1")[0][0]
                     for i, t in enumerate(tokens)])


def sweep(data: Path, out: Path, names: list[str], held_out: float, seed: int) -> list[dict]:
    from models.planners import plan_split, train_planner
    from parallel.threads import AUTO
    from scenes.scene_filters import filter_path, read_scene_filter

    for i, name in enumerate(names):
        prior = VARIANTS[name].ego_prior
        if prior is not None and prior not in names[:i]:
            raise ValueError(f"variant {name} starts from {prior}: list {prior} before it in --variants")
    base = read_scene_filter(filter_path(data, SPLIT, "challenging"))
    logs = sorted({s["log"] for s in base["scenes"].values()})
    rng = np.random.default_rng(seed)
    held = set(rng.choice(logs, size=max(1, int(round(held_out * len(logs)))), replace=False).tolist())
    test = tuple(t for t in base["tokens"] if base["scenes"][t]["log"] in held)
    logs_of = {t: s["log"] for t, s in base["scenes"].items()}
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in names:
        v = VARIANTS[name]
        prior = None if v.ego_prior is None else out / f"{v.ego_prior}.pt"
        f = _train_filter(base, held, v.scenes, out / "filters" / f"{v.scenes}.json")
        t0 = time.time()
        ckpt = out / f"{name}.pt"
        metrics = train_planner(data=data, split=SPLIT, planner=v.planner, config="tiny", out=ckpt,
                                run_dir=out / f"{name}.run", loop=v.recipe.loop(epochs=v.epochs, lr=v.lr,
                                                                                 seed=seed + v.seed_offset),
                                bev_weight=v.bev_weight, head_init_std=v.recipe.head_init_std, ego_prior=prior,
                                init_encoder=None, allow_partial=False, val_fraction=0.0, frame_interval=1,
                                scene_filter=str(f), resume=False, stop_after=None, device="cpu", threads=AUTO,
                                progress=False)
        row = {"variant": name, **asdict(v), "train_scenes": len(read_scene_filter(f)["tokens"]),
               "held_out_logs": len(held), "held_out_scenes": len(test), "train_s": time.time() - t0,
               "final_train_l1": metrics[-1]["train_l1"]}
        for blank in (False, True) if v.planner == "mini-drivor" else (False,):
            tok, traj = plan_split(ckpt, data, SPLIT, batch_size=16, frame_interval=1, device="cpu",
                                   scene_tokens=test, blank_cameras=blank, progress=False)
            order = np.argsort(np.asarray(tok))  # scenes in token order, so that rows pair up
            per_scene = _pdms(data, [tok[i] for i in order], traj[order, 0], logs_of)
            key = "pdms_blank" if blank else "pdms"
            row[key], row[f"{key}_per_scene"] = float(100 * per_scene.mean()), per_scene.tolist()
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if not k.endswith("_per_scene")}))
        (out / "sweep.json").write_text(json.dumps(rows, indent=1))
    for line in paired_comparisons(rows):
        print(line)
    return rows


def paired_comparisons(rows: list[dict]) -> list[str]:
    """'md - ego' and 'md - md blank' lines: mean PDMS difference in points with its paired 95% interval."""
    from evaluation.bootstrap import paired_bootstrap

    egos = [r for r in rows if r["planner"] == "ego-mlp"]
    lines = []
    for r in (r for r in rows if r["planner"] == "mini-drivor"):
        pairs = [(e["variant"], e["pdms_per_scene"]) for e in egos] + [("itself, blank cameras",
                                                                         r["pdms_blank_per_scene"])]
        for other, base in pairs:
            lines.append(f"{r['variant']} - {other}: {paired_bootstrap(r['pdms_per_scene'], base).format()}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="a world's data root with navtrain and its filter")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {sorted(VARIANTS)}")
    ap.add_argument("--held-out", type=float, default=0.25, help="fraction of navtrain logs held out (default 0.25)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    names = a.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not 0 < a.held_out < 1:
        raise ValueError(f"unknown variants {unknown} (known {sorted(VARIANTS)}) or --held-out not in (0, 1)")
    sweep(a.data, a.out, names, a.held_out, a.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
