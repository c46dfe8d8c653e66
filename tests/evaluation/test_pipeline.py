"""The benchmark's stage bookkeeping, and the whole pipeline at the smallest scale, end to end."""
import json
import os
from pathlib import Path

import pytest

from evaluation.run_layout import SCALES
from evaluation.stage_cache import Output, Run, tree_sha256
from parallel import Parallel
from stages.benchmark import BenchmarkOptions, run as run_benchmark


def test_stage_skip_rerun_and_resume(tmp_path):
    run = Run(tmp_path / "run", log=lambda m: None)
    src = tmp_path / "in.txt"
    src.write_text("a")
    out = tmp_path / "run" / "out"
    calls = []

    def make(text="x", fail=False):
        def fn():
            calls.append(text)
            out.mkdir(exist_ok=True)
            (out / "part.txt").write_text(text)
            if fail:
                raise RuntimeError("interrupted")
            (out / "done.txt").write_text(text)
            return {"wrote": text}
        return fn

    r = run.stage("s", {"k": 1}, [Output(src)], [Output(out)], make())
    assert not r.skipped and r.info == {"wrote": "x"} and calls == ["x"]
    m = json.loads((tmp_path / "run" / "stages" / "s.json").read_text())
    assert m["params"] == {"k": 1} and m["inputs"][str(src)] == tree_sha256(src)
    assert run.stage("s", {"k": 1}, [Output(src)], [Output(out)], make()).skipped and calls == ["x"]
    # a changed parameter, input or output makes it run again
    run.stage("s", {"k": 2}, [Output(src)], [Output(out)], make("y"))
    src.write_text("b")
    run.stage("s", {"k": 2}, [Output(src)], [Output(out)], make("z"))
    (out / "done.txt").write_text("tampered")
    run.stage("s", {"k": 2}, [Output(src)], [Output(out)], make("w"))
    assert calls == ["x", "y", "z", "w"]
    # an interrupted attempt leaves no manifest; the same attempt again keeps its partial outputs (resume) ...
    with pytest.raises(RuntimeError):
        run.stage("s", {"k": 3}, [Output(src)], [Output(out)], make("v", fail=True))
    assert not (tmp_path / "run" / "stages" / "s.json").exists() and not (out / "done.txt").exists()
    seen = []
    run.stage("s", {"k": 3}, [Output(src)], [Output(out)], lambda: seen.append((out / "part.txt").read_text()))
    assert seen == ["v"]
    # ... a different one starts clean
    with pytest.raises(RuntimeError):
        run.stage("s", {"k": 4}, [Output(src)], [Output(out)], make("u", fail=True))
    run.stage("s", {"k": 5}, [Output(src)], [Output(out)], lambda: seen.append(sorted(p.name for p in out.iterdir())))
    assert seen[-1] == []
    with pytest.raises(FileNotFoundError, match="do not exist"):
        run.stage("t", {}, [Output(tmp_path / "missing")], [Output(out)], lambda: None)


def _write_pid(path: Path, text: str) -> dict:
    """A stage's work for the side-by-side test (module level: it runs in a spawned process)."""
    import os

    path.write_text(text)
    return {"pid": os.getpid()}


def test_stages_side_by_side_run_in_their_own_processes_and_count_once(tmp_path):
    from functools import partial

    from evaluation.results_writer import total_seconds
    from evaluation.stage_cache import StageSpec, side_by_side

    run = Run(tmp_path / "run", log=lambda m: None)
    src = tmp_path / "in.txt"
    src.write_text("a")

    def specs(text):
        return [StageSpec(name, {"k": 1}, [Output(src)], [Output(tmp_path / f"{name}.txt")],
                          partial(_write_pid, tmp_path / f"{name}.txt", text)) for name in ("a", "b")]

    recs = run.stage_group("pair", specs("x"), lambda pending: side_by_side(pending, workers=2))
    assert [r.name for r in recs] == ["a", "b"] and not any(r.skipped for r in recs)
    pids = {r.info["pid"] for r in recs}
    assert len(pids) == 2 and os.getpid() not in pids  # one spawned worker each
    assert {r.group for r in recs} == {"pair"} and recs[0].group_seconds == recs[1].group_seconds > 0
    assert all(r.seconds <= r.group_seconds for r in recs)
    m = json.loads((tmp_path / "run" / "stages" / "b.json").read_text())
    assert m["group"] == "pair" and m["group_seconds"] == recs[0].group_seconds
    # the total counts the pair's wall time once, beside a stage that ran alone
    alone = run.stage("c", {}, [Output(src)], [Output(tmp_path / "c.txt")],
                      lambda: (tmp_path / "c.txt").write_text("c") and None)
    assert alone.group is None
    assert total_seconds(recs + [alone]) == pytest.approx(recs[0].group_seconds + alone.seconds)
    # unchanged: both skipped; one output changed: only that one runs again
    again = run.stage_group("pair", specs("x"), lambda pending: side_by_side(pending, workers=2))
    assert all(r.skipped for r in again) and again[1].group_seconds == recs[1].group_seconds
    (tmp_path / "b.txt").write_text("tampered")
    ran = []
    third = run.stage_group("pair", specs("y"), lambda pending: ran.extend(p.name for p in pending) or
                            side_by_side(pending, workers=2))
    assert ran == ["b"] and third[0].skipped and not third[1].skipped and (tmp_path / "b.txt").read_text() == "y"


