"""Real caches dump the ego state fresh: nuPlan's lazily cached attributes (``CarFootprint.rear_axle``,
``OrientedBox.geometry``) are absent. The importer derives the rear axle from the footprint's centre and the
vehicle parameters (nuPlan: ``rear_axle_to_center = (front_length - rear_length) / 2`` behind the centre along the
heading), scores such a cache exactly like the unmodified fixture, and refuses a stored value that disagrees."""
from __future__ import annotations

import lzma

import numpy as np
import pytest

from navsim_import.convert import REAR_AXLE_TOLERANCE_M
from navsim_import.importer import import_navsim_cache
from navsim_import.unpickler import Record, loads_cache_pickle, read_cache_file
from scenes.metric_cache import cache_path, load_metric_cache
from scoring.official_csv import read_official_csv
from scoring.pdm_score import score_candidates

from _fresh_ego import repickle, write_fresh_cache

EXACT = ("NC", "DAC", "DDC", "TTC", "C")
TOL = 1e-6  # the golden tolerance of EP / PDMS
POSE_TOL = 1e-9  # derived rear axle vs the stored one of the unmodified fixture [m, rad]
LOG, TOKEN = "synth_navtest_s123_00002", "11023861ca85e965"


def _footprints(tree: Record):
    """Every CarFootprint of a cache tree (ego state and the 51 trajectory knots)."""
    states = [tree.get("ego_state"), *tree.get("trajectory").args[0]]
    return [s.get("_car_footprint") for s in states]


@pytest.fixture(scope="module", params=["ego", "all"])
def fresh(request, fixture, tmp_path_factory):
    """(mode, data root, results) of a cache re-dumped with fresh ego states, imported."""
    base = tmp_path_factory.mktemp(f"fresh_{request.param}")
    write_fresh_cache(fixture / "metric_cache", base / "cache", request.param)
    results = import_navsim_cache(base / "cache", base / "data", progress=False)
    return request.param, base, results


def test_fresh_dump_lacks_the_lazy_attributes(fresh):
    mode, base, _ = fresh
    files = sorted((base / "cache").glob("*/*/*/metric_cache.pkl"))
    assert len(files) == 24
    for path in files:
        tree = read_cache_file(path)
        fps = _footprints(tree)
        assert fps[0].find("rear_axle") is None and fps[0].find("_center") is not None
        if mode == "ego":  # as in a real cache: the trajectory's states had been read
            assert all(fp.find("rear_axle") is not None for fp in fps[1:])
        else:
            assert all(fp.find("rear_axle") is None for fp in fps)
            boxes = [o.get("_box") for o in tree.get("observation").get("_unique_objects").values()]
            assert boxes and all(b.find("geometry") is None for b in boxes)


def test_fresh_ego_states_import_like_the_fixture(fresh, imported, scenes):
    _, base, results = fresh
    assert [r.status for r in results] == ["imported"] * 24, [r.reason for r in results if r.reason]
    root, _ = imported
    for s in scenes:
        a = load_metric_cache(cache_path(root, s["log_name"], s["token"]))
        b = load_metric_cache(cache_path(base / "data", s["log_name"], s["token"]))
        np.testing.assert_allclose(b.ego_state, a.ego_state, rtol=0, atol=POSE_TOL)
        np.testing.assert_allclose(b.pdm_closed_trajectory, a.pdm_closed_trajectory, rtol=0, atol=POSE_TOL)
        assert b.t0_us == a.t0_us and b.route_lane_ids == a.route_lane_ids
        assert [(p.id, p.type) for p in b.map_polygons] == [(p.id, p.type) for p in a.map_polygons]
        for pa, pb in zip(a.map_polygons, b.map_polygons):
            np.testing.assert_array_equal(pb.polygon, pa.polygon)
        for k in ("x", "y", "heading", "vx", "vy", "present", "length", "width"):
            np.testing.assert_array_equal(getattr(b.observation, k), getattr(a.observation, k))


