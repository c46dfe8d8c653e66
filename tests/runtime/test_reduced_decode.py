"""Reduced JPEG decode (runtime/preprocess.py): the reduction picked, the header parser, and agreement with the
reference pipeline (full decode + cv2.resize INTER_AREA).

Tolerance of the agreement test, on 1920x1080 JPEGs of a rendered scene (hard, aliased edges: the worst case for
two different resampling paths), in uint8 grey levels of the resized image: mean |diff| <= 1.0 per channel and
99th percentile <= 20. libjpeg's 1/r scaled IDCT is close to an r x r box average of the decoded pixels, which
INTER_AREA then resamples again; the two paths differ only where a pixel straddles a strong edge.
"""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from runtime import Verifier
from runtime.manifest import read_manifest
from runtime.preprocess import Preprocessing, decode_rgb, jpeg_size, read_rgb, reduction_factor

MEAN_TOL = 1.0  # grey levels
P99_TOL = 20.0  # grey levels
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


@pytest.fixture(scope="module")
def big_jpegs(tmp_path_factory):
    """Four 1920x1080 JPEGs (quality 90) of a rendered scene, NAVSIM's camera size."""
    import drivever_onnx_fixture as fx

    root = tmp_path_factory.mktemp("jpeg1080")
    paths = {}
    for c, im in fx.rendered_images((1920, 1080)).items():
        paths[c] = root / f"{c}.jpg"
        assert cv2.imwrite(str(paths[c]), cv2.cvtColor(im, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
    return paths


@pytest.mark.parametrize("source, target, factor", [
    ((1080, 1920), (126, 224), 8),  # 135x240 covers 126x224 (H, W)
    ((1080, 1920), (98, 168), 8),
    ((1080, 1920), (140, 238), 4),  # 1/8 gives 135x240: 135 < 140, so 1/4 (270x480)
    ((1080, 1920), (135, 240), 8),  # exactly covered
    ((1080, 1920), (136, 240), 4),
    ((1080, 1920), (540, 960), 2),
    ((1080, 1920), (672, 1148), 1),
    ((1081, 1921), (136, 241), 8),  # ceil(1921 / 8) = 241, ceil(1081 / 8) = 136: libjpeg rounds up
    ((180, 320), (112, 196), 1),
    ((360, 640), (112, 196), 2),
])
def test_reduction_is_the_largest_that_covers(source, target, factor):
    assert reduction_factor(source, target) == factor


def test_header_size_of_baseline_progressive_and_non_jpeg(tmp_path):
    img = np.random.default_rng(0).integers(0, 255, (37, 53, 3), dtype=np.uint8)
    ok, base = cv2.imencode(".jpg", img)
    ok2, prog = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])  # SOF2
    ok3, png = cv2.imencode(".png", img)
    assert ok and ok2 and ok3
    assert jpeg_size(base) == (37, 53) and jpeg_size(prog) == (37, 53)  # (H, W)
    assert jpeg_size(png) is None and jpeg_size(b"") is None and jpeg_size(base[:20]) is None


