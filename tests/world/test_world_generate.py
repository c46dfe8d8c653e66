"""End-to-end: determinism, scene cutting, the has_route filter, format validity and metric-cache contents."""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from scenes.dataclasses import CAMERA_NAMES, RENDERED_CAMERAS, SceneFilter
from scenes.loader import SceneLoader
from scenes.metric_cache import NUM_OBSERVATION_STEPS, cache_path, load_metric_cache
from scenes.navsim_io import read_jpeg, read_log, validate_frame_dict
from scenes.world.generate import WorldConfig, generate_split, log_name_of
from scenes.world.metric_cache_builder import MAP_RADIUS_M
from scenes.world.road_map import RoadMap

from _world_tiny import TINY_CONFIG, TINY_SIZE


def _digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_same_bytes(tiny_split, tmp_path):
    root_a, _ = tiny_split
    # a second run with two worker processes must write exactly the same files
    generate_split(tmp_path, "mini", 2, seed=7, image_size=TINY_SIZE, workers=2, progress=False,
                   config=TINY_CONFIG)
    a, b = _digests(root_a), _digests(tmp_path)
    assert a.keys() == b.keys()
    kinds = {Path(k).suffix for k in a}
    assert {".pkl", ".jpg", ".npz", ".json"} <= kinds
    assert a == b


def test_other_seed_or_split_differs(tmp_path):
    cfg = replace_render(False)
    generate_split(tmp_path / "a", "train", 1, seed=1, progress=False, config=cfg)
    generate_split(tmp_path / "b", "val", 1, seed=1, progress=False, config=cfg)
    la = {p.name for p in (tmp_path / "a").rglob("*.pkl")}
    lb = {p.name for p in (tmp_path / "b").rglob("*.pkl")}
    assert la.isdisjoint(lb)
    fa = read_log(next((tmp_path / "a").rglob("*.pkl")))
    fb = read_log(next((tmp_path / "b").rglob("*.pkl")))
    assert {d["token"] for d in fa}.isdisjoint({d["token"] for d in fb})


def replace_render(render: bool) -> WorldConfig:
    from dataclasses import replace

    return replace(TINY_CONFIG, render=render)


def test_every_frame_is_valid_navsim(tiny_split):
    root, summary = tiny_split
    logs = sorted((root / "navsim_logs" / "mini").glob("*.pkl"))
    assert len(logs) == 2
    seen = set()
    for p in logs:
        frames = read_log(p)  # validates every frame
        assert 15 <= len(frames) <= 16
        for i, d in enumerate(frames):
            validate_frame_dict(d)
            assert re.fullmatch(r"[0-9a-f]{16}", d["token"]), d["token"]  # NAVSIM: 16 lowercase hex digits
            assert d["token"] not in seen  # unique within the split
            seen.add(d["token"])
            assert d["frame_idx"] == i and d["log_name"] == p.stem
            assert list(d["cams"]) == list(CAMERA_NAMES)
            for name, cam in d["cams"].items():
                assert cam["sensor2lidar_rotation"].shape == (3, 3) and cam["cam_intrinsic"].shape == (3, 3)
                if name in RENDERED_CAMERAS:
                    img = read_jpeg(root / "sensor_blobs" / "mini" / cam["data_path"])
                    assert img.shape == (TINY_SIZE[1], TINY_SIZE[0], 3)
                else:
                    assert cam["data_path"] is None
            anns = d["anns"]
            n = len(anns["gt_names"])
            assert anns["gt_boxes"].shape == (n, 7) and anns["gt_velocity_3d"].shape == (n, 3)
            assert len(anns["track_tokens"]) == len(anns["instance_tokens"]) == n
            assert len(d["can_bus"]) == 18 and d["ego2global"].shape == (4, 4)
            assert np.allclose(d["ego2global"][:3, 3], d["ego2global_translation"])
            for cid, red in d["traffic_lights"]:
                assert isinstance(cid, int) and isinstance(red, bool)
            if i > 0:
                assert d["sample_prev"] == frames[i - 1]["token"]
                assert d["timestamp"] - frames[i - 1]["timestamp"] == 500_000
        assert (root / "maps" / f"{frames[0]['map_location']}.json").is_file()