def test_tree_checksum_excludes(tmp_path):
    d = tmp_path / "d"
    (d / "token_cache").mkdir(parents=True)
    (d / "a.npz").write_bytes(b"1")
    h = tree_sha256(d, exclude=("token_cache",))
    (d / "token_cache" / "x").write_bytes(b"2")
    assert tree_sha256(d, exclude=("token_cache",)) == h != tree_sha256(d)
    assert tree_sha256(tmp_path / "nothing") is None


def test_scales():
    full = SCALES["full"]
    assert full.min_train_scenes >= 2000 and full.min_test_scenes >= 500
    assert SCALES["small"].tiny_world and not SCALES["quickstart"].tiny_world


@pytest.fixture(scope="module")
def small_run(small_benchmark):
    return small_benchmark  # tests/conftest.py: one small benchmark run per session


def test_small_benchmark_end_to_end(small_run):
    text = (small_run / "out" / "results.md").read_text()
    for heading in ("Wall time per stage", "Table 1: PDMS", "Table 2: EPDMS", "Ablation: the confidence gate",
                    "Ablation: direction (cosine) vs. residual (L1) target", "Ablation: threshold and step sweeps",
                    "Ablation: without images", "Test-time scaling", "Latency", "Qualitative examples"):
        assert f"## {heading}" in text
    for planner in ("constant velocity", "ego-mlp", "mini-drivor", "mini-diffusion", "PDM-Closed", "human"):
        assert planner in text
    assert "drivever benchmark --out" in text and "--scale small" in text
    assert "## The stages' commands" in text
    figs = small_run / "out" / "results_figures"
    assert (figs / "gain_vs_threshold.png").stat().st_size > 1000
    assert (figs / "qualitative_0.png").stat().st_size > 1000
    report = json.loads((small_run / "run" / "report" / "report.json").read_text())
    ev = report["planners"]["human"]["pdms"]
    assert set(report["planners"]) == {"constant-velocity", "ego-mlp", "mini-drivor", "mini-diffusion", "pdm-closed",
                                       "human", "mini-drivor-blank"}
    assert report["scene_filter"] == "all" and report["scenes"]["navtest"] > 0
    doc = (small_run / "out" / "results.md").read_text()
    assert "## Planners compared: does the planner see?" in doc and "mini-drivor, blank cameras" in doc
    assert "images - blank: ΔPDMS" in doc
    assert 0 <= ev["original"] <= 1 and "drivever-fp32" in ev and "no-confidence" in ev and "iter-2" in ev
    stages = [s["name"] for s in report["stages"]]
    assert stages[:3] == ["world", "anchors", "dataset"] and "calibrate" in stages
    assert stages[-2:] == ["evaluate", "evaluate-modes"]
    assert all(s["group"] is None for s in report["stages"])  # one worker: the verifiers train one after another


def test_small_benchmark_resumes_without_work(small_run):
    out = run_benchmark(BenchmarkOptions(out=small_run / "run", scale="small", parallel=Parallel(workers=1),
                                         results=small_run / "again.md", browser=False), log=lambda m: None)
    assert all(r.skipped for r in out["records"])
    assert "Table 1" in (small_run / "again.md").read_text()
    # the test split's logs are not the training split's
    data = small_run / "run" / "data" / "navsim_logs"
    train = {p.stem for p in (data / "navtrain").glob("*.pkl")}
    test = {p.stem for p in (data / "navtest").glob("*.pkl")}
    assert train and test and not train & test


