"""Every fixture scene imported and scored: 100% agreement with the official NAVSIM v1.1 CSVs at the golden
tolerances (sub-scores exactly, EP / PDMS 1e-6), through the API, `drivever score` and `drivever parity`."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from drivever.cli import main
from scenes.metric_cache import cache_path, load_metric_cache
from scenes.navsim_io import read_log
from scoring.official_csv import read_official_csv
from scoring.parity import CACHE_SET, run_cache_parity
from scoring.pdm_score import score_candidates

EXACT = ("NC", "DAC", "DDC", "TTC", "C")
TOL = 1e-6


@pytest.fixture(scope="module")
def official(fixture, candidates):
    _, names, _ = candidates
    return {n: read_official_csv(fixture / f"scores_{n}.csv").scores for n in names}


def _assert_agrees(sub, score, off, where):
    for k in EXACT:
        assert sub[k] == off[k], (where, k, sub[k], off[k])
    assert abs(sub["EP"] - off["EP"]) <= TOL, (where, "EP")
    assert abs(score - off["PDMS"]) <= TOL, (where, "PDMS")


def test_every_scene_imported(imported, scenes):
    root, results = imported
    assert [r.status for r in results] == ["imported"] * len(scenes) == ["imported"] * 24
    for s in scenes:
        c = load_metric_cache(cache_path(root, s["log_name"], s["token"]))
        assert c.token == s["token"] and c.log_name == s["log_name"]


def test_scores_agree_with_official_csvs(imported, candidates, official):
    root, _ = imported
    tokens, names, traj = candidates
    pairs = 0
    for i, token in enumerate(tokens):
        cache = load_metric_cache(cache_path(root, read_cache_log(root, token), token))
        r = score_candidates(cache, traj[i], "pdms-v1.1")
        for j, name in enumerate(names):
            _assert_agrees({k: float(r.subscores[k][j]) for k in EXACT + ("EP",)}, float(r.score[j]),
                           official[name][token], (token, name))
            pairs += 1
    assert pairs == 24 * 7


def read_cache_log(root, token):
    (path,) = list((root / "metric_cache").glob(f"*/{token}.npz"))
    return path.parent.name


def test_score_command_on_imported_data(imported, candidates, official, tmp_path, capsys):
    """`drivever score --split navtest` on the imported caches, logs in NAVSIM's navsim_logs/test layout."""
    root, _ = imported
    tokens, names, _ = candidates
    out = tmp_path / "scores.csv"
    assert main(["score", "--data", str(root), "--split", "navtest", "--trajectories",
                 str(_plans(candidates, tmp_path)),
                 "--out", str(out), "--quiet"]) == 0
    assert "24 scenes scored, 0 failed" in capsys.readouterr().out
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 24 * 7
    for row in rows:
        name = names[int(row["candidate"])]
        _assert_agrees({k: float(row[k]) for k in EXACT + ("EP",)}, float(row["score"]),
                       official[name][row["token"]], (row["token"], name))


def _plans(candidates, tmp_path):
    tokens, names, traj = candidates
    path = tmp_path / "plans.npz"
    np.savez(path, tokens=np.array(tokens), names=np.array(names), trajectories=traj)
    return path


def test_parity_mode_on_the_cache_folder(fixture, capsys):
    csvs = sorted(str(p) for p in fixture.glob("scores_*.csv"))
    rep = run_cache_parity(fixture / "metric_cache", fixture / "candidates.npz", csvs)
    assert rep.ok, rep.to_text()
    assert rep.scenes[CACHE_SET] == 24 and rep.candidates[CACHE_SET] == 168
    for q in EXACT + ("EP", "PDMS"):
        assert rep.sets[CACHE_SET][q].cases == 168 == rep.sets[CACHE_SET][q].agreements, q
    assert main(["parity", "--cache", str(fixture / "metric_cache"), "--plans", str(fixture / "candidates.npz"),
                 "--official", *csvs]) == 0
    assert "ALL AGREE" in capsys.readouterr().out


def test_parity_mode_finds_a_disagreement(fixture, tmp_path):
    """A single changed official value must be reported (the comparison can fail)."""
    src = fixture / "scores_human.csv"
    lines = src.read_text().splitlines()
    head, first = lines[0].split(","), lines[1].split(",")
    first[head.index("ego_progress")] = str(float(first[head.index("ego_progress")]) - 1e-3)
    bad = tmp_path / "scores_human.csv"
    bad.write_text("\n".join([lines[0], ",".join(first)] + lines[2:]) + "\n")
    rep = run_cache_parity(fixture / "metric_cache", fixture / "candidates.npz", [str(bad)])
    assert not rep.ok
    assert {(d.candidate, d.quantity) for d in rep.disagreements} == {("human", "EP")}


