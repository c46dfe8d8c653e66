"""scenes/camera_projection.py against the synthetic renderer's camera model and OpenCV.

The calibration under test is always the one a log stores (`cams[CAM_X]` as the world's log writer writes it,
pickled and read back), never the renderer's `CameraModel` itself."""
import math

import cv2
import numpy as np
import pytest

from scenes.camera_projection import (NEAR_M, CameraCalibration, ground_points, project_polyline,
                                      visible_points)
from scenes.navsim_io import portable_pickle_dumps, safe_load_pickle
from scenes.render import RenderWorld, Surface, default_rig, global_to_camera, render_camera
from scenes.render.renderer import SURFACE_COLORS
from scenes.world.log_writer import camera_entries

EGO_POSE = (12.3, -4.1, 0.7)  # global rear-axle pose (x, y, heading) of the renders
# nuPlan-like Caltech / OpenCV coefficients (k1, k2, p1, p2, k3): strong barrel distortion
NUPLAN_LIKE_DISTORTION = np.array([-0.356, 0.172, -0.00213, 0.000464, -0.0549])


def stored_calibrations(rig, tmp_path) -> dict[str, CameraCalibration]:
    """The rig's calibration as a log stores it: the log writer's `cams` dict, pickled and read back."""
    path = tmp_path / "cams.pkl"
    path.write_bytes(portable_pickle_dumps(camera_entries(rig, "log", "token")))
    cams = safe_load_pickle(path)
    return {c.name: CameraCalibration.from_navsim(cams[c.name]) for c in rig}


def ego_to_global(xy: np.ndarray) -> np.ndarray:
    x0, y0, h = EGO_POSE
    c, s = math.cos(h), math.sin(h)
    return np.column_stack([x0 + c * xy[:, 0] - s * xy[:, 1], y0 + s * xy[:, 0] + c * xy[:, 1]])


def polygon_centroid(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def camera_yaw(camera) -> float:
    forward = camera.rotation[:, 2]
    return math.atan2(forward[1], forward[0])


@pytest.mark.parametrize("size", [(640, 360), (1920, 1080)])
def test_a_ground_patch_the_renderer_draws_projects_where_it_is_drawn(size, tmp_path):
    """Per camera: a 0.8 m square on the ground, rendered; the centroid of its pixels is the centroid of the square's
    corners as projected with the stored calibration, within half a pixel (the rasteriser's fixed-point vertices and
    its edge rule leave up to 0.4 px), and its pixel count is the projected area plus at most its perimeter
    (cv2.fillPoly fills the pixels its edges touch)."""
    rig = default_rig(*size)
    stored = stored_calibrations(rig, tmp_path)
    colour = np.array(SURFACE_COLORS["sidewalk"], dtype=np.uint8)
    checked = 0
    for camera in rig:
        yaw = camera_yaw(camera)
        for dist, lateral in ((9.0, 0.0), (14.0, 2.0), (22.0, -3.0)):
            centre = camera.translation[:2] + dist * np.array([math.cos(yaw), math.sin(yaw)]) \
                + lateral * np.array([-math.sin(yaw), math.cos(yaw)])
            half = 0.4
            square = centre + np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
            world = RenderWorld(surfaces=(Surface(ego_to_global(square), "sidewalk"),))
            img = render_camera(world, EGO_POSE, camera)
            vs, us = np.nonzero(np.all(img == colour, axis=-1))
            assert len(us) > 30, (camera.name, dist, lateral)
            uv, visible = visible_points(stored[camera.name], ground_points(square), camera.width, camera.height)
            assert visible.all()
            want = polygon_centroid(uv)
            got = np.array([us.mean(), vs.mean()])
            assert np.abs(got - want).max() < 0.5, (camera.name, dist, lateral, got, want)
            x, y = uv[:, 0], uv[:, 1]
            area = abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) / 2.0
            perimeter = np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1).sum()
            assert area <= len(us) <= area + perimeter, (camera.name, dist, lateral, len(us), area, perimeter)
            checked += 1
    assert checked == 3 * len(rig)


