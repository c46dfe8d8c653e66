"""The small benchmark on NAVSIM-style challenging splits: every stage reads only the scenes the filter keeps."""
import json

import numpy as np
import pytest

from dataset.library import PrimitiveLibrary
from evaluation.run_layout import UNFILTERED_PLANNERS
from scenes.scene_filters import read_scene_filter


@pytest.fixture(scope="module")
def filtered_run(tmp_path_factory):
    from drivever.cli import main

    root = tmp_path_factory.mktemp("bench_filtered")
    rc = main(["benchmark", "--out", str(root / "run"), "--scale", "small", "--scene-filter", "challenging",
               "--workers", "2", "--seeds", "2", "--results", str(root / "out" / "results.md"), "--no-browser"])
    assert rc == 0
    return root


def _filter(run, split):
    return read_scene_filter(run / "data" / "scene_filters" / split / "challenging.json")


def test_the_world_filters_follow_the_rule(filtered_run):
    flags = []
    for split in ("navtrain", "navtest"):
        f = _filter(filtered_run / "run", split)
        assert f["rule"]["name"] == "challenging"
        cv_max, human_min = f["rule"]["cv_max"], f["rule"]["human_min"]
        for token, s in f["scenes"].items():
            solved = s["cv_pdms"] is not None and s["cv_pdms"] >= cv_max
            good = s["human_pdms"] is not None and s["human_pdms"] >= human_min
            assert s["kept"] == (not solved and good), token
        assert set(f["tokens"]) == {t for t, s in f["scenes"].items() if s["kept"]}
        assert f["tokens"], split
        flags += [s["kept"] for s in f["scenes"].values()]
    assert not all(flags)  # the small world has scenes the filter drops


def test_every_stage_reads_only_the_kept_scenes(filtered_run):
    run = filtered_run / "run"
    kept = {split: set(_filter(run, split)["tokens"]) for split in ("navtrain", "navtest")}
    report = json.loads((run / "report" / "report.json").read_text())
    assert report["scene_filter"] == "challenging" and report["scale"]["scene_filter"] == "challenging"
    assert report["scenes"] == {split: len(t) for split, t in kept.items()}
    # the verification dataset labels kept navtrain scenes only, from a library of every navtrain scene
    labelled = set()
    for shard in (run / "dataset" / "shards").glob("*.npz"):
        meta = json.loads(str(np.load(shard, allow_pickle=True)["meta_json"]))
        labelled |= {s["token"] for s in meta["skipped"] + meta["failures"]}
        labelled |= set(np.load(shard, allow_pickle=True)["tokens"].tolist())
    assert labelled and labelled <= kept["navtrain"]
    library = PrimitiveLibrary.load(run / "dataset" / "library.npz")
    assert set(library.tokens.tolist()) == set(_filter(run, "navtrain")["scenes"])
    # every planner is planned and evaluated on exactly the kept navtest scenes
    for planner in ("constant-velocity", "ego-mlp", "mini-drivor", "mini-drivor-blank", "pdm-closed", "human"):
        for folder in ("plans", "eval"):
            tokens = np.load(run / folder / f"{planner}.npz", allow_pickle=True)["tokens"].tolist()
            assert set(tokens) == kept["navtest"] and len(tokens) == len(kept["navtest"]), (folder, planner)
        assert report["planners"][planner]["scenes"] == len(kept["navtest"])
    # ... and, for comparison, on every navtest scene
    every = set(_filter(run, "navtest")["scenes"])
    for planner in UNFILTERED_PLANNERS:
        tokens = np.load(run / "eval_all" / f"{planner}.npz", allow_pickle=True)["tokens"].tolist()
        assert set(tokens) == every and len(tokens) == len(every), planner
        assert 0 < report["unfiltered"][planner]["scenes"] <= len(every)
    assert [s["name"] for s in report["stages"]][-2:] == ["plan-all", "evaluate-all"]
    # with 2 workers the two verifiers train side by side, one thread each, and the total counts them once
    trained = [s for s in report["stages"] if s["name"] in ("train-direction", "train-residual")]
    assert [s["group"] for s in trained] == ["verifiers"] * 2 and trained[0]["group_seconds"] == trained[1]["group_seconds"]
    for target in ("direction", "residual"):
        (cmd,) = json.loads((run / "stages" / f"train-{target}.json").read_text())["commands"]
        assert cmd[cmd.index("--threads") + 1] == "1"
    assert "side by side in verifiers" in (filtered_run / "out" / "results.md").read_text()
    doc = (filtered_run / "out" / "results.md").read_text()
    assert "## Table 1 on the unfiltered navtest (every scene)" in doc
    n_test = len(_filter(run, "navtest")["scenes"])
    share = f"{100 * len(kept['navtest']) / n_test:.1f}%"
    assert f"| navtest | **all** | {n_test} | {len(kept['navtest'])} | {share} | 100.0% |" in doc
    assert f"{len(kept['navtest'])} kept by the challenging scene filter" in doc
    assert '| scene_filter | `"challenging"` |' in doc
    per_scenario = doc[doc.index("## PDMS per scenario"):].split("\n## ")[0]
    assert f"| **all** | {report['planners']['ego-mlp']['scenes']} |" in per_scenario


