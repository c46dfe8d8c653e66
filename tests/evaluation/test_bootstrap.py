"""Paired bootstrap intervals on cases with a known answer."""
import numpy as np
import pytest

from evaluation.bootstrap import Interval, bootstrap_mean, paired_bootstrap


def test_constant_differences_give_a_zero_width_interval():
    base = np.random.default_rng(0).uniform(0, 1, 50)
    iv = paired_bootstrap(base + 0.003, base, n_boot=500, seed=1)
    assert iv.mean == pytest.approx(0.003)
    assert iv.high - iv.low < 1e-15  # float rounding of base + 0.003 - base only
    assert iv.n == 50 and iv.excludes_zero
    exact = bootstrap_mean(np.full(30, 0.25), n_boot=200)  # exactly constant: exactly zero width
    assert exact.low == exact.high == exact.mean == 0.25


def test_identical_samples_give_zero():
    v = np.linspace(0, 1, 20)
    iv = paired_bootstrap(v, v, n_boot=100)
    assert (iv.mean, iv.low, iv.high) == (0.0, 0.0, 0.0) and not iv.excludes_zero


def test_interval_covers_a_normal_mean_at_about_95_percent():
    rng = np.random.default_rng(7)
    trials, covered = 300, 0
    for t in range(trials):
        x = rng.normal(0.2, 1.0, 60)
        iv = bootstrap_mean(x, n_boot=400, seed=t)
        assert iv.low <= iv.mean <= iv.high
        covered += iv.low <= 0.2 <= iv.high
    # percentile bootstrap at n = 60 covers a little under 95%; 300 trials give a binomial sd of ~1.3%
    assert 0.89 <= covered / trials <= 0.99


def test_width_matches_the_normal_approximation():
    x = np.random.default_rng(3).normal(0.0, 1.0, 400)
    iv = bootstrap_mean(x, n_boot=4000, seed=0)
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x))
    assert (iv.high - iv.low) / 2 == pytest.approx(half, rel=0.1)


def test_pairing_removes_the_shared_scene_variance():
    rng = np.random.default_rng(5)
    scene = rng.uniform(0, 1, 200)  # large differences between scenes
    treat = scene + 0.01 + rng.normal(0, 0.001, 200)
    iv = paired_bootstrap(treat, scene, n_boot=1000)
    assert iv.low > 0.0095 and iv.high < 0.0105


def test_seeded_and_nan_pairs_dropped():
    a = np.array([0.1, 0.5, np.nan, 0.9, 0.3])
    b = np.array([0.0, 0.4, 0.2, np.nan, 0.1])
    i1, i2 = paired_bootstrap(a, b, n_boot=300, seed=4), paired_bootstrap(a, b, n_boot=300, seed=4)
    assert i1 == i2 and i1.n == 3
    assert i1.mean == pytest.approx(np.mean([0.1, 0.1, 0.2]))
    empty = paired_bootstrap([np.nan], [1.0])
    assert empty.n == 0 and empty.format() == "n/a"


def test_bad_arguments():
    with pytest.raises(ValueError, match="equal lengths"):
        paired_bootstrap([1, 2], [1])
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_mean([1.0], n_boot=0)
    with pytest.raises(ValueError, match="level"):
        bootstrap_mean([1.0], level=1.5)


def test_format_in_points():
    assert Interval(0.0031, 0.0012, 0.005, 10).format() == "+0.31 [+0.12, +0.50]"


def test_seed_pooled_interval_on_a_hand_computed_case():
    """Two seeds whose differences are constant over the scenes, 0 and 1 point: a resample's mean is 0, 0.5 or 1
    with probabilities 1/4, 1/2, 1/4 (the seed draws; the scene draws change nothing), so the 95% interval is
    [0, 1] around 0.5, where a bootstrap of the seed-averaged scenes alone would give [0.5, 0.5]."""
    from evaluation.bootstrap import seed_pooled_bootstrap

    d = np.stack([np.zeros(40), np.ones(40)])
    iv = seed_pooled_bootstrap(d, n_boot=4000, seed=0)
    assert (iv.mean, iv.low, iv.high, iv.n) == (0.5, 0.0, 1.0, 40)
    assert bootstrap_mean(d.mean(axis=0), n_boot=4000).high == 0.5


def test_seed_pooled_interval_with_one_seed_is_the_paired_bootstrap():
    from evaluation.bootstrap import seed_pooled_bootstrap

    rng = np.random.default_rng(5)
    t, b = rng.normal(0.1, 1, 80), rng.normal(0, 1, 80)
    assert seed_pooled_bootstrap((t - b)[None], n_boot=700, seed=3) == paired_bootstrap(t, b, n_boot=700, seed=3)


def test_seed_pooled_interval_widens_with_the_seed_spread():
    from evaluation.bootstrap import seed_pooled_bootstrap

    rng = np.random.default_rng(2)
    scenes = rng.normal(0.0, 1.0, 300)
    same = np.stack([scenes] * 3)
    spread = same + np.array([[-0.5], [0.0], [0.5]])  # the seeds disagree by half a point either way
    a, b = seed_pooled_bootstrap(same, n_boot=2000), seed_pooled_bootstrap(spread, n_boot=2000)
    assert a.mean == pytest.approx(b.mean) and (b.high - b.low) > (a.high - a.low) + 0.3
    with pytest.raises(ValueError, match="seeds, scenes"):
        seed_pooled_bootstrap(np.zeros(5))
    nan = spread.copy()
    nan[1, 7] = np.nan
    assert seed_pooled_bootstrap(nan, n_boot=100).n == 299  # a scene missing for any seed is dropped


def test_half_width_of_the_power_statement():
    from evaluation.bootstrap import half_width_for

    assert half_width_for(9.7, 672) == pytest.approx(1.959964 * 9.7 / np.sqrt(672), rel=1e-6)  # ~0.73
    assert half_width_for(9.7, 6000) < 0.25