def test_imported_ego_and_reference_match_the_log(imported, scenes, fixture):
    """The cache's ego pose is the log's current rear-axle pose (README: max diff 2.2e-16); the reference is
    stored as cached: here (golden convention) knot 0 is that pose."""
    root, _ = imported
    from scenes.loader import quaternion_yaw

    for s in scenes[:6]:
        c = load_metric_cache(cache_path(root, s["log_name"], s["token"]))
        frames = {f["token"]: f for f in read_log(fixture / "navsim_logs" / "navtest" / f"{s['log_name']}.pkl")}
        f = frames[s["token"]]
        assert c.t0_us == int(f["timestamp"])
        np.testing.assert_allclose(c.ego_state[:2], f["ego2global_translation"][:2], atol=1e-9)
        assert abs(np.angle(np.exp(1j * (c.ego_state[2] - quaternion_yaw(f["ego2global_rotation"]))))) < 1e-9
        np.testing.assert_array_equal(c.pdm_closed_trajectory[0], c.ego_state[:3])


def test_converted_scene_equals_the_golden_inputs(imported, scenes):
    """Four fixture scenes are also in the pdms-v1.1-knot0 golden set (same world scenes): the imported map,
    route, centerline and object boxes must equal its inputs (boxes recovered from footprints, to 1e-9 m)."""
    from scoring.golden import load_golden, require_golden_dir

    root, _ = imported
    golden_dir = require_golden_dir("pdms-v1.1-knot0")
    checked = 0
    for s in scenes:
        path = golden_dir / s["golden_file"]
        if not path.is_file():
            continue
        g = load_golden(path).cache
        c = load_metric_cache(cache_path(root, s["log_name"], s["token"]))
        assert [(p.id, p.type) for p in c.map_polygons] == [(p.id, p.type) for p in g.map_polygons]
        for a, b in zip(c.map_polygons, g.map_polygons):
            np.testing.assert_array_equal(a.polygon, b.polygon)
        assert set(c.route_lane_ids) == set(g.route_lane_ids)
        np.testing.assert_array_equal(c.centerline[:, :2], g.centerline[:, :2])
        np.testing.assert_array_equal(c.ego_state[:7], g.ego_state[:7])
        go, co = g.observation, c.observation
        idx = [co.tokens.index(t) for t in go.tokens]
        assert sorted(co.tokens) == sorted(go.tokens) and [co.types[i] for i in idx] == list(go.types)
        np.testing.assert_array_equal(co.present[:, idx], go.present)
        for k in ("x", "y"):
            np.testing.assert_allclose(getattr(co, k)[:, idx][go.present], getattr(go, k)[go.present], atol=1e-9)
        dh = np.angle(np.exp(1j * (co.heading[:, idx][go.present] - go.heading[go.present])))
        assert np.max(np.abs(dh)) < 1e-9
        np.testing.assert_allclose(co.length[idx], go.length, atol=1e-12)
        np.testing.assert_allclose(co.width[idx], go.width, atol=1e-12)
        first = go.first_index()
        cols = np.arange(len(idx))
        np.testing.assert_allclose(co.vx[:, idx][first, cols], go.vx[first, cols], atol=1e-12)
        checked += 1
    assert checked == 4


def test_summary_written_by_the_command(fixture, tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["import-navsim-cache", "--cache", str(fixture / "metric_cache"), "--out", str(out),
                 "--quiet"]) == 0
    summary = json.loads((out / "navsim_import_summary.json").read_text())
    assert (summary["files"], summary["imported"], summary["skipped"], summary["failed"]) == (24, 24, 0, 0)
    assert "24 imported, 0 skipped, 0 failed" in capsys.readouterr().out


def test_dataset_builds_on_imported_caches_and_real_logs(imported, tmp_path, capsys):
    """`drivever dataset` on the imported caches: every scene with a cache becomes rows, scored by our scorer;
    the log's other scenes (no cache in this fixture) are counted as failed, not silently dropped."""
    root, _ = imported
    out = tmp_path / "ds"
    code = main(["dataset", "--data", str(root), "--split", "navtest", "--out", str(out), "--n-candidates", "8",
                 "--n-half", "2", "--state-clusters", "2", "--quiet"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "scenes 24  rows 120 (5 per scene)  failed 231" in text