def test_the_unfiltered_comparison_scores_what_the_product_path_scores(filtered_run):
    """eval_all refines from scene tokens encoded once per scene; on the kept scenes its + DriveVer trajectories are the
    product path's (images in) of the filtered evaluation, for the planner whose plans do not depend on batching."""
    from evaluation.evaluate import load_planner_eval

    run = filtered_run / "run"
    assert not (run / "plans_all" / "pdm-closed.npz").exists()  # not in the comparison, so not planned
    full = load_planner_eval(run / "eval" / "constant-velocity.npz")
    part = load_planner_eval(run / "eval_all" / "constant-velocity.npz")
    assert part["names"] == [n for n in ("original", "drivever-fp32", "drivever-int8") if n in full["names"]]
    assert "drivever-int8" in part["names"]
    row = {t: i for i, t in enumerate(part["tokens"])}
    idx = [row[t] for t in full["tokens"]]
    for v in part["names"]:
        a = full["trajectories"][:, full["names"].index(v)]
        b = part["trajectories"][idx, part["names"].index(v)]
        np.testing.assert_allclose(b, a, atol=1e-5, err_msg=v)  # same graphs and inputs; ORT thread sums may differ
    for k in ("gated_fp32", "gated_int8"):
        np.testing.assert_array_equal(part[k][idx], full[k])


def test_seeds_through_the_pipeline(filtered_run):
    """`--seeds 2`: a second direction model (seed + 1) is trained, exported and evaluated on the same plans; Table 1's
    FP32 row is the seed mean with the interval over scenes and seeds of evaluation.bootstrap."""
    from evaluation.bootstrap import seed_pooled_bootstrap
    from evaluation.evaluate import load_planner_eval

    run = filtered_run / "run"
    for name in ("train-direction-s1", "export-direction-s1", "evaluate-s1"):
        assert (run / "stages" / f"{name}.json").is_file(), name
    (cmd,) = json.loads((run / "stages" / "train-direction-s1.json").read_text())["commands"]
    assert cmd[cmd.index("--seed") + 1] == "1" and "verifiers/direction-s1.pt" in cmd
    report = json.loads((run / "report" / "report.json").read_text())
    scale = report["scale"]
    for planner, numbers in report["seeds"].items():
        assert numbers["seeds"] == [0, 1]
        deltas = []
        for folder in ("eval", "eval-s1"):
            ev = load_planner_eval(run / folder / f"{planner}.npz")
            s = ev["scores"]["pdms/score"]
            deltas.append(100 * (s[:, ev["names"].index("drivever-fp32")] - s[:, ev["names"].index("original")]))
        iv = seed_pooled_bootstrap(np.stack(deltas), scale["bootstrap"], scale["seed"])
        assert numbers["pdms"] == iv.to_dict()
    doc = (filtered_run / "out" / "results.md").read_text()
    assert "+ DriveVer (FP32, mean of 2 seeds)" in doc and "+ DriveVer (INT8) (first seed)" in doc
    for heading in ("DriveVer's 2 training seeds (Table 1, per seed)", "The stated ablations over the seeds", "Power",
                    "The claim (computed)"):
        assert f"## {heading}" in doc
    findings = doc.split("## Findings (computed)", 1)[1].split("\n## ", 1)[0]
    assert "DriveVer's first training seed only" in findings and "the mean of its 2 seeds" in findings