@pytest.mark.parametrize("target", [(98, 168), (126, 224), (140, 238), (168, 294)])
def test_reduced_decode_matches_full_decode_and_resize(big_jpegs, target):
    h, w = target
    for c, p in big_jpegs.items():
        ref = cv2.resize(read_rgb(p), (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
        small, size = decode_rgb(p, target_hw=target)
        r = reduction_factor((1080, 1920), target)
        assert size == (1080, 1920) and small.shape == (-(-1080 // r), -(-1920 // r), 3)  # decoded small
        got = cv2.resize(small, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
        d = np.abs(got - ref)
        assert d.mean() <= MEAN_TOL and np.percentile(d, 99) <= P99_TOL, (c, target, d.mean(), np.percentile(d, 99))
    full = Preprocessing(target, tuple(big_jpegs), MEAN, STD, jpeg_decode="full")(big_jpegs)
    red = Preprocessing(target, tuple(big_jpegs), MEAN, STD, jpeg_decode="reduced")(big_jpegs)
    assert red.shape == full.shape == (4, 3, h, w) and red.dtype == np.float32
    levels = np.abs(red - full) * (255 * np.asarray(STD, np.float32))[None, :, None, None]  # back to grey levels
    assert levels.mean() <= MEAN_TOL
    assert not np.array_equal(red, full)  # the reduced path really ran


def test_full_mode_and_arrays_are_the_reference(big_jpegs):
    target = (126, 224)
    full = Preprocessing(target, tuple(big_jpegs), MEAN, STD, jpeg_decode="full")
    arrays = {c: read_rgb(p) for c, p in big_jpegs.items()}
    np.testing.assert_array_equal(full(big_jpegs), full(arrays))
    red = Preprocessing(target, tuple(big_jpegs), MEAN, STD, jpeg_decode="reduced")
    np.testing.assert_array_equal(red(arrays), full(arrays))  # arrays are never reduced


def test_png_is_decoded_in_full(big_jpegs, tmp_path):
    paths = {}
    for c, p in big_jpegs.items():
        paths[c] = tmp_path / f"{c}.png"
        cv2.imwrite(str(paths[c]), cv2.imread(str(p)))
    img, size = decode_rgb(paths["CAM_F0"], target_hw=(126, 224))
    assert img.shape == (1080, 1920, 3) and size == (1080, 1920)


def test_source_hw_checks_the_full_size(big_jpegs):
    pre = Preprocessing((126, 224), tuple(big_jpegs), MEAN, STD, source_hw=(1080, 1920))
    assert pre(big_jpegs).shape == (4, 3, 126, 224)
    with pytest.raises(ValueError, match=r"is 1920x1080 \(WxH\), expected 1280x720"):
        Preprocessing((126, 224), tuple(big_jpegs), MEAN, STD, source_hw=(720, 1280))(big_jpegs)
    with pytest.raises(ValueError, match="jpeg_decode 'fast' is not one of"):
        Preprocessing((126, 224), tuple(big_jpegs), MEAN, STD, jpeg_decode="fast")


def test_manifest_records_the_decode_and_old_manifests_mean_full(tiny_dir, tmp_path):
    m = read_manifest(tiny_dir)
    assert m.raw["preprocessing"]["jpeg_decode"] == "reduced" == m.jpeg_decode
    assert Verifier(tiny_dir).preprocessing.jpeg_decode == "reduced"
    old = tmp_path / "old"
    shutil.copytree(tiny_dir, old)
    raw = json.loads((old / "manifest.json").read_text())
    del raw["preprocessing"]["jpeg_decode"]  # an export from before the key existed
    (old / "manifest.json").write_text(json.dumps(raw))
    assert read_manifest(old).jpeg_decode == "full" and Verifier(old).preprocessing.jpeg_decode == "full"
    raw["preprocessing"]["jpeg_decode"] = "half"
    (old / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="preprocessing.jpeg_decode 'half' is not one of"):
        read_manifest(old)


@pytest.mark.parametrize("decode", ["reduced", "full"])
def test_threads_do_not_change_the_result(big_jpegs, decode):
    """Cameras prepared on the thread pool == one at a time, bit for bit (same float32 ops per pixel)."""
    one = Preprocessing((126, 224), tuple(big_jpegs), MEAN, STD, jpeg_decode=decode)
    ref = np.stack([one.image(one.load(big_jpegs[c], c)[0]) for c in one.camera_order])  # camera by camera
    for threads in (1, 2, 4):
        got = Preprocessing((126, 224), tuple(big_jpegs), MEAN, STD, jpeg_decode=decode, threads=threads)(big_jpegs)
        assert got.dtype == np.float32 and got.flags["C_CONTIGUOUS"]
        np.testing.assert_array_equal(got, ref)
    # the formula of the module docstring, in float32 (two roundings: multiply, then add)
    rgb = cv2.resize(one.load(big_jpegs["CAM_F0"], "CAM_F0")[0], (224, 126), interpolation=cv2.INTER_AREA)
    mul = (np.float32(1 / 255) / np.asarray(STD, np.float32)).astype(np.float32)
    add = (-np.asarray(MEAN, np.float32) / np.asarray(STD, np.float32)).astype(np.float32)
    np.testing.assert_array_equal(ref[0], (rgb.astype(np.float32) * mul + add).transpose(2, 0, 1))


def test_threaded_errors_name_the_first_bad_camera(big_jpegs, tmp_path):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not a jpeg")
    cams = tuple(big_jpegs)
    pre = Preprocessing((126, 224), cams, MEAN, STD, threads=2)
    with pytest.raises(ValueError, match=rf"images\['{cams[1]}'\]: cannot decode .*bad.jpg"):
        pre({**big_jpegs, cams[1]: bad, cams[3]: tmp_path / "missing.jpg"})
    with pytest.raises(FileNotFoundError, match=rf"images\['{cams[3]}'\]: image file not found"):
        pre({**big_jpegs, cams[3]: tmp_path / "missing.jpg"})
    small = tmp_path / "small.jpg"
    cv2.imwrite(str(small), np.zeros((540, 960, 3), np.uint8))
    with pytest.raises(ValueError, match="cameras differ in size"):
        pre({**big_jpegs, cams[2]: small})
    for bad_threads in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads must be an integer >= 1"):
            Preprocessing((126, 224), cams, MEAN, STD, threads=bad_threads)


def test_verifier_preprocesses_on_its_threads(tiny_dir):
    assert Verifier(tiny_dir, threads=2).preprocessing.threads == 2
    assert Verifier(tiny_dir, threads=1).preprocessing.threads == 1
    assert 1 <= Verifier(tiny_dir).preprocessing.threads <= len(read_manifest(tiny_dir).camera_order)
