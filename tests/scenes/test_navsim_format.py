"""The NAVSIM log reader/writer and scene cutting, on hand-written minimal NAVSIM pickles."""
import os
import pickle

import numpy as np
import pytest

from scenes.dataclasses import SceneFilter, Trajectory, command_index, global_to_local
from scenes.loader import SceneLoader, cut_scenes, quaternion_yaw, yaw_to_quaternion
from scenes.navsim_io import read_jpeg, read_log, safe_load_pickle, write_jpeg, write_log


def _frame(i: int, log: str = "log_a", route=("rb_1",), x0=0.0, yaw0=0.0, speed=5.0) -> dict:
    """A minimal per-frame dict with the keys NAVSIM reads: ego moves along its heading at `speed`."""
    x = x0 + speed * 0.5 * i * np.cos(yaw0)
    y = speed * 0.5 * i * np.sin(yaw0)
    cams = {
        name: {
            "data_path": f"{log}/{name}/{i:016x}.jpg" if name in ("CAM_F0", "CAM_B0") else None,
            "sensor2lidar_rotation": np.eye(3),
            "sensor2lidar_translation": np.zeros(3),
            "cam_intrinsic": np.eye(3),
            "distortion": np.zeros(5),
        }
        for name in ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
    }
    return {
        "token": f"{i:016x}",
        "timestamp": 1_000_000 + 500_000 * i,
        "log_name": log,
        "log_token": "lt",
        "scene_name": "s",
        "scene_token": "st",
        "frame_idx": i,
        "map_location": "las_vegas",
        "roadblock_ids": list(route),
        "ego2global_translation": np.array([x, y, 0.0]),
        "ego2global_rotation": yaw_to_quaternion(yaw0),
        "ego_dynamic_state": np.array([speed, 0.0, 0.0, 0.0]),
        "driving_command": np.array([0, 1, 0, 0]),
        "traffic_lights": [(5001, i % 2 == 0)],
        "cams": cams,
        "anns": {
            "gt_boxes": np.array([[10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]]),
            "gt_names": ["vehicle"],
            "gt_velocity_3d": np.zeros((1, 3)),
            "instance_tokens": ["inst"],
            "track_tokens": ["trk"],
        },
    }


def _write_minimal_log(root, n=20, log="log_a", routes=None, **kw):
    frames = [_frame(i, log, route=(routes[i] if routes else ("rb_1",)), **kw) for i in range(n)]
    path = root / "navsim_logs" / "mini" / f"{log}.pkl"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:  # written by hand, as OpenScene would, not through our writer
        pickle.dump(frames, f)
    return frames


def test_reader_on_hand_written_pickle(tmp_path):
    frames = _write_minimal_log(tmp_path, x0=100.0, yaw0=0.3)
    loader = SceneLoader(tmp_path, "mini")
    # non-overlapping windows of 14 frames: only one full window in 20 frames
    assert loader.tokens == [frames[3]["token"]]
    scene = loader.get_scene(frames[3]["token"])
    assert scene.map_name == "us-nv-las-vegas-strip"  # NAVSIM's alias
    assert scene.metadata.initial_token == frames[3]["token"]
    fut = scene.get_future_trajectory()
    assert isinstance(fut, Trajectory) and fut.poses.shape == (8, 3)
    # straight line at 5 m/s along the current heading: x = 2.5 m per frame ahead, y = 0, heading 0
    np.testing.assert_allclose(fut.poses[:, 0], 2.5 * np.arange(1, 9), atol=1e-4)
    np.testing.assert_allclose(fut.poses[:, 1:], 0.0, atol=1e-4)
    agent = scene.get_agent_input()
    assert len(agent.ego_statuses) == 4
    np.testing.assert_allclose(agent.current.ego_pose, 0.0, atol=1e-9)
    np.testing.assert_allclose(agent.ego_statuses[0].ego_pose[0], -7.5, atol=1e-9)
    assert agent.current.command == 1
    np.testing.assert_allclose(agent.current.as_vector(), [5, 0, 0, 0])


def test_scene_cutting_interval_and_route_filter(tmp_path):
    routes = [("rb",)] * 20
    routes[5] = ()  # the current frame of the window starting at 2 has no route
    frames = _write_minimal_log(tmp_path, routes=routes)
    windows = cut_scenes(frames, SceneFilter(frame_interval=1))
    starts = [i for i, _ in windows]
    assert starts == [0, 1, 3, 4, 5, 6]  # 7 full windows (0..6), the one at 2 dropped by has_route
    assert len(cut_scenes(frames, SceneFilter(frame_interval=1, has_route=False))) == 7
    tok = frames[6]["token"]
    only = cut_scenes(frames, SceneFilter(frame_interval=1, tokens=(tok,)))
    assert [w[3]["token"] for _, w in only] == [tok]
    loader = SceneLoader(tmp_path, "mini", SceneFilter(frame_interval=1, max_scenes=2))
    assert len(loader) == 2


