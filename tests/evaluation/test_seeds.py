"""Seed-pooled tables on hand-made evaluations: the pooled Δ, each seed's Δ, the power statement, the claim."""
import numpy as np
import pytest

from evaluation.seeds import SeedRuns, ablation_seed_table, claim_section, power_rows, seed_table
from evaluation.tables import PlannerEval

NAMES = ["original", "drivever-fp32", "no-confidence", "no-images"]


def _eval(original, refined, tokens=None) -> PlannerEval:
    s = len(original)
    pdms = np.stack([original, refined, refined, original], axis=1).astype(float)
    ev = {"names": NAMES, "tokens": np.array(tokens or [f"t{i}" for i in range(s)]),
          "scores": {"pdms/score": pdms, "epdms/score": pdms}, "gated_fp32": np.zeros(s, bool)}
    return PlannerEval("p", ev, n_boot=500, seed=0)


def test_pooled_delta_is_the_mean_over_seeds_and_scenes():
    base = np.full(50, 0.6)
    runs = SeedRuns("ego-mlp", (0, 1, 2), tuple(_eval(base, base + d) for d in (0.01, 0.02, 0.03)))
    iv = runs.pooled("drivever-fp32")
    assert iv.mean == pytest.approx(2.0) and iv.n == 50  # points: (1 + 2 + 3) / 3
    assert [p.mean for p in runs.per_seed("drivever-fp32")] == pytest.approx([1.0, 2.0, 3.0])
    assert iv.low < 2.0 < iv.high  # the seeds disagree: the interval is not zero-width although each seed's is
    assert all(p.low == p.high for p in runs.per_seed("drivever-fp32"))
    table = seed_table([runs])
    assert "| ego-mlp | 60.00 | +2.00 [" in table and "+1.00 [+1.00, +1.00]" in table
    assert "images - blank" in ablation_seed_table([runs])


def test_seeds_must_cover_the_same_scenes():
    a, b = _eval([0.5, 0.5], [0.6, 0.6]), _eval([0.5, 0.5], [0.6, 0.6], tokens=["x", "y"])
    with pytest.raises(ValueError, match="different scenes"):
        SeedRuns("p", (0, 1), (a, b))


def test_power_statement_from_the_per_scene_sd():
    rng = np.random.default_rng(0)
    base = rng.uniform(0.3, 0.9, 400)
    d = rng.normal(0.0, 0.05, 400)
    runs = SeedRuns("mini-drivor", (0,), (_eval(base, base + d),))
    (row,) = power_rows([runs], target=0.3)
    sd = np.std(100 * d, ddof=1)
    assert row["sd"] == pytest.approx(sd, rel=1e-9) and row["scenes"] == 400
    assert row["implied_half_width"] == pytest.approx(1.959964 * sd / 20.0, rel=1e-5)
    assert row["bootstrap_half_width"] == pytest.approx(row["implied_half_width"], rel=0.15)
    assert row["scenes_for_target"] == int(np.ceil((1.959964 * sd / 0.3) ** 2))


def test_the_claim_names_significance_and_the_pattern():
    runs = []
    for name, base_pdms, gain in (("constant-velocity", 0.2, 0.05), ("ego-mlp", 0.6, 0.02), ("mini-drivor", 0.8, 0.0),
                                  ("human", 0.95, -0.01)):
        base = np.full(60, base_pdms)
        noise = np.linspace(-0.002, 0.002, 60)
        runs.append(SeedRuns(name, (0,), (_eval(base, base + gain + noise),)))
    text = claim_section(runs)
    assert "**constant velocity** (PDMS 20.00): seed-mean ΔPDMS +5.00" in text and "raises PDMS" in text
    assert "**mini-drivor**" in text and "no significant change" in text
    assert "rank correlation of the seed-mean Δ with the base PDMS is -1.00" in text  # human excluded
