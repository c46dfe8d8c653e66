"""Tests of the camera rig and the OpenCV renderer of the synthetic world."""
from __future__ import annotations

import math

import numpy as np
import pytest

from scenes.render import (
    CAMERA_NAMES,
    Box,
    CameraModel,
    Marking,
    RenderSettings,
    RenderWorld,
    Surface,
    TrafficLight,
    default_rig,
    global_to_camera,
    prepare_world,
    render_camera,
    render_rig,
)
from scenes.render.renderer import LAMP_LIT, SURFACE_COLORS

W, H = 320, 180  # small images keep the tests fast; the intrinsics scale with the size


@pytest.fixture(scope="module")
def rig():
    return {cam.name: cam for cam in default_rig(W, H)}


def rect(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def color_mask(img, color, tol=0):
    return np.all(np.abs(img.astype(int) - np.array(color)) <= tol, axis=-1)


def reddish(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 90) & (g < 50) & (b < 50)


def bluish(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (b > 90) & (r < 50) & (g < 50)


def ray_ground_points(camera: CameraModel, ego_pose):
    """For every pixel centre: hits the ground (z = 0) in front of the camera, and where (global x, y), camera z."""
    a, _, centre = global_to_camera(ego_pose, camera)
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    d_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones(u.shape)], axis=-1)
    d = d_cam @ a  # camera -> global direction (A is a rotation), scaled so that camera z = 1
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -centre[2] / d[..., 2]  # = camera z of the hit point
    hits = d[..., 2] < 0
    xy = centre[:2] + np.where(hits, t, 0.0)[..., None] * d[..., :2]
    return hits, xy, t


def inside_convex(poly, xy):
    """Points (..., 2) strictly inside a convex polygon given counter-clockwise."""
    inside = np.ones(xy.shape[:-1], dtype=bool)
    for p, q in zip(poly, np.roll(poly, -1, axis=0)):
        edge = q - p
        inside &= edge[0] * (xy[..., 1] - p[1]) - edge[1] * (xy[..., 0] - p[0]) > 0
    return inside


def sky_mask(camera: CameraModel):
    """Pixels whose ray points above the horizon by more than one pixel."""
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    d_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones(u.shape)], axis=-1)
    z_ego = d_cam @ camera.rotation[2]
    return z_ego > 1.5 / camera.fy


# ----------------------------------------------------------------------------------------------- camera rig
def test_rig_names_order_and_mounting():
    cams = default_rig()
    assert tuple(c.name for c in cams) == CAMERA_NAMES == ("CAM_F0", "CAM_L0", "CAM_R0", "CAM_B0")
    yaws = []
    for cam in cams:
        assert (cam.width, cam.height) == (640, 360)
        assert 1.5 <= cam.translation[2] <= 1.9
        assert cam.fx == pytest.approx(0.805 * 640, rel=0.01) and cam.fy == pytest.approx(cam.fx)
        assert 60.0 < cam.hfov_deg < 68.0
        forward = cam.rotation[:, 2]  # optical axis in the ego frame
        assert -0.1 < forward[2] < 0.0  # slight downward pitch
        yaws.append(math.degrees(math.atan2(forward[1], forward[0])))
        # camera x (right) is horizontal: no roll
        assert abs(cam.rotation[2, 0]) < 1e-12
    assert yaws[0] == pytest.approx(0.0, abs=1e-9)
    assert 45.0 <= yaws[1] <= 65.0 and -65.0 <= yaws[2] <= -45.0
    assert abs(abs(yaws[3]) - 180.0) < 1e-6


def test_intrinsics_scale_with_size():
    small, big = default_rig(320, 180)[0], default_rig(1920, 1080)[0]
    assert big.fx == pytest.approx(1545.0, rel=0.001)
    assert big.fx / 1920 == pytest.approx(small.fx / 320)
    assert small.cx == pytest.approx((320 - 1) / 2) and small.cy == pytest.approx((180 - 1) / 2)
    assert np.allclose(big.translation, small.translation) and np.allclose(big.rotation, small.rotation)
    resized = small.resized(1920, 1080)
    for attr in ("width", "height", "fx", "fy", "cx", "cy"):
        assert getattr(resized, attr) == pytest.approx(getattr(big, attr))


@pytest.mark.parametrize("size", [(0, 360), (640, 0), (-640, 360), (640.0, 360), (640, 360.5), ("640", 360),
                                  (True, 360), (640, None)])
def test_bad_image_sizes_raise(size):
    with pytest.raises(ValueError):
        default_rig(*size)


