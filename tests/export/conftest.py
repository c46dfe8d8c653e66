import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "runtime"))

import drivever_onnx_fixture as fx  # noqa: E402


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory):
    """A tiny onnx_dir written by export/to_onnx.py (shared with tests/runtime)."""
    return fx.tiny_onnx_dir(tmp_path_factory)


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory):
    return fx.tiny_checkpoint(tmp_path_factory)


@pytest.fixture(scope="session")
def images():
    return fx.rendered_images()