def test_projection_is_the_renderers_camera_transform(tmp_path):
    """Ground points the renderer's own transform (global -> camera, pinhole as in its rasteriser) puts at pixel
    (u, v) project to (u, v) from the stored calibration, for every camera."""
    rng = np.random.default_rng(7)
    rig = default_rig(640, 360)
    stored = stored_calibrations(rig, tmp_path)
    ego_xy = rng.uniform(-40.0, 40.0, size=(500, 2))
    pts_global = np.column_stack([ego_to_global(ego_xy), np.zeros(len(ego_xy))])
    for camera in rig:
        a, b, _ = global_to_camera(EGO_POSE, camera)
        pc = pts_global @ a.T + b
        front = pc[:, 2] >= NEAR_M
        want = np.column_stack([camera.fx * pc[:, 0] / pc[:, 2] + camera.cx,
                                camera.fy * pc[:, 1] / pc[:, 2] + camera.cy])
        uv, depth = stored[camera.name].project(ground_points(ego_xy))
        assert front.sum() > 100
        np.testing.assert_allclose(depth, pc[:, 2], atol=1e-9)
        np.testing.assert_allclose(uv[front], want[front], atol=1e-6)
        assert np.isnan(uv[~front]).all()
        np.testing.assert_allclose(uv[front], camera.project(ground_points(ego_xy))[front], atol=1e-6)


def test_distortion_is_opencvs(tmp_path):
    """With nuPlan-like coefficients the projection is cv2.projectPoints' (the Caltech model OpenCV implements)."""
    rng = np.random.default_rng(3)
    camera = default_rig(1920, 1080)[0]
    cal = CameraCalibration(camera.intrinsic, camera.rotation, camera.translation, NUPLAN_LIKE_DISTORTION)
    ego_xy = np.column_stack([rng.uniform(6.0, 60.0, 300), rng.uniform(-20.0, 20.0, 300)])
    pts = ground_points(ego_xy)
    uv, _ = cal.project(pts)
    rvec, _ = cv2.Rodrigues(camera.rotation.T)
    tvec = -camera.rotation.T @ camera.translation
    want, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, camera.intrinsic, NUPLAN_LIKE_DISTORTION)
    np.testing.assert_allclose(uv, want.reshape(-1, 2), atol=1e-6)


def test_points_behind_the_camera_are_dropped(tmp_path):
    rig = default_rig(640, 360)
    stored = stored_calibrations(rig, tmp_path)
    front, back = stored["CAM_F0"], stored["CAM_B0"]
    behind = ground_points(np.array([[-5.0, 0.0], [-30.0, 2.0], [0.0, 0.0], [1.7, 0.0]]))  # rear axle: under the car
    uv, seen = visible_points(front, behind, 640, 360)
    assert not seen.any() and np.isnan(uv).all()
    assert project_polyline(front, behind[:2], 640, 360) == []
    ahead = ground_points(np.array([[0.0, 0.0], [10.0, 0.0], [30.0, 0.0]]))
    assert project_polyline(back, ahead, 640, 360) == []  # the back camera sees none of a forward trajectory
    pieces = project_polyline(front, ahead, 640, 360)
    assert len(pieces) == 1
    piece = pieces[0]
    # starts where the ground leaves the image's bottom edge (the rear axle is behind the camera), ends at 30 m
    assert piece[0, 1] == pytest.approx(359.5) and piece[0, 0] == pytest.approx(319.5)
    np.testing.assert_allclose(piece[-1], front.project(ahead[2:])[0][0], atol=1e-9)
    assert len(piece) == 3  # the visible start, the 10 m pose, the 30 m pose