def test_fresh_ego_states_score_like_the_official_csvs(fresh, candidates, fixture):
    """168 (scene, candidate) pairs against navsim's own scores, at the golden tolerances."""
    _, base, _ = fresh
    tokens, names, traj = candidates
    official = {n: read_official_csv(fixture / f"scores_{n}.csv").scores for n in names}
    for i, token in enumerate(tokens):
        (path,) = (base / "data" / "metric_cache").glob(f"*/{token}.npz")
        r = score_candidates(load_metric_cache(path), traj[i], "pdms-v1.1")
        for j, name in enumerate(names):
            off = official[name][token]
            for k in EXACT:
                assert float(r.subscores[k][j]) == off[k], (token, name, k)
            assert abs(float(r.subscores["EP"][j]) - off["EP"]) <= TOL
            assert abs(float(r.score[j]) - off["PDMS"]) <= TOL


def _import_one(tmp_path, fixture, edit) -> str:
    """Import one fixture file after `edit(tree)`; the failure reason (the file must fail)."""
    src = fixture / "metric_cache" / LOG / "unknown" / TOKEN / "metric_cache.pkl"
    tree = read_cache_file(src)
    edit(tree)
    dst = tmp_path / "cache" / LOG / "unknown" / TOKEN / "metric_cache.pkl"
    dst.parent.mkdir(parents=True)
    dst.write_bytes(lzma.compress(repickle(tree, "none")))
    (result,) = import_navsim_cache(tmp_path / "cache", tmp_path / "out", progress=False)
    assert result.status == "failed" and result.source.endswith("metric_cache.pkl")
    assert not cache_path(tmp_path / "out", LOG, TOKEN).exists()
    return result.reason


def _shift_rear_axle(dx: float):
    def edit(tree):
        fp = tree.get("ego_state").get("_car_footprint")
        axle = fp.get("rear_axle")
        fp.fields["rear_axle"] = type(axle)()
        fp.fields["rear_axle"].fields = {**axle.fields, "x": axle.fields["x"] + dx}
    return edit


def test_a_stored_rear_axle_that_disagrees_is_refused(tmp_path, fixture):
    reason = _import_one(tmp_path, fixture, _shift_rear_axle(0.01))
    assert "CarFootprint attribute 'rear_axle'" in reason and "disagrees" in reason and "ego_state" in reason


def test_a_stored_rear_axle_within_tolerance_is_used_as_stored(tmp_path, fixture):
    src = fixture / "metric_cache" / LOG / "unknown" / TOKEN / "metric_cache.pkl"
    tree = read_cache_file(src)
    x0 = float(tree.get("ego_state").get("_car_footprint").get("rear_axle").get("x"))
    _shift_rear_axle(REAR_AXLE_TOLERANCE_M / 2)(tree)
    from navsim_import.convert import convert_metric_cache
    cache = convert_metric_cache(loads_cache_pickle(repickle(tree, "none")))
    assert cache.ego_state[0] == x0 + REAR_AXLE_TOLERANCE_M / 2


def test_a_truncated_footprint_names_the_class_and_attribute(tmp_path, fixture):
    def edit(tree):
        fp = tree.get("ego_state").get("_car_footprint")
        fp.fields = {k: v for k, v in fp.fields.items() if k not in ("_center", "rear_axle")}
    assert "CarFootprint lacks attribute '_center'" in _import_one(tmp_path, fixture, edit)


def test_foreign_vehicle_parameters_are_refused(tmp_path, fixture):
    def edit(tree):
        fp = tree.get("ego_state").get("_car_footprint")
        fp.fields = {k: v for k, v in fp.fields.items() if k != "rear_axle"}
        call = fp.get("_vehicle_parameters")
        call.args = call.args[:7]
    reason = _import_one(tmp_path, fixture, edit)
    assert "_vehicle_parameters" in reason and "VehicleParameters has 7 arguments, expected 8" in reason


def test_a_rear_axle_distance_that_disagrees_is_refused(tmp_path, fixture):
    def edit(tree):
        dyn = tree.get("ego_state").get("_dynamic_car_state")
        dyn.fields["_rear_axle_to_center_dist"] = 1.0
    reason = _import_one(tmp_path, fixture, edit)
    assert "DynamicCarState attribute '_rear_axle_to_center_dist'" in reason
