"""Test-time scaling on a planner's native modes (evaluation/native_modes.py): the selectors on a hand-made
verifier, the strategies' statistics and tables on hand-made scores, and the file round trip."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from evaluation.native_modes import (SELECTIONS, NativeModes, load_native_modes, mode_columns, save_native_modes,
                                     verify_modes)
from evaluation.tables import PlannerEval, mode_quality_table, native_mode_table


class LateralVerifier:
    """A stand-in DriveVer: p = |final lateral offset| / 10 (clipped to [0, 1]); the gate opens at p > 0.5 and the
    refinement halves the lateral offsets. So every selection below can be worked out by hand."""

    threshold, alpha = 0.5, 1.0

    def __init__(self):
        self.confidence_calls = []

    def encode(self, images):
        assert len(images) == 4  # the scene's cameras, once per scene
        return np.zeros((2, 3), np.float32)

    def confidence(self, tokens, ego, cmd, traj):
        traj = np.asarray(traj)
        self.confidence_calls.append(len(traj))
        return np.clip(np.abs(traj[:, -1, 1]) / 10.0, 0.0, 1.0)

    def refine(self, images, ego, cmd, traj, scene_tokens=None):
        assert images is None and scene_tokens is not None  # on the tokens encoded once
        single = np.ndim(traj) == 2
        t = np.asarray(traj, np.float32).reshape(-1, 8, 3)
        p = np.clip(np.abs(t[:, -1, 1]) / 10.0, 0.0, 1.0)
        gate = p > self.threshold
        out = t.copy()
        out[gate, :, 1] *= 0.5
        res = (out[0], p[0], bool(gate[0])) if single else (out, p, gate)
        return SimpleNamespace(trajectory=res[0], confidence=res[1], refined=res[2],
                               timings={"confidence": 0.25, "refinement": 0.5 if gate.any() else 0.0})


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    """A 2-log synthetic split "mini" (64x36 images, short logs)."""
    from scenes.world.generate import WorldConfig, generate_split

    root = tmp_path_factory.mktemp("native_world")
    generate_split(root, "mini", num_logs=2, seed=0, image_size=(64, 36), progress=False, config=WorldConfig.tiny())
    return root


def _mode(final_y: float) -> np.ndarray:
    m = np.zeros((8, 3), np.float32)
    m[:, 0] = np.arange(1, 9) * 2.0
    m[:, 1] = np.linspace(final_y / 8, final_y, 8)
    return m


def test_selectors_by_hand(tiny_world):
    from scenes.loader import SceneLoader

    loader = SceneLoader(tiny_world, "mini")
    tokens = loader.tokens[:2]
    # scene 0: final lateral offsets 8, 3.5, -6 -> p 0.8, 0.35, 0.6; the classifier prefers mode 2
    # scene 1: offsets 1, -9, 7 -> p 0.1, 0.9, 0.7; the classifier prefers mode 0, as DriveVer does
    modes = np.stack([np.stack([_mode(y) for y in ys]) for ys in ((8.0, 3.5, -6.0), (1.0, -9.0, 7.0))])
    scores = np.array([[0.2, 0.1, 0.7], [0.6, 0.3, 0.1]], np.float32)
    v = LateralVerifier()
    r = verify_modes(v, loader, tokens, modes, scores)
    col = {n: i for i, n in enumerate(r["names"])}
    assert r["names"] == mode_columns(3) + list(SELECTIONS)
    np.testing.assert_array_equal(r["trajectories"][:, :3], modes)
    assert r["index/classifier"].tolist() == [2, 0]
    assert r["index/drivever-select"].tolist() == [1, 0]  # lowest p
    np.testing.assert_allclose(r["p_modes"], [[0.8, 0.35, 0.6], [0.1, 0.9, 0.7]], rtol=1e-6)
    traj = r["trajectories"]
    # the classifier's pick refined: scene 0's mode 2 is gated (p 0.6) and halved, scene 1's mode 0 is not
    np.testing.assert_allclose(traj[0, col["classifier-refine"], -1, 1], -3.0)
    np.testing.assert_array_equal(traj[1, col["classifier-refine"]], modes[1, 0])
    assert r["gated/classifier-refine"].tolist() == [True, False]
    # select then refine: the selected modes (p 0.35 and 0.1) stay as they are
    np.testing.assert_array_equal(traj[:, col["select-refine"]], modes[[0, 1], [1, 0]])
    assert r["gated/select-refine"].tolist() == [False, False]
    # refine then select: scene 0 refined offsets 4, 3.5, -3 -> p 0.4, 0.35, 0.3: the refined mode 2 wins;
    # scene 1: 1, -4.5, 3.5 -> p 0.1, 0.45, 0.35: mode 0 again
    assert r["index/refine-select"].tolist() == [2, 0]
    np.testing.assert_allclose(r["p_refined"], [[0.4, 0.35, 0.3], [0.1, 0.45, 0.35]], rtol=1e-6)
    np.testing.assert_allclose(traj[0, col["refine-select"], -1, 1], -3.0)
    np.testing.assert_array_equal(r["gated_modes"], [[True, False, True], [False, True, True]])
    # one confidence call over the K modes per scene, one over the K refined ones
    assert v.confidence_calls == [3, 3, 3, 3]
    for i, t in enumerate(tokens):
        np.testing.assert_array_equal(r["human"][i], loader.get_scene(t).get_future_trajectory().poses)
    np.testing.assert_array_equal(r["ms/classifier"], 0.0)
    assert np.all(r["ms/refine-select"] >= 0.25 + 0.5) and np.all(r["ms/classifier-refine"] >= 0.25)
    assert np.all(r["ms/select-refine"] >= r["ms/drivever-select"] + 0.25)


def _hand_eval() -> dict:
    """3 scenes x 3 modes with their scores by hand (PDMS; EPDMS = PDMS - 0.1)."""
    k, names = 3, mode_columns(3) + list(SELECTIONS)
    modes = np.array([[0.5, 0.9, 0.2], [0.8, 0.6, 1.0], [0.3, 0.3, 0.7]])
    chosen = {"classifier": [0, 0, 1], "drivever-select": [1, 0, 2], "refine-select": [1, 2, 2]}
    pdms = np.zeros((3, len(names)))
    pdms[:, :k] = modes
    rows = np.arange(3)
    pdms[:, k] = modes[rows, chosen["classifier"]]
    pdms[:, k + 1] = [0.6, 0.8, 0.4]  # classifier-refine
    pdms[:, k + 2] = modes[rows, chosen["drivever-select"]]
    pdms[:, k + 3] = [0.95, 0.8, 0.7]  # select-refine
    pdms[:, k + 4] = [0.9, 1.0, 0.75]  # refine-select
    traj = np.zeros((3, len(names), 8, 3), np.float32)
    traj[:, 1, -1, :2] = (3.0, 0.0)  # final poses: modes 0 at the origin, 1 at (3, 0), 2 at (0, 4)
    traj[:, 2, -1, :2] = (0.0, 4.0)
    human = np.zeros((3, 8, 3), np.float32)
    human[:, -1, :2] = [(3.0, 1.5), (10.0, 0.0), (0.0, 5.0)]  # nearest final error 1.5, 7, 1
    return {"names": names, "tokens": ["a", "b", "c"], "trajectories": traj, "human": human,
            "scores": {"pdms/score": pdms, "epdms/score": pdms - 0.1},
            **{f"index/{key}": np.array(v) for key, v in chosen.items()},
            "gated/classifier-refine": np.array([True, False, True]), "gated/select-refine": np.array([True, False,
                                                                                                    False]),
            "gated_modes": np.array([[True, True, False], [False, False, False], [True, True, True]]),
            **{f"ms/{key}": np.full(3, float(i)) for i, key in enumerate(SELECTIONS)}, "meta": {}}


def test_strategies_and_oracle_by_hand():
    nm = NativeModes(_hand_eval(), n_boot=200, seed=0)
    assert nm.k == 3 and nm.n == 3
    np.testing.assert_allclose(nm.values("pdms", "oracle"), [0.9, 1.0, 0.7])
    np.testing.assert_allclose(nm.values("pdms", "classifier"), [0.5, 0.8, 0.3])
    np.testing.assert_allclose(nm.values("epdms", "drivever-select"), [0.8, 0.7, 0.6])
    assert nm.mean("pdms", "mean-mode") == pytest.approx(np.mean([1.6 / 3, 2.4 / 3, 1.3 / 3]))
    for st, want in (("oracle", (0.4 + 0.2 + 0.4) / 3), ("drivever-select", (0.4 + 0.0 + 0.4) / 3),
                     ("classifier-refine", (0.1 + 0.0 + 0.1) / 3), ("refine-select", (0.4 + 0.2 + 0.45) / 3)):
        iv = nm.delta("pdms", st)
        assert iv.mean == pytest.approx(want) and iv.n == 3 and iv.low <= iv.mean <= iv.high, st
    assert nm.same_pick("drivever-select") == pytest.approx(1 / 3) == nm.same_pick("select-refine")
    assert nm.same_pick("refine-select") == 0.0 and math.isnan(nm.same_pick("oracle"))
    assert nm.refined("classifier-refine") == pytest.approx(2 / 3)
    assert nm.refined("refine-select") == pytest.approx(5 / 9) and math.isnan(nm.refined("drivever-select"))
    assert nm.head_ms("select-refine") == 3.0 and math.isnan(nm.head_ms("oracle"))
    q = nm.quality()
    assert q["diversity_m"] == pytest.approx((3 + 4 + 5) / 3)
    assert q["coverage"] == pytest.approx(2 / 3) and q["min_final_error_m"] == pytest.approx((1.5 + 7 + 1) / 3)
    # a scene whose modes could not be scored is left out of every strategy
    ev = _hand_eval()
    ev["scores"]["pdms/score"][1] = np.nan
    nm2 = NativeModes(ev, n_boot=200, seed=0)
    assert nm2.n == 2 and nm2.tokens == ["a", "c"]
    np.testing.assert_allclose(nm2.values("pdms", "oracle"), [0.9, 0.7])


def test_tables_show_the_hand_numbers():
    nm = NativeModes(_hand_eval(), n_boot=200, seed=0)
    text = native_mode_table(nm)
    lines = {ln.split(" | ")[0].strip("| "): ln for ln in text.splitlines()[2:]}
    assert set(lines) == {"its classifier's pick (top mode)", "top mode, refined by DriveVer",
                          "DriveVer's confidence selects", "select (DriveVer), then refine",
                          "refine every mode, then select (DriveVer)",
                          "oracle of the 3 modes (upper bound, not a method)"}
    assert "**53.33**" in lines["its classifier's pick (top mode)"]  # (0.5 + 0.8 + 0.3) / 3
    assert "**86.67**" in lines["oracle of the 3 modes (upper bound, not a method)"]
    assert f"{nm.delta('pdms', 'oracle').format()}" in lines["oracle of the 3 modes (upper bound, not a method)"]
    assert "+33.33 [" in lines["oracle of the 3 modes (upper bound, not a method)"]
    assert "33.3%" in lines["DriveVer's confidence selects"]  # same pick as the classifier in 1 of 3 scenes
    ref = PlannerEval("mini-drivor", {"names": ["original"], "tokens": ["c", "b", "a"],
                                      "scores": {"pdms/score": np.array([[0.1], [0.8], [0.5]]),
                                                 "epdms/score": np.array([[0.0], [0.7], [0.4]])}}, 200, 0)
    q = mode_quality_table(nm, ref)
    rows = dict(ln.strip("| ").split(" | ") for ln in q.splitlines()[2:])
    assert rows["top mode PDMS"] == "53.33" and rows["mini-drivor PDMS"] == "46.67"  # matched by token
    assert rows["top mode - mini-drivor: ΔPDMS [95% CI]"].startswith("+6.67 [")
    assert rows["oracle of 3 PDMS (upper bound)"] == "86.67" and rows["oracle of 3 EPDMS (upper bound)"] == "76.67"
    assert rows["mode diversity: mean pairwise final-pose distance [m]"] == "4.00"
    assert rows["human final pose within 2 m of some mode's"] == "66.7%"
    with pytest.raises(ValueError, match="no score of the other planner"):
        nm.versus("pdms", ["a", "b"], np.zeros(2))


def test_file_round_trip(tmp_path):
    ev = _hand_eval()
    result = {k: v for k, v in ev.items() if k not in ("scores", "meta")}
    result["mode_scores"] = np.ones((3, 3), np.float32)
    scores = {**ev["scores"], "error": np.array(["", "boom", ""])}
    path = save_native_modes(tmp_path / "m.npz", result, scores, {"threshold": 0.5})
    back = load_native_modes(path)
    assert back["names"] == ev["names"] and back["tokens"] == ev["tokens"] and back["meta"]["threshold"] == 0.5
    np.testing.assert_array_equal(back["scores"]["pdms/score"], ev["scores"]["pdms/score"])
    np.testing.assert_array_equal(back["index/refine-select"], ev["index/refine-select"])
    assert back["scores"]["error"].tolist() == ["", "boom", ""]
    assert NativeModes(back).mean("pdms", "oracle") == pytest.approx(NativeModes(ev).mean("pdms", "oracle"))
    with pytest.raises(ValueError, match="not a native-modes evaluation"):
        from scenes.atomic import write_npz

        load_native_modes(write_npz(tmp_path / "other.npz", {"a": np.zeros(1)}))