def test_write_read_round_trip(tmp_path):
    frames = [_frame(i) for i in range(16)]
    write_log(tmp_path, "mini", "log_a", frames)
    back = read_log(tmp_path / "navsim_logs" / "mini" / "log_a.pkl")
    assert len(back) == len(frames)
    for a, b in zip(frames, back):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], np.ndarray):
                np.testing.assert_array_equal(a[k], b[k])
        assert a["anns"]["gt_names"] == b["anns"]["gt_names"]
    s1 = SceneLoader(tmp_path, "mini").get_scene(frames[3]["token"])
    np.testing.assert_allclose(s1.get_future_trajectory().poses[:, 0], 2.5 * np.arange(1, 9), atol=1e-4)
    assert s1.current_frame.traffic_lights == ((5001, False),)


def test_jpeg_round_trip_and_camera_loading(tmp_path):
    frames = _write_minimal_log(tmp_path)
    img = np.zeros((36, 64, 3), np.uint8)
    img[:, :32] = (200, 30, 30)
    for name in ("CAM_F0", "CAM_B0"):
        write_jpeg(tmp_path / "sensor_blobs" / "mini" / frames[3]["cams"][name]["data_path"], img)
    scene = SceneLoader(tmp_path, "mini").get_scene(frames[3]["token"], camera_names=("CAM_F0",))
    got = scene.current_frame.cameras["CAM_F0"].image
    assert got.shape == img.shape and got.dtype == np.uint8
    assert np.abs(got.astype(int) - img.astype(int)).mean() < 4  # RGB order kept, JPEG loss small
    with pytest.raises(FileNotFoundError, match="no image for CAM_L0"):
        SceneLoader(tmp_path, "mini").get_scene(frames[3]["token"], camera_names=("CAM_L0",))


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch /tmp/drivever_pwned",))


def test_malicious_pickle_runs_nothing(tmp_path):
    marker = "/tmp/drivever_pwned"
    if os.path.exists(marker):
        os.unlink(marker)
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps([{"token": _Evil()}]))
    with pytest.raises(ValueError, match="not allowed"):
        safe_load_pickle(path)
    assert not os.path.exists(marker)


def test_bad_paths_and_corrupt_files_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no NAVSIM logs folder"):
        SceneLoader(tmp_path, "nosuch")
    missing = tmp_path / "x.pkl"
    with pytest.raises(FileNotFoundError, match="x.pkl"):
        read_log(missing)
    bad = tmp_path / "navsim_logs" / "mini" / "broken.pkl"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(pickle.dumps([_frame(0)])[:50])
    with pytest.raises(ValueError, match="broken.pkl"):
        read_log(bad)
    wrong = tmp_path / "wrong.pkl"
    wrong.write_bytes(pickle.dumps({"not": "a list"}))
    with pytest.raises(ValueError, match="expected a list"):
        read_log(wrong)
    nokeys = tmp_path / "nokeys.pkl"
    nokeys.write_bytes(pickle.dumps([{"token": "a"}]))
    with pytest.raises(ValueError, match="lacks keys"):
        read_log(nokeys)
    (tmp_path / "img.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(ValueError, match="img.jpg"):
        read_jpeg(tmp_path / "img.jpg")
    with pytest.raises(ValueError, match="broken.pkl"):
        SceneLoader(tmp_path, "mini")
    bad.unlink()
    _write_minimal_log(tmp_path)
    with pytest.raises(ValueError, match="token 'nope'"):
        SceneLoader(tmp_path, "mini").get_scene("nope")


def test_quaternion_and_frames():
    for yaw in (-3.1, -1.0, 0.0, 0.7, 3.1):
        assert quaternion_yaw(yaw_to_quaternion(yaw)) == pytest.approx(yaw)
    local = global_to_local(np.array([[1.0, 1.0, np.pi / 2]]), np.array([1.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(local, [[1.0, 0.0, 0.0]], atol=1e-12)


def test_command_validation():
    assert command_index(2) == 2
    assert command_index(np.array([0, 0, 0, 1])) == 3
    for bad in (4, -1, np.array([1, 1, 0, 0]), np.array([0.5, 0.5, 0, 0]), np.array([1, 0, 0])):
        with pytest.raises(ValueError, match="driving command"):
            command_index(bad)


def test_trajectory_validation():
    with pytest.raises(ValueError, match="shape"):
        Trajectory(np.zeros((7, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        Trajectory(np.full((8, 3), np.nan))