def test_kinematics_match_poses(tiny_split):
    """Logged speed matches the distance between frames; accelerations match speed changes."""
    root, _ = tiny_split
    for p in sorted((root / "navsim_logs" / "mini").glob("*.pkl")):
        frames = read_log(p)
        xy = np.array([d["ego2global_translation"][:2] for d in frames])
        v = np.array([d["ego_dynamic_state"][0] for d in frames])
        a = np.array([d["ego_dynamic_state"][2] for d in frames])
        dist = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        assert np.allclose(dist, 0.25 * (v[1:] + v[:-1]), atol=0.15 + 0.05 * np.abs(np.diff(v)).max())
        assert np.allclose(np.diff(v), 0.25 * (a[1:] + a[:-1]), atol=0.35)
        assert np.all(np.abs([d["ego_dynamic_state"][1] for d in frames]) < 1e-6)


def test_scene_cutting_and_has_route_filter(tiny_split):
    root, summary = tiny_split
    every = SceneLoader(root, "mini", SceneFilter(frame_interval=1, has_route=False))
    routed = SceneLoader(root, "mini", SceneFilter(frame_interval=1, has_route=True))
    expected_all, expected_routed = 0, 0
    for p in sorted((root / "navsim_logs" / "mini").glob("*.pkl")):
        frames = read_log(p)
        windows = len(frames) - 14 + 1
        expected_all += windows
        expected_routed += sum(bool(frames[i + 3]["roadblock_ids"]) for i in range(windows))
        assert any(not d["roadblock_ids"] for d in frames)  # every tiny log has a route drop-out
    assert len(every) == expected_all
    assert len(routed) == expected_routed == summary["num_scenes"]
    assert set(routed.tokens) <= set(every.tokens)
    for token in routed.tokens:
        scene = routed.get_scene(token)
        assert scene.current_frame.token == token and len(scene.frames) == 14
        assert scene.current_frame.roadblock_ids
        assert scene.get_future_trajectory().poses.shape == (8, 3)
    # frames without a route carry the unknown command
    for p in sorted((root / "navsim_logs" / "mini").glob("*.pkl")):
        for d in read_log(p):
            if not d["roadblock_ids"]:
                assert int(np.argmax(d["driving_command"])) == 3


def test_metric_caches(tiny_split):
    root, _ = tiny_split
    loader = SceneLoader(root, "mini", SceneFilter(frame_interval=1))
    assert len(loader) > 0
    for token in loader.tokens:
        scene = loader.get_scene(token)
        cache = load_metric_cache(cache_path(root, scene.metadata.log_name, token))
        assert cache.token == token and cache.scene_type == "original" and cache.pdm_closed_trajectory is None
        assert cache.observation.num_steps == NUM_OBSERVATION_STEPS
        assert np.allclose(cache.human_trajectory, scene.get_future_trajectory().poses, atol=1e-5)
        assert np.allclose(cache.ego_state[:3], scene.current_frame.ego_status.ego_pose)
        assert np.allclose(cache.past_trajectory.times_s, [-1.5, -1.0, -0.5])
        types = {p.type for p in cache.map_polygons}
        assert {"roadblock", "lane"} <= types and "roadblock_connector" not in types
        road_map = RoadMap.load(root, scene.map_name)
        assert cache.metadata["map_name"] == road_map.name
        assert cache.metadata["world_seed"] == 7 and "scenario" in cache.metadata
        assert cache.metadata["speed_limit_mps"] > 0
        route_lanes = {l for b in scene.current_frame.roadblock_ids for l in road_map.roadblock(b).lane_ids}
        assert set(cache.route_lane_ids) == route_lanes
        # the ego starts on (or next to) its centerline
        d = np.min(np.linalg.norm(cache.centerline[:, :2] - cache.ego_state[:2], axis=1))
        assert d < 2.5
        # polygons are near the ego centre
        for p in cache.map_polygons:
            assert np.min(np.linalg.norm(p.polygon - cache.ego_state[:2], axis=1)) < MAP_RADIUS_M + 200
        for step in cache.red_lights:
            assert set(step) <= set(cache.route_lane_ids)
        # previous_token: the previous scene of the log, 0.5 s earlier
        prev = scene.frames[2].token
        assert cache.previous_token == (prev if prev in set(loader.tokens) else None)


def test_summary_stats(tiny_split):
    _, s = tiny_split
    assert s["num_logs"] == 2 and s["num_images"] == 4 * s["num_frames"]
    assert s["collisions"] == 0
    assert sum(s["scenario_logs"].values()) == 2
    assert [l["log_name"] for l in s["logs"]] == [log_name_of("mini", 7, i) for i in range(2)]


def test_config_validation():
    with pytest.raises(ValueError, match="min_frames"):
        WorldConfig(min_frames=10)
    with pytest.raises(ValueError, match="scenario_weights"):
        WorldConfig(scenario_weights=(("no_such", 1.0),))
