import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from fake_world import write_fake_split  # noqa: E402

from dataset.config import DatasetConfig  # noqa: E402

# small enough for a 2-core machine: 6 logs x 2 scenes, 8 candidates, 2 + 2 sampled
SMALL = DatasetConfig(n_candidates=8, n_half=2, state_clusters=2, seed=3, frame_interval=0)


@pytest.fixture(scope="session")
def fake_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("fake_world")
    write_fake_split(root, "mini", num_logs=6, scenes_per_log=2)
    return root


@pytest.fixture(scope="session")
def small_config():
    return SMALL


@pytest.fixture(scope="session")
def reference_build(fake_root, tmp_path_factory):
    """One complete single-process build that other tests compare against."""
    from dataset.build import build_dataset

    out = tmp_path_factory.mktemp("ref") / "ds"
    r = build_dataset(fake_root, "mini", out, SMALL, progress=False)
    assert r.complete
    return out
