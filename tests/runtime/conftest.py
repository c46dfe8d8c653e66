import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

import drivever_onnx_fixture as fx  # noqa: E402


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory):
    """A tiny onnx_dir written by export/to_onnx.py (shared with tests/export)."""
    return fx.tiny_onnx_dir(tmp_path_factory)


@pytest.fixture(scope="session")
def images():
    """{camera: (180, 320, 3) uint8 RGB} rendered by scenes.render."""
    return fx.rendered_images()
