"""Preprocessing (decode + resize + normalise of 4 JPEGs) at each profile's model input, from the world's
640x360 JPEGs and from NAVSIM-size 1920x1080 JPEGs, with either JPEG decode of runtime.preprocess: "reduced" (DCT-domain
downscaled decode, the default of new exports) and "full" (every pixel decoded, then resized)."""
from dataclasses import replace

import pytest

from conftest import PROFILES

SOURCES = ((640, 360), (1920, 1080))


@pytest.fixture(scope="module")
def jpegs(tmp_path_factory):
    from profiling.synthetic_inputs import synthetic_jpegs

    root = tmp_path_factory.mktemp("jpegs")
    return {s: synthetic_jpegs(root / f"{s[0]}x{s[1]}", s) for s in SOURCES}


@pytest.mark.parametrize("source", SOURCES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("decode", ["full", "reduced"])
@pytest.mark.parametrize("profile", PROFILES)
def test_preprocess(benchmark, onnx_dirs, jpegs, profile, decode, source):
    from runtime.manifest import read_manifest
    from runtime.preprocess import Preprocessing

    pre = replace(Preprocessing.from_manifest(read_manifest(onnx_dirs(profile))), jpeg_decode=decode)
    paths = jpegs[source]
    fn = lambda: pre(paths)  # noqa: E731
    benchmark.group = f"{profile}-preprocess"
    benchmark.extra_info.update({"profile": profile, "source": f"{source[0]}x{source[1]}", "decode": decode,
                                 "model_input": list(pre.image_hw)})
    x = benchmark.pedantic(fn, rounds=30, warmup_rounds=3)
    assert x.shape == (len(pre.camera_order), 3, *pre.image_hw)