def test_quickstart_arguments():
    from drivever.cli import build_parser

    q = build_parser().parse_args(["quickstart"])
    qo = q.func.parse(q)
    assert qo.out.name == "drivever-quickstart" and qo.parallel.workers == 2 and qo.results is None
    assert qo.scale == "quickstart" and qo.browser
    b = build_parser().parse_args(["benchmark", "--out", "R", "--no-browser"])
    bo = b.func.parse(b)
    assert bo.scale == "full" and bo.results is None and not bo.browser  # the run folder's report/results.md
    with pytest.raises(SystemExit):
        build_parser().parse_args(["benchmark", "--out", "R", "--scale", "huge"])
    with pytest.raises(ValueError, match="huge"):
        BenchmarkOptions(out=Path("R"), scale="huge")



def test_mini_drivor_starts_from_the_runs_ego_mlp(small_run):
    """Scale.md_prior "ego-mlp" (the default): the mini-drivor stage takes the run's ego-mlp as an input and
    --ego-prior, and the planner it writes carries that ego-mlp's network unchanged."""
    from dataclasses import replace

    import torch

    from models.planners import load_planner

    run = small_run / "run"
    stage = json.loads((run / "stages" / "planner-mini-drivor.json").read_text())
    ego_path = str(run / "planners" / "ego-mlp.pt")
    (cmd,) = stage["commands"]
    assert cmd[cmd.index("--ego-prior") + 1] == "planners/ego-mlp.pt"  # relative to the run folder
    assert len(stage["inputs"]) == 2
    ego, md = load_planner(ego_path), load_planner(run / "planners" / "mini-drivor.pt")
    assert md.config.prior == "ego-mlp"
    for k, v in ego.model.net.state_dict().items():
        assert torch.equal(md.model.prior.state_dict()[k], v), k
    with pytest.raises(ValueError, match="md_prior must be one of"):
        replace(SCALES["small"], md_prior="big")


def test_each_planner_trains_with_its_scales_recipe(small_run):
    """Scale.planner_recipes reach the training loop: mini-drivor's checkpoint records the squared-error loss, the
    warm-up, the clip and its head's init, ego-mlp's the plain L1 loop; the stages record the recipe (so changing it
    retrains) and the equivalent train-planner flags."""
    from models.planners import load_planner
    from models.options import MD_RECIPE, PlannerRecipe

    run = small_run / "run"
    recipes = dict(SCALES["small"].planner_recipes)
    assert recipes["mini-drivor"] == MD_RECIPE and recipes["ego-mlp"] == PlannerRecipe()
    for name in ("ego-mlp", "mini-drivor"):
        r = recipes[name]
        ck = load_planner(run / "planners" / f"{name}.pt")
        loop = ck.extra["options"]
        assert (loop["loss"], loop["warmup"], loop["grad_clip"]) == (r.loss, r.warmup, r.grad_clip), name
        stage = json.loads((run / "stages" / f"planner-{name}.json").read_text())
        (cmd,) = stage["commands"]
        assert stage["params"]["commands"] == [[a for a in cmd if a != "--quiet"]]  # the results-changing flags
        for flag, value in (("--loss", r.loss), ("--warmup", r.warmup), ("--grad-clip", r.grad_clip),
                            ("--head-init-std", r.head_init_std)):
            default = {"--loss": "l1", "--warmup": 0.0, "--grad-clip": 0.0, "--head-init-std": 0.0}[flag]
            if value == default:
                assert flag not in cmd  # a default is not repeated
            else:
                assert type(value)(cmd[cmd.index(flag) + 1]) == value
    assert load_planner(run / "planners" / "mini-drivor.pt").config.head_init_std == MD_RECIPE.head_init_std
    assert MD_RECIPE.loss == "l2" and MD_RECIPE.warmup > 0  # the recipe chosen on held-out navtrain (README)
    with pytest.raises(ValueError, match="loss 'huber' is not one of"):
        PlannerRecipe(loss="huber")


