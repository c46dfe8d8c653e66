import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "runtime"))

import drivever_onnx_fixture as fx  # noqa: E402


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: paper-size export (60-85 s on 2 CPU cores; skipped unless -m slow)")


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


def pytest_collection_modifyitems(config, items):
    """The paper-size test takes 60-85 s on 2 busy cores: run it with `-m slow` or DRIVEVER_RUN_SLOW=1."""
    import os

    if "slow" in (config.getoption("-m") or "") or os.environ.get("DRIVEVER_RUN_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="paper-size export: run with -m slow or DRIVEVER_RUN_SLOW=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
