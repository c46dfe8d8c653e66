"""The recipe sweep's bookkeeping: variants that start from another must come after it, and the paired
comparisons are the mean per-scene difference with its bootstrap interval."""
from __future__ import annotations

import pytest

from models.planners.recipe_sweep import VARIANTS, paired_comparisons, sweep


def test_a_variant_with_an_ego_prior_needs_its_ego_variant_first(tmp_path):
    assert VARIANTS["md10-ego30"].ego_prior == "ego30" and VARIANTS["ego30"].planner == "ego-mlp"
    with pytest.raises(ValueError, match="list ego30 before it"):
        sweep(tmp_path, tmp_path, ["md10-ego30", "ego30"], 0.25, 0)


def test_paired_comparisons_against_each_ego_variant_and_blank_cameras():
    rows = [{"variant": "ego30", "planner": "ego-mlp", "pdms_per_scene": [0.5, 0.5, 1.0]},
            {"variant": "md10", "planner": "mini-drivor", "pdms_per_scene": [1.0, 1.0, 1.0],
             "pdms_blank_per_scene": [0.8, 0.8, 0.8]}]
    lines = paired_comparisons(rows)
    assert lines[1] == "md10 - itself, blank cameras: +20.00 [+20.00, +20.00]"  # a constant difference
    name, interval = lines[0].split(": ")
    mean, low, high = (float(x) for x in interval.replace("[", "").replace("]", "").replace(",", "").split())
    assert name == "md10 - ego30" and mean == pytest.approx(100 / 3, abs=0.005) and 0 <= low <= mean <= high <= 50
