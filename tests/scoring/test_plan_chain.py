"""EC's previous-scene plan: found in time order, within the EC config's frame gap, same candidate count."""
from types import SimpleNamespace

import numpy as np

from scoring.config import ExtendedComfortConfig, config_for
from scoring.split_scoring import PlanChain


def _cache(token_prev, t0_us):
    return SimpleNamespace(previous_token=token_prev, t0_us=t0_us)


def test_previous_plan_within_the_configured_gap():
    chain = PlanChain()
    assert chain.max_gap_s == config_for("epdms-v2").extended_comfort.max_frame_gap_s
    states = np.zeros((3, 41, 11))
    chain.record("a", _cache(None, 1_000_000), states)
    prev = chain.previous(_cache("a", 1_500_000), 3)
    assert prev["previous_states"] is states and abs(prev["previous_gap_s"] - 0.5) < 1e-12
    assert chain.previous(_cache("a", 1_500_000), 2) == {}  # other candidate count
    assert chain.previous(_cache("b", 1_500_000), 3) == {}  # predecessor not scored
    assert chain.previous(_cache("a", 1_000_000), 3) == {}  # not before this frame


def test_the_gap_comes_from_the_config():
    chain = PlanChain(ExtendedComfortConfig(max_frame_gap_s=0.4))
    chain.record("a", _cache(None, 0), np.zeros((1, 41, 11)))
    assert chain.previous(_cache("a", 500_000), 1) == {}
    wide = PlanChain(ExtendedComfortConfig(max_frame_gap_s=1.2))
    wide.record("a", _cache(None, 0), np.zeros((1, 41, 11)))
    assert abs(wide.previous(_cache("a", 1_000_000), 1)["previous_gap_s"] - 1.0) < 1e-12
    chain.record("none", _cache(None, 0), None)  # an unscored scene leaves no plan
    assert chain.previous(_cache("none", 100_000), 1) == {}