def test_bad_camera_model_raises():
    cam = default_rig()[0]
    with pytest.raises(ValueError):
        CameraModel("X", 640, 360, -1.0, 500.0, 320.0, 180.0, cam.translation, cam.rotation)
    with pytest.raises(ValueError):
        CameraModel("X", 640, 360, 500.0, 500.0, 320.0, 180.0, cam.translation, 2.0 * cam.rotation)
    with pytest.raises(ValueError):
        CameraModel("X", 640, 360, 500.0, 500.0, 320.0, 180.0, cam.translation[:2], cam.rotation)


def test_projection_matches_pinhole(rig):
    cam = rig["CAM_L0"]
    p = np.array([[9.0, 7.0, 0.4], [5.0, 11.0, 2.5]])
    uv, depth = cam.project(p, return_depth=True)
    for k in range(len(p)):
        pc = cam.rotation.T @ (p[k] - cam.translation)
        assert depth[k] == pytest.approx(pc[2])
        assert uv[k, 0] == pytest.approx(cam.fx * pc[0] / pc[2] + cam.cx)
        assert uv[k, 1] == pytest.approx(cam.fy * pc[1] / pc[2] + cam.cy)
        # the same with K from the NAVSIM calibration
        hom = cam.navsim_calibration()["cam_intrinsic"] @ pc
        assert np.allclose(uv[k], hom[:2] / hom[2])
    # a point on the optical axis lands on the principal point; a point behind the camera gives NaN
    on_axis = cam.translation + 10.0 * cam.rotation[:, 2]
    behind = cam.translation - 10.0 * cam.rotation[:, 2]
    uv = cam.project(np.stack([on_axis, behind]))
    assert np.allclose(uv[0], [cam.cx, cam.cy])
    assert np.all(np.isnan(uv[1]))
    assert np.allclose(cam.camera_to_ego(cam.ego_to_camera(p)), p)


def test_front_camera_axes(rig):
    cam = rig["CAM_F0"]
    centre = cam.translation
    uv = cam.project(np.array([centre + [10, 0, 0], centre + [10, 2, 0], centre + [10, 0, 2]]))
    assert uv[1, 0] < uv[0, 0]  # ego left -> image left
    assert uv[2, 1] < uv[0, 1]  # ego up -> image up


