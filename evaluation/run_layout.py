"""A benchmark run's fixed parts: the planners and splits it compares, its scales, and its folder layout.

Shared by the benchmark stage that writes a run (stages/benchmark.py), the report and the scene browser that read
it, so none of them imports another for these names.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from evaluation.evaluate import EvalOptions
from models.options import MD_RECIPE, PlannerRecipe
from models.planners.config import PRIOR_KINDS
from models.planners.diffusion_config import DIFFUSION_KIND
from models.planners.diffusion_recipe import DIFFUSION_RECIPE, DiffusionRecipe

TRAINED_PLANNERS = ("ego-mlp", "mini-drivor")
BLIND_PLANNERS = {"mini-drivor-blank": "mini-drivor"}  # the camera planner fed blank cameras: does it see?
# multi-mode planners: trained on mini-drivor's frozen encoder, planned with every mode (`drivever plan --modes`,
# candidate 0 the top mode, which the tables score) and evaluated on their native modes (`drivever evaluate-modes`)
MODE_PLANNERS = (DIFFUSION_KIND,)
PLANNERS = ("constant-velocity", "ego-mlp", "mini-drivor", *MODE_PLANNERS, "pdm-closed", "human", *BLIND_PLANNERS)
# compared on the unfiltered navtest as well when a run uses a scene filter (how much harder the filtered split is)
UNFILTERED_PLANNERS = ("constant-velocity", "ego-mlp", "mini-drivor", *MODE_PLANNERS, "human")
TRAIN_SPLIT, TEST_SPLIT = "navtrain", "navtest"
SCENE_FILTERS = ("all", "challenging")  # every scene, or NAVSIM-style challenging scenes (scoring/challenging_rule.py)
BENCHMARK_WORKERS = 2  # default processes of the world, dataset and scoring stages
# how each trained planner trains besides its epochs (mini-drivor: the recipe chosen on held-out navtrain, MD_RECIPE)
PLANNER_RECIPES = (("ego-mlp", PlannerRecipe()), ("mini-drivor", MD_RECIPE))


@dataclass(frozen=True)
class Scale:
    """Everything a benchmark run depends on besides the code (stored in every stage's parameters)."""

    name: str
    train_logs: int  # navtrain logs (seed train_seed)
    test_logs: int  # navtest logs (seed test_seed): other seed, other log names, so disjoint from navtrain
    image_size: tuple[int, int]  # (W, H) [px] of the rendered cameras
    tiny_world: bool  # WorldConfig.tiny(): 15-16 frames per log (tests)
    n_candidates: int  # dataset: N_c retrieved and scored per scene
    n_half: int  # dataset: N_half sampled per side
    state_clusters: int  # dataset: k-means clusters per command
    planner_epochs: tuple[tuple[str, int], ...]  # (planner, epochs) of the trained base planners
    verifier_epochs: int  # DriveVer epochs (both targets)
    verifier_batch: int  # DriveVer scenes per step
    calib_samples: int  # INT8 calibration scenes (navtrain)
    calib_eval_samples: int  # held-out navtrain scenes the calibration checks INT8 against FP32 on
    evaluation: EvalOptions = EvalOptions()
    bootstrap: int = 2000  # resamples per interval
    figure_scenes: int = 3  # qualitative BEV figures
    train_seed: int = 0
    test_seed: int = 1
    seed: int = 0  # dataset, training, bootstrap
    min_train_scenes: int = 0  # the benchmark's floor (checked after the world stage; 0 = none)
    min_test_scenes: int = 0
    scene_filter: str = "all"  # SCENE_FILTERS: which scenes of both splits the run uses (the floors count them)
    # mini-drivor's ego-status path: "ego-mlp", the run's ego-mlp frozen inside it (held-out navtrain, README:
    # +3.15 PDMS over "mlp", a small MLP trained with the rest), or "mlp"
    md_prior: str = "ego-mlp"
    n_perturbed: int = 0  # dataset: perturbed copies of the human per scene among the candidates (0 = retrieval only)
    planner_recipes: tuple[tuple[str, PlannerRecipe], ...] = PLANNER_RECIPES  # (planner, recipe) of the trained ones
    n_anchors: int = 20  # mini-diffusion's modes: k-means anchors of navtrain's human trajectories (DiffusionDrive: 20)
    verifier_seeds: int = 1  # DriveVer (direction) trainings with seeds seed, seed + 1, ...: the claim's seed spread
    unfiltered_logs: int = 0  # the unfiltered-navtest comparison on the first N navtest logs (0: all of them)
    diffusion_recipe: DiffusionRecipe = DIFFUSION_RECIPE  # mini-diffusion's loop besides its epochs

    def __post_init__(self) -> None:
        if self.md_prior not in PRIOR_KINDS:
            raise ValueError(f"md_prior must be one of {PRIOR_KINDS}, got {self.md_prior!r}")
        if self.n_anchors < 2:
            raise ValueError(f"n_anchors must be >= 2 (mini-diffusion's modes), got {self.n_anchors}")
        if self.verifier_seeds < 1 or self.unfiltered_logs < 0:
            raise ValueError(f"need verifier_seeds >= 1 and unfiltered_logs >= 0, got {self.verifier_seeds}, "
                             f"{self.unfiltered_logs}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["image_size"] = list(self.image_size)
        d["planner_epochs"] = dict(self.planner_epochs)
        d["planner_recipes"] = {name: asdict(r) for name, r in self.planner_recipes}
        d["diffusion_recipe"] = asdict(self.diffusion_recipe)
        return d


SCALES = {
    # end to end in a few minutes: the test (5 navtrain logs: with the weights of f53afd4 the first 4 keep every
    # scene, and the filtered test needs one that the challenging filter drops; 4 anchors: its navtrain has 11 scenes)
    "small": Scale("small", train_logs=5, test_logs=2, image_size=(64, 36), tiny_world=True, n_candidates=4,
                   n_half=2, state_clusters=1,
                   planner_epochs=(("ego-mlp", 1), ("mini-drivor", 1), (DIFFUSION_KIND, 2)), n_anchors=4,
                   verifier_epochs=1, verifier_batch=8, calib_samples=3, calib_eval_samples=2,
                   evaluation=EvalOptions(thresholds=(0.0, 0.5, 0.75, 0.9), alphas=(0.25, 0.5, 1.0), max_steps=2,
                                          best_of=4),
                   bootstrap=200, figure_scenes=1),
    # a fresh machine, 2 CPU cores, <= 15 minutes (10.3 min on an idle 2-core EPYC Zen 3, 6.0 min on a Xeon; README)
    "quickstart": Scale("quickstart", train_logs=32, test_logs=10, image_size=(320, 180), tiny_world=False,
                        n_candidates=32, n_half=4, state_clusters=4,
                        planner_epochs=(("ego-mlp", 20), ("mini-drivor", 30), (DIFFUSION_KIND, 100)),
                        verifier_epochs=12, verifier_batch=16, calib_samples=16, calib_eval_samples=16,
                        scene_filter="challenging"),
    # the benchmark: >= 2,000 navtrain and >= 500 navtest scenes after the challenging filter (about 15 scenes per
    # log; the quickstart's seed-0 navtrain keeps 33.5%, 5.1 per log, its seed-1 navtest 46.8%: sized for the lower
    # rate on both; 320x180 cameras, since the tiny encoder reads 196x112). Epochs: 12 DriveVer epochs over the
    # ~2,850 kept navtrain scenes pass as many scenes as the 15 of the earlier 2,167-scene full scale; mini-drivor
    # trains 30 epochs on the frozen ego-mlp with MD_RECIPE (models/options.py); on 98 held-out navtrain logs of an
    # earlier world 30 L1 epochs beat ego-mlp by +2.48 [+1.32, +3.71] where 10 tied it
    # (`python -m models.planners.recipe_sweep ... --variants ego30,md30-ego30`, README). mini-diffusion: its
    # recipe's 100 epochs, chosen at the quickstart size (not re-tuned here)
    # navtest: >= 6,000 kept scenes, so that the 95% half-width of a ΔPDMS with the per-scene SD of ~9.7 points
    # seen at 672 scenes (docs/results.md at 1cc2f06) is <= 0.25-0.3: its first 100 seed-1 logs kept 672 of 1,610
    # scenes (6.7 per log), so 920 logs; the unfiltered comparison stays on those first 100 logs. DriveVer's
    # direction model trains with 3 seeds (the claim's seed spread), the residual ablation with one.
    "full": Scale("full", train_logs=420, test_logs=920, image_size=(320, 180), tiny_world=False,
                  n_candidates=64, n_half=8, state_clusters=8,
                  planner_epochs=(("ego-mlp", 30), ("mini-drivor", 30), (DIFFUSION_KIND, 100)), verifier_epochs=12,
                  verifier_batch=32, calib_samples=32, calib_eval_samples=64, min_train_scenes=2000,
                  min_test_scenes=6000, scene_filter="challenging", verifier_seeds=3, unfiltered_logs=100,
                  evaluation=EvalOptions(latency_scenes=300)),  # latency timed on 300 scenes per planner
}


@dataclass
class Paths:
    root: Path

    def __post_init__(self):
        r = self.root
        self.data = r / "data"
        self.dataset = r / "dataset"
        self.planners = r / "planners"
        self.work = r / "work"
        self.verifiers = r / "verifiers"
        self.onnx = r / "onnx"
        self.plans = r / "plans"
        self.eval = r / "eval"
        self.anchors = r / "anchors"  # mini-diffusion's anchors of navtrain (anchors/navtrain.npz, .png)
        self.eval_modes = r / "eval_modes"  # the native-mode evaluation of each MODE_PLANNERS planner
        self.plans_all = r / "plans_all"  # a filtered run's plans and evaluation on every navtest scene
        self.eval_all = r / "eval_all"
        self.scene_filters = r / "scene_filters"  # filters a stage after the world writes (never inside data/)
        self.report = r / "report"

    def planner(self, name: str) -> Path:
        return self.planners / f"{name}.pt"

    def anchors_file(self) -> Path:
        """mini-diffusion's anchors (k-means of navtrain's human trajectories); their picture beside, .png."""
        return self.anchors / f"{TRAIN_SPLIT}.npz"

    def verifier(self, target: str, seed_index: int = 0) -> Path:
        """DriveVer's checkpoint of a target; the k-th extra training seed's beside it (direction-s1.pt, ...)."""
        return self.verifiers / (f"{target}.pt" if seed_index == 0 else f"{target}-s{seed_index}.pt")

    def verifier_onnx(self, target: str, seed_index: int = 0) -> Path:
        return self.onnx / (target if seed_index == 0 else f"{target}-s{seed_index}")

    def evaluation(self, seed_index: int = 0) -> Path:
        """The evaluation with DriveVer's k-th training seed (0: the product run, every variant)."""
        return self.eval if seed_index == 0 else self.root / f"eval-s{seed_index}"