def test_mini_diffusion_is_trained_planned_with_its_modes_and_evaluated_on_them(small_run):
    """mini-diffusion in the small run: anchors of navtrain, trained on mini-drivor's frozen encoder from the
    dataset's token cache, a row of every table (its top mode), its modes with their scores in the plans folder,
    and the native-mode tables in the report."""
    import numpy as np

    from evaluation.native_modes import STRATEGIES, load_native_modes
    from models.planners.anchors import read_anchors
    from models.planners.checkpoint import encoder_checksum, load_encoder
    from models.planners.diffusion_checkpoint import load_diffusion
    from scenes.plans import read_plans

    run, scale = small_run / "run", SCALES["small"]
    k = scale.n_anchors
    anchors = read_anchors(run / "anchors" / "navtrain.npz")
    assert anchors.k == k and (run / "anchors" / "navtrain.png").stat().st_size > 1000
    ck = load_diffusion(run / "planners" / "mini-diffusion.pt")
    np.testing.assert_array_equal(ck.model.anchors.numpy(), anchors.anchors)
    assert ck.extra["encoder_checksum"] == load_encoder(run / "planners" / "mini-drivor.pt")[1]
    assert encoder_checksum(ck.model.encoder) == ck.extra["encoder_checksum"]
    r = scale.diffusion_recipe
    assert ck.extra["options"] == {"epochs": dict(scale.planner_epochs)["mini-diffusion"], "batch_size": r.batch_size,
                                   "lr": r.lr, "weight_decay": r.weight_decay, "seed": scale.seed,
                                   "warmup": r.warmup, "grad_clip": r.grad_clip}
    (cmd,) = json.loads((run / "stages" / "planner-mini-diffusion.json").read_text())["commands"]
    for flag, value in (("--encoder", "planners/mini-drivor.pt"), ("--anchors", "anchors/navtrain.npz"),
                        ("--token-cache", "dataset")):
        assert cmd[cmd.index(flag) + 1] == value
    plans = read_plans(run / "plans" / "mini-diffusion.npz")
    assert plans.trajectories.shape[1] == k and plans.scores.shape == plans.trajectories.shape[:2]
    assert np.all(np.diff(plans.scores, axis=1) <= 0)  # candidate 0 is the top mode, the one the tables score
    ev = np.load(run / "eval" / "mini-diffusion.npz")
    names = list(ev["names"])
    np.testing.assert_array_equal(ev["trajectories"][:, names.index("original")], plans.trajectories[:, 0])
    nm = load_native_modes(run / "eval_modes" / "mini-diffusion.npz")
    assert nm["tokens"] == [str(t) for t in plans.tokens] and nm["meta"]["modes"] == k
    np.testing.assert_array_equal(nm["trajectories"][:, :k], plans.trajectories)
    # the classifier's pick is the top mode, scored as the main evaluation scores it; refining it is Table 1's row
    col = {n: i for i, n in enumerate(nm["names"])}
    for metric in ("pdms", "epdms"):
        main = ev[f"scores__{metric}__score"]
        np.testing.assert_allclose(nm["scores"][f"{metric}/score"][:, col["classifier"]],
                                   main[:, names.index("original")], rtol=0, atol=1e-12)
        np.testing.assert_allclose(nm["scores"][f"{metric}/score"][:, col["classifier-refine"]],
                                   main[:, names.index("drivever-fp32")], rtol=0, atol=1e-12)
    doc = (small_run / "out" / "results.md").read_text()
    assert "## Test-time scaling on mini-diffusion's native modes" in doc and "## mini-diffusion's modes" in doc
    assert f"oracle of the {k} modes (upper bound, not a method)" in doc
    assert "(results_figures/anchors.png)" in doc
    assert (small_run / "out" / "results_figures" / "anchors.png").read_bytes() == \
        (run / "anchors" / "navtrain.png").read_bytes()
    numbers = json.loads((run / "report" / "report.json").read_text())["native_modes"]["mini-diffusion"]
    assert set(numbers["pdms"]) == {*STRATEGIES, "mean-mode"} and numbers["modes"] == k
    assert numbers["pdms"]["oracle"]["mean"] >= numbers["pdms"]["classifier"]["mean"]
    assert numbers["versus"]["planner"] == "mini-drivor" and numbers["versus"]["pdms"]["n"] == numbers["scenes"]
