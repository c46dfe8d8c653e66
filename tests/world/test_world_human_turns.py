"""The human driver's junction turns survive NAVSIM's replay (LQR tracker from zero steering) without failing.

Regression for issue 16: in log 1 of a seed-123 navtest world the human's right turn into a one-lane-each-way
road scored PDMS < 0.8 in 8 of 27 scenes (replayed a metre wide of its path: at-fault collision with the front
car of the opposing queue waiting at the stop line, TTC, and leaving the drivable area at the exit)."""
from __future__ import annotations

from scoring.episode_scores import episode_scores


def test_human_right_turn_past_a_waiting_queue_passes(tmp_path):
    stats, human, _ = episode_scores(tmp_path, "navtest", 123, 1, scenario="turn_right")  # as the old mix drew it
    assert stats["scenario"] == "turn_right" and stats["notes"]["turn"] == "right"
    assert len(human) >= 20
    failing = [(i, round(float(s), 2)) for i, s in enumerate(human) if s < 0.8]
    assert not failing, f"human PDMS below 0.8 in scenes {failing}"
