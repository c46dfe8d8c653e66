"""The recipe sweep's bookkeeping: variants that start from another must come after it, and the paired
comparisons are the mean per-scene difference with its bootstrap interval."""
from __future__ import annotations

import pytest

from evaluation.recipe_sweep import VARIANTS, paired_comparisons, sweep


def test_a_variant_with_an_ego_prior_needs_its_ego_variant_first(tmp_path):
    assert VARIANTS["md10-ego30"].ego_prior == "ego30" and VARIANTS["ego30"].planner == "ego-mlp"
    with pytest.raises(ValueError, match="list ego30 before it"):
        sweep(tmp_path, tmp_path, ["md10-ego30", "ego30"], 0.25, 0)


def test_variants_default_to_the_planner_loop_and_config_and_md30_ego30_l2_is_the_benchmarks():
    from evaluation.run_layout import SCALES
    from models.options import PlannerRecipe, PlannerTrainOptions
    from models.planners.config import PlannerConfig

    d, v = PlannerTrainOptions(), VARIANTS["md30-ego30"]
    r = v.recipe
    assert (r.warmup, r.grad_clip, r.loss, v.lr) == (d.warmup, d.grad_clip, d.loss, d.lr)
    assert r.head_init_std == PlannerConfig.head_init_std and r == PlannerRecipe()
    assert (VARIANTS["md30-ego30-l2"].recipe.loss, VARIANTS["md30-ego30-init"].recipe.head_init_std) == ("l2", 0.002)
    # the variant the README reports as the benchmark's recipe trains exactly as the full scale's mini-drivor
    assert VARIANTS["md30-ego30-l2"].recipe == dict(SCALES["full"].planner_recipes)["mini-drivor"]
    assert VARIANTS["md30-ego30-l2"].epochs == dict(SCALES["full"].planner_epochs)["mini-drivor"]


@pytest.mark.parametrize("bad, match", [({"warmup": 1.0}, "warmup must be a fraction"),
                                        ({"grad_clip": -1.0}, "grad_clip must be a gradient norm"),
                                        ({"head_init_std": -0.1}, "head_init_std must be >= 0"),
                                        ({"loss": "huber"}, "loss 'huber' is not one of")])
def test_a_bad_recipe_is_refused_naming_the_value(bad, match):
    from models.options import PlannerRecipe

    with pytest.raises(ValueError, match=match):
        PlannerRecipe(**bad)


def test_paired_comparisons_against_each_ego_variant_and_blank_cameras():
    rows = [{"variant": "ego30", "planner": "ego-mlp", "pdms_per_scene": [0.5, 0.5, 1.0]},
            {"variant": "md10", "planner": "mini-drivor", "pdms_per_scene": [1.0, 1.0, 1.0],
             "pdms_blank_per_scene": [0.8, 0.8, 0.8]}]
    lines = paired_comparisons(rows)
    assert lines[1] == "md10 - itself, blank cameras: +20.00 [+20.00, +20.00]"  # a constant difference
    name, interval = lines[0].split(": ")
    mean, low, high = (float(x) for x in interval.replace("[", "").replace("]", "").replace(",", "").split())
    assert name == "md10 - ego30" and mean == pytest.approx(100 / 3, abs=0.005) and 0 <= low <= mean <= high <= 50


def test_the_training_filter_keeps_the_other_logs_challenging_or_all_scenes(tmp_path, log_filter):
    from evaluation.recipe_sweep import _train_filter
    from scenes.scene_filters import read_scene_filter

    challenging = read_scene_filter(_train_filter(log_filter, {"logB", "logC"}, "challenging", tmp_path / "c.json"))
    assert challenging["tokens"] == ["a1"]  # a2 was not challenging; logB and logC are held out
    assert challenging["scenes"]["b1"]["reason"] == "recipe sweep: not a training scene"
    assert challenging["scenes"]["a2"]["reason"] == "constant velocity solves it"
    every = read_scene_filter(_train_filter(log_filter, {"logB", "logC"}, "all", tmp_path / "a.json"))
    assert every["tokens"] == ["a1", "a2"] and every["scenes"]["a2"]["reason"] == "kept"
    assert every["rule"]["name"] == "recipe-all" and every["rule"]["held_out_logs"] == ["logB", "logC"]
    assert every["rule"]["base"] == {"name": "challenging", "cv_max": 0.8}