def test_navsim_calibration_shapes(rig):
    for cam in rig.values():
        calib = cam.navsim_calibration()
        assert set(calib) == {"sensor2lidar_rotation", "sensor2lidar_translation", "cam_intrinsic", "distortion"}
        assert calib["sensor2lidar_rotation"].shape == (3, 3)
        assert calib["sensor2lidar_translation"].shape == (3,)
        assert calib["cam_intrinsic"].shape == (3, 3)
        assert calib["distortion"].shape == (5,) and not calib["distortion"].any()
        rot = calib["sensor2lidar_rotation"]
        assert np.allclose(rot @ rot.T, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
        k = calib["cam_intrinsic"]
        assert k[0, 0] == cam.fx and k[1, 1] == cam.fy and k[0, 2] == cam.cx and k[1, 2] == cam.cy and k[2, 2] == 1
        # NAVSIM maps camera points to the lidar (= ego) frame with p = R p_cam + t
        p_cam = np.array([0.3, -0.2, 7.0])
        assert np.allclose(rot @ p_cam + calib["sensor2lidar_translation"], cam.camera_to_ego(p_cam))
        # the returned arrays are copies
        calib["sensor2lidar_translation"][0] = 99.0
        assert cam.translation[0] != 99.0


def test_camera_arrays_are_read_only(rig):
    cam = rig["CAM_F0"]
    with pytest.raises(ValueError):
        cam.translation[0] = 1.0


# ----------------------------------------------------------------------------------------------- renderer
def cameras_with(rig, world, pose, predicate, min_pixels=20):
    images = render_rig(world, pose, rig.values())
    return {name for name, img in images.items() if predicate(img).sum() >= min_pixels}, images


@pytest.mark.parametrize("heading", [0.0, 2.1])
def test_box_ahead_behind_left(rig, heading):
    x0, y0 = 100.0, -40.0
    c, s = math.cos(heading), math.sin(heading)

    def at(fwd, left):
        return x0 + c * fwd - s * left, y0 + s * fwd + c * left

    def box(fwd, left):
        bx, by = at(fwd, left)
        return Box(bx, by, heading + 0.3, 4.5, 1.9, 1.6, "generic_object", (230, 10, 10))

    pose = (x0, y0, heading)
    seen, images = cameras_with(rig, RenderWorld(boxes=(box(15.0, 0.0),)), pose, reddish)
    assert seen == {"CAM_F0"}
    # near the image centre: the box's columns straddle the centre column, below the horizon
    mask = reddish(images["CAM_F0"])
    cols = np.nonzero(mask.any(axis=0))[0]
    rows = np.nonzero(mask.any(axis=1))[0]
    assert cols.min() < W / 2 < cols.max() and cols.max() - cols.min() < W / 3
    assert H / 3 < rows.mean() < H

    seen, _ = cameras_with(rig, RenderWorld(boxes=(box(-15.0, 0.0),)), pose, reddish)
    assert seen == {"CAM_B0"}
    seen, _ = cameras_with(rig, RenderWorld(boxes=(box(8.5, 10.0),)), pose, reddish)
    assert seen == {"CAM_L0"}
    seen, _ = cameras_with(rig, RenderWorld(boxes=(box(8.5, -10.0),)), pose, reddish)
    assert seen == {"CAM_R0"}


def test_far_objects_are_culled(rig):
    world = RenderWorld(boxes=(Box(130.0, 0.0, 0.0, 12.0, 12.0, 12.0, "generic_object", (230, 10, 10)),))
    assert not reddish(render_camera(world, (0.0, 0.0, 0.0), rig["CAM_F0"])).any()
    near = RenderWorld(boxes=(Box(100.0, 0.0, 0.0, 12.0, 12.0, 12.0, "generic_object", (230, 10, 10)),))
    assert reddish(render_camera(near, (0.0, 0.0, 0.0), rig["CAM_F0"])).sum() > 20


def test_occlusion_near_box_covers_far_box(rig):
    cam = rig["CAM_F0"]
    near = Box(10.0, 0.0, 0.0, 2.0, 2.0, 1.5, "generic_object", (20, 20, 230))
    far = Box(25.0, 0.5, 0.0, 3.0, 8.0, 4.0, "generic_object", (230, 20, 20))
    # pixel of the centre of the near box's back face
    u, v = np.round(cam.project(np.array([[9.0, 0.0, 0.75]]))[0]).astype(int)
    results = []
    for boxes in ((near, far), (far, near)):
        img = render_camera(RenderWorld(boxes=boxes), (0.0, 0.0, 0.0), cam)
        patch = img[v - 2:v + 3, u - 2:u + 3]
        assert bluish(patch).all()
        assert reddish(img).sum() > 50  # the far box still shows around the near one
        assert not (reddish(img) & bluish(img)).any()
        results.append(img)
    assert np.array_equal(results[0], results[1])


def test_road_crossing_the_near_plane(rig):
    cam = rig["CAM_F0"]
    road = SURFACE_COLORS["road"]
    # a straight road from 150 m behind to 300 m ahead, and a diagonal one passing behind the camera
    world = RenderWorld(surfaces=(Surface(rect(-150.0, -6.0, 300.0, 6.0), "road"),))
    img = render_camera(world, (0.0, 0.0, 0.0), cam)
    mask = color_mask(img, road)
    assert mask[-H // 4:, W // 2 - W // 8:W // 2 + W // 8].all()  # bottom centre is road
    assert not (mask & sky_mask(cam)).any()  # nothing in the sky
    # road edges where the geometry says: inside at |y| = 5 m, outside at |y| = 7 m (20 to 60 m ahead)
    for x in (20.0, 30.0, 60.0):
        for y, expected in ((5.0, True), (-5.0, True), (7.0, False), (-7.0, False)):
            u, v = np.round(cam.project(np.array([[x, y, 0.0]]))[0]).astype(int)
            assert 0 <= u < W and 0 <= v < H
            assert mask[v, u] == expected, (x, y)
    # every camera sees road at its bottom-centre where the road passes under it, and never in the sky
    images = render_rig(world, (0.0, 0.0, 0.0), rig.values())
    for name in ("CAM_F0", "CAM_B0"):
        m = color_mask(images[name], road)
        assert m[-5:, W // 2 - 5:W // 2 + 5].all()
    for name, camera in rig.items():
        assert not (color_mask(images[name], road) & sky_mask(camera)).any()


@pytest.mark.parametrize("seed", range(6))
def test_ground_polygons_match_ray_casting(rig, seed):
    """Rendered convex ground polygons (which may surround or pass behind the camera) match per-pixel ray casting
    up to the rasteriser's edge pixels."""
    rng = np.random.default_rng(seed)
    pose = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi))
    k = int(rng.integers(3, 7))
    angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, k))
    centre = np.array(pose[:2]) + rng.uniform(-15.0, 15.0, 2)
    # a convex polygon: points on a circle, around (or near) the ego, so it crosses the near plane of some cameras
    poly = centre + rng.uniform(20.0, 200.0) * np.column_stack([np.cos(angles), np.sin(angles)])
    world = RenderWorld(surfaces=(Surface(poly, "road"),))
    images = render_rig(world, pose, rig.values())
    for name, cam in rig.items():
        hits, xy, depth = ray_ground_points(cam, pose)
        expected = hits & inside_convex(poly, xy) & (depth < 400.0)
        got = color_mask(images[name], SURFACE_COLORS["road"])
        # compare within 60 m of the camera, away from polygon edges (2 px band)
        near = hits & (depth < 60.0)
        edge = np.zeros_like(expected)
        for dy in range(-2, 3):
            for dx in range(-2, 3):
                edge |= np.roll(np.roll(expected, dy, axis=0), dx, axis=1) != expected
        wrong = (got != expected) & near & ~edge
        assert wrong.sum() == 0, (name, int(wrong.sum()))


