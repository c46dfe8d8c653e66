"""Balanced sampling (N_d per scene, fill), label rules at the thresholds, u_gt unit norm and masking."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dataset.sampling import (
    FILL_HIGH_SHORT,
    FILL_LOW_SHORT,
    FILL_NONE,
    SIDE_HIGH,
    SIDE_LOW,
    TooFewCandidates,
    balanced_sample,
    confidence_labels,
    direction_labels,
)


def test_balanced_when_both_sides_suffice():
    pdms = np.array([0.9, 0.8, 0.7, 0.6, 0.1, 0.2, 0.3, 0.0, 1.0, 0.55])
    s = balanced_sample(pdms, 3, 0.5, np.random.default_rng(0))
    assert len(s.indices) == 6 and len(set(s.indices.tolist())) == 6
    assert s.fill == FILL_NONE and (s.n_high, s.n_low) == (6, 4)
    assert np.all(pdms[s.indices[s.side == SIDE_HIGH]] >= 0.5) and np.sum(s.side == SIDE_HIGH) == 3
    assert np.all(pdms[s.indices[s.side == SIDE_LOW]] < 0.5) and np.sum(s.side == SIDE_LOW) == 3


def test_split_boundary_counts_as_high():
    s = balanced_sample(np.array([0.5, 0.4999999]), 1, 0.5, np.random.default_rng(0))
    assert s.side.tolist() == [SIDE_HIGH, SIDE_LOW] and s.indices.tolist() == [0, 1]


@pytest.mark.parametrize("pdms,fill,n_high", [
    ([0.9, 0.1, 0.2, 0.3, 0.0], FILL_HIGH_SHORT, 1),  # one high: the rest comes from low
    ([0.9, 0.8, 0.7, 0.6, 0.1], FILL_LOW_SHORT, 3),  # one low: the rest comes from high
    ([0.1, 0.2, 0.3, 0.0], FILL_HIGH_SHORT, 0),  # no high at all
])
def test_short_side_is_filled_from_the_other_and_recorded(pdms, fill, n_high):
    s = balanced_sample(np.array(pdms), 2, 0.5, np.random.default_rng(1))
    assert len(s.indices) == 4 and s.fill == fill and np.sum(s.side == SIDE_HIGH) == n_high


def test_too_few_candidates_and_nan_scores():
    with pytest.raises(TooFewCandidates, match="need 2"):
        balanced_sample(np.array([0.9, 0.1, 0.2]), 2, 0.5, np.random.default_rng(0))
    s = balanced_sample(np.array([np.nan, 0.9, np.nan, 0.1]), 1, 0.5, np.random.default_rng(0))
    assert sorted(s.indices.tolist()) == [1, 3]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=4, max_size=40), st.integers(1, 4), st.integers(0, 1000))
def test_sample_properties(scores, n_half, seed):
    pdms = np.array(scores)
    if len(pdms) < 2 * n_half:
        with pytest.raises(TooFewCandidates):
            balanced_sample(pdms, n_half, 0.5, np.random.default_rng(seed))
        return
    s = balanced_sample(pdms, n_half, 0.5, np.random.default_rng(seed))
    assert len(s.indices) == 2 * n_half and len(set(s.indices.tolist())) == 2 * n_half
    assert np.all((pdms[s.indices] >= 0.5) == (s.side == SIDE_HIGH))
    n_high = int((pdms >= 0.5).sum())
    expect = min(n_half, n_high) if n_high < n_half else max(n_half, 2 * n_half - (len(pdms) - n_high))
    assert np.sum(s.side == SIDE_HIGH) == expect
    assert (s.fill != FILL_NONE) == (min(n_high, len(pdms) - n_high) < n_half)
    again = balanced_sample(pdms, n_half, 0.5, np.random.default_rng(seed))
    np.testing.assert_array_equal(s.indices, again.indices)


def test_confidence_labels_at_the_threshold():
    thr = 0.948
    pdms = np.array([thr, np.nextafter(thr, 1), np.nextafter(thr, 0), 1.0, 0.0, 0.2])
    human = np.array([False, False, False, False, False, True])
    np.testing.assert_array_equal(confidence_labels(pdms, thr, human), [1, 0, 1, 0, 1, 0])
    with pytest.raises(ValueError, match="finite"):
        confidence_labels(pdms, np.nan, human)


def test_direction_unit_norm_and_undefined_case():
    rng = np.random.default_rng(0)
    human = rng.normal(size=(8, 3))
    cand = np.stack([rng.normal(size=(8, 3)), human, human + 1e-9])
    res, u, mask = direction_labels(human, cand)
    assert mask.tolist() == [True, False, False]
    np.testing.assert_allclose(np.linalg.norm(u[0].reshape(-1)), 1.0, atol=1e-6)
    np.testing.assert_array_equal(u[1:], 0.0)
    expect = human - cand[0]
    expect[:, 2] = (expect[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(res[0], expect, atol=1e-5)
    np.testing.assert_allclose(u[0], res[0] / np.linalg.norm(res[0]), atol=1e-6)


def test_heading_residual_is_wrapped():
    human = np.zeros((8, 3))
    human[:, 2] = np.pi - 0.1
    cand = np.zeros((8, 3))
    cand[:, 2] = -np.pi + 0.1
    res, u, mask = direction_labels(human, cand)
    np.testing.assert_allclose(res[..., 2], -0.2, atol=1e-6)  # the short way round, not 2 pi - 0.2
    assert mask.item()