def _check_clipped(cal: CameraCalibration, polyline: np.ndarray, width: int, height: int) -> int:
    """The pieces lie in the image and cover every densely sampled visible point of the polyline (within 0.5 px);
    returns how many samples were visible."""
    pieces = project_polyline(cal, polyline, width, height)
    for piece in pieces:
        assert np.all(piece[:, 0] >= -0.5 - 1e-9) and np.all(piece[:, 0] <= width - 0.5 + 1e-9)
        assert np.all(piece[:, 1] >= -0.5 - 1e-9) and np.all(piece[:, 1] <= height - 0.5 + 1e-9)
    t = np.linspace(0.0, 1.0, 400)[:, None]
    samples = np.concatenate([a + t * (b - a) for a, b in zip(polyline[:-1], polyline[1:])])
    uv, seen = visible_points(cal, samples, width, height)
    if not seen.any():
        assert pieces == []
        return 0
    segs = np.concatenate([np.stack([p[:-1], p[1:]], axis=1) for p in pieces])  # (S, 2, 2)
    a, d = segs[:, 0], segs[:, 1] - segs[:, 0]
    q = uv[seen][:, None, :] - a[None]
    s = np.clip(np.einsum("qsk,sk->qs", q, d) / np.maximum(np.einsum("sk,sk->s", d, d), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(q - s[..., None] * d[None], axis=-1).min(axis=1)
    assert dist.max() < 0.5, dist.max()
    return int(seen.sum())


@pytest.mark.parametrize("distortion", [None, NUPLAN_LIKE_DISTORTION])
def test_polylines_are_clipped_at_the_border_and_the_near_plane(distortion):
    """Random ground polylines through and around each camera's view, some passing behind the camera (where a plain
    perspective divide would mirror them into the image)."""
    rng = np.random.default_rng(11)
    width, height = 640, 360
    visible = 0
    for camera in default_rig(width, height):
        cal = CameraCalibration(camera.intrinsic, camera.rotation, camera.translation, distortion)
        for _ in range(25):
            xy = rng.uniform(-40.0, 40.0, size=(rng.integers(2, 7), 2))
            visible += _check_clipped(cal, ground_points(xy), width, height)
    assert visible > 1000


def test_a_segment_behind_the_camera_is_not_mirrored_into_the_image():
    camera = default_rig(640, 360)[0]
    cal = CameraCalibration(camera.intrinsic, camera.rotation, camera.translation, None)
    # from 20 m ahead to 30 m behind: a naive divide maps the far-behind point into the image (upside down)
    line = ground_points(np.array([[20.0, 1.0], [-30.0, -1.0]]))
    naive = camera.intrinsic @ cal.ego_to_camera(line[1])
    assert 0 <= naive[0] / naive[2] < 640 and 0 <= naive[1] / naive[2] < 360
    (piece,) = project_polyline(cal, line, 640, 360)
    assert piece[-1, 1] == pytest.approx(359.5)  # leaves through the bottom edge, towards the car
    np.testing.assert_allclose(piece[0], cal.project(line[:1])[0][0], atol=1e-9)


def test_bad_calibrations_and_points_raise():
    camera = default_rig(64, 36)[0]
    with pytest.raises(ValueError, match="proper rotation"):
        CameraCalibration(camera.intrinsic, np.diag([1.0, 1.0, -1.0]), camera.translation, None)
    with pytest.raises(ValueError, match="intrinsic"):
        CameraCalibration(np.eye(3) * [0.0, 1.0, 1.0], camera.rotation, camera.translation, None)
    with pytest.raises(ValueError, match="lacks intrinsic"):
        CameraCalibration.from_navsim({"sensor2lidar_rotation": camera.rotation,
                                       "sensor2lidar_translation": camera.translation})
    with pytest.raises(ValueError, match="translation must have shape"):
        CameraCalibration(camera.intrinsic, camera.rotation, np.zeros(2), None)
    cal = CameraCalibration(camera.intrinsic, camera.rotation, camera.translation, np.zeros(5))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        project_polyline(cal, np.zeros((3, 2)), 64, 36)
    with pytest.raises(ValueError, match="finite"):
        project_polyline(cal, np.full((2, 3), np.nan), 64, 36)
    with pytest.raises(ValueError, match="width must be a positive int"):
        project_polyline(cal, np.zeros((2, 3)), 0, 36)


def test_show_draws_the_projected_trajectories():
    """`drivever show`'s camera panels (scenes/visualize.py) plot exactly the projected visible pieces, in the
    trajectory's colour, and the visible poses as markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenes.visualize import draw_camera_trajectories

    camera = default_rig(640, 360)[0]
    cal = CameraCalibration(camera.intrinsic, camera.rotation, camera.translation, None)
    poses = np.column_stack([np.arange(1, 9) * 5.0, np.linspace(0.0, 6.0, 8), np.zeros(8)])
    fig, ax = plt.subplots()
    try:
        ax.imshow(np.zeros((360, 640, 3), np.uint8))
        draw_camera_trajectories(ax, cal, 640, 360, {"human": (poses, "g-o")})
        lines = [ln for ln in ax.lines if ln.get_linestyle() != "None"]
        markers = [ln for ln in ax.lines if ln.get_linestyle() == "None"]
        want = project_polyline(cal, ground_points(np.vstack([[0.0, 0.0], poses[:, :2]])), 640, 360)
        assert len(lines) == len(want) == 1 and lines[0].get_marker() == "None" and lines[0].get_color() == "g"
        np.testing.assert_allclose(np.column_stack(lines[0].get_data()), want[0])
        uv, seen = visible_points(cal, ground_points(poses), 640, 360)
        assert seen.sum() >= 6
        np.testing.assert_allclose(np.column_stack(markers[0].get_data()), uv[seen])
        assert ax.get_xlim() == (-0.5, 639.5) and ax.get_ylim() == (359.5, -0.5)
    finally:
        plt.close(fig)