def test_markings_are_drawn_on_the_road(rig):
    cam = rig["CAM_F0"]
    xs = np.linspace(-50.0, 200.0, 126)
    world = RenderWorld(
        surfaces=(Surface(rect(-50.0, -7.0, 200.0, 7.0), "road"),),
        markings=(Marking(np.column_stack([xs, np.full_like(xs, 0.1)]), "solid_yellow"),
                  Marking(np.column_stack([xs, np.full_like(xs, -3.5)]), "dashed_white"),
                  Marking(np.array([[30.0, -7.0], [30.0, 0.0]]), "stop_line")))
    img = render_camera(world, (0.0, -1.75, 0.0), cam)
    yellow = color_mask(img, (222, 180, 40), tol=40)
    assert yellow.sum() > 50
    assert np.nonzero(yellow.any(axis=0))[0].mean() < W / 2  # the centre line is on the left
    white = color_mask(img, (228, 228, 222), tol=20)
    assert white.sum() > 30
    assert not ((yellow | white) & sky_mask(cam)).any()
    # the dashed line (1.75 m to the right) alternates dashes and gaps along its length
    ego_points = np.array([[x, -3.5 + 1.75, 0.0] for x in np.arange(10.0, 40.0, 0.5)])
    uv = np.round(cam.project(ego_points)).astype(int)
    assert np.all(uv[:, 0] > W / 2) and cam.in_image(uv).all()
    on_line = white[uv[:, 1], uv[:, 0]]
    assert on_line.any() and not on_line.all()
    assert np.count_nonzero(np.diff(on_line.astype(int)) == 1) >= 1  # at least one gap followed by a dash


@pytest.mark.parametrize("state", ["red", "yellow", "green"])
def test_traffic_light_shows_its_state(rig, state):
    cam = rig["CAM_F0"]
    light = TrafficLight(18.0, -3.0, math.pi, state)  # ahead, facing the ego
    img = render_camera(RenderWorld(lights=(light,)), (0.0, 0.0, 0.0), cam)
    counts = {s: int(color_mask(img, LAMP_LIT[s], tol=12).sum()) for s in LAMP_LIT}
    assert counts[state] >= 6
    assert all(counts[s] == 0 for s in counts if s != state)
    # seen from behind (the light faces away) no lamp shows
    back = render_camera(RenderWorld(lights=(TrafficLight(18.0, -3.0, 0.0, state),)), (0.0, 0.0, 0.0), cam)
    assert color_mask(back, LAMP_LIT[state], tol=12).sum() == 0
    assert color_mask(back, (34, 34, 36), tol=25).sum() > 0  # but the housing does


def test_box_shading_top_lighter_than_sides(rig):
    cam = rig["CAM_F0"]
    box = Box(8.0, 0.0, 0.0, 3.0, 3.0, 1.0, "generic_object", (200, 200, 200))
    img = render_camera(RenderWorld(boxes=(box,)), (0.0, 0.0, 0.0), cam)
    u_top, v_top = np.round(cam.project(np.array([[8.0, 0.0, 1.0]]))[0]).astype(int)
    u_side, v_side = np.round(cam.project(np.array([[6.5, 0.0, 0.5]]))[0]).astype(int)
    assert int(img[v_top, u_top].sum()) > int(img[v_side, u_side].sum())


def test_box_passing_beside_the_camera(rig):
    """A long truck alongside the ego crosses the near planes of several cameras without smearing."""
    truck = Box(1.0, 3.0, 0.0, 14.0, 2.5, 3.5, "vehicle", (230, 10, 10))
    images = render_rig(RenderWorld(boxes=(truck,)), (0.0, 0.0, 0.0), rig.values())
    assert reddish(images["CAM_L0"]).sum() > 0.2 * W * H
    assert reddish(images["CAM_F0"]).any() and reddish(images["CAM_B0"]).any()
    assert not reddish(images["CAM_R0"]).any()
    for name in ("CAM_F0", "CAM_B0"):  # the truck is on the left of the front camera and the right of the back one
        cols = np.nonzero(reddish(images[name]).any(axis=0))[0]
        assert (cols.max() < W / 2) if name == "CAM_F0" else (cols.min() > W / 2)


def test_output_and_determinism(rig):
    xs = np.linspace(0.0, 100.0, 30)
    world = RenderWorld(
        surfaces=(Surface(rect(-30.0, -7.0, 100.0, 7.0), "road"), Surface(rect(-30.0, 7.0, 100.0, 10.0), "sidewalk")),
        markings=(Marking(np.column_stack([xs, np.zeros_like(xs)]), "dashed_white"),),
        boxes=(Box(12.0, 3.0, 0.2, 4.6, 1.9, 1.5, "vehicle", (40, 90, 200)),
               Box(9.0, -8.0, 0.0, 0.5, 0.6, 1.8, "pedestrian", (180, 40, 40)),
               Box(7.0, -5.5, 0.0, 0.4, 0.4, 0.7, "traffic_cone", (250, 110, 20))),
        lights=(TrafficLight(30.0, -9.0, math.pi, "red"),))
    pose = (1.0, -2.0, 0.1)
    first = render_rig(world, pose, rig.values())
    assert list(first) == list(CAMERA_NAMES)
    for img in first.values():
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
    again = render_rig(world, pose, rig.values())
    fresh = render_rig(prepare_world(world), pose, rig.values())
    single = {name: render_camera(world, pose, cam) for name, cam in rig.items()}
    for name in first:
        assert np.array_equal(first[name], again[name])
        assert np.array_equal(first[name], fresh[name])
        assert np.array_equal(first[name], single[name])
    # anti-aliasing off still renders the same content
    plain = render_camera(world, pose, rig["CAM_F0"], RenderSettings(antialias=False))
    assert np.mean(np.abs(plain.astype(int) - first["CAM_F0"].astype(int))) < 2.0


def test_empty_world_is_sky_over_ground(rig):
    cam = rig["CAM_F0"]
    img = render_camera(RenderWorld(), (0.0, 0.0, 0.0), cam)
    sky = sky_mask(cam)
    assert img[sky][:, 2].mean() > img[~sky][:, 2].mean() + 50  # blue sky, brownish-green ground
    assert img[0, 0, 2] > img[0, 0, 0]


def test_invalid_inputs_raise(rig):
    cam = rig["CAM_F0"]
    with pytest.raises(ValueError):
        render_camera(RenderWorld(surfaces=(Surface(rect(0, 0, 1, 1), "lawn"),)), (0.0, 0.0, 0.0), cam)
    with pytest.raises(ValueError):
        render_camera(RenderWorld(markings=(Marking(np.zeros((2, 2)) + [[0, 0], [1, 0]], "dotted"),)),
                      (0.0, 0.0, 0.0), cam)
    with pytest.raises(ValueError):
        render_camera(RenderWorld(lights=(TrafficLight(5.0, 0.0, 0.0, "blue"),)), (0.0, 0.0, 0.0), cam)
    with pytest.raises(ValueError):
        render_camera(RenderWorld(), (0.0, 0.0), cam)
    with pytest.raises(ValueError):
        render_camera(RenderWorld(), (0.0, float("nan"), 0.0), cam)
    with pytest.raises(ValueError):
        render_camera(RenderWorld(boxes=(Box(5.0, 0.0, 0.0, 4.0, 0.0, 1.5, "vehicle"),)), (0.0, 0.0, 0.0), cam)
    with pytest.raises(ValueError):
        render_camera(RenderWorld(surfaces=(Surface(rect(0, 0, 1, np.nan), "road"),)), (0.0, 0.0, 0.0), cam)
    with pytest.raises(ValueError):
        RenderSettings(near=0.0)
