"""Shared fixtures: one tiny generated split per test session (2 logs, small images, a few seconds)."""
from __future__ import annotations

import pytest

from _world_tiny import TINY_CONFIG, TINY_SIZE
from scenes.world.generate import generate_split


@pytest.fixture(scope="session")
def tiny_split(tmp_path_factory):
    """(data root, summary) of a 2-log split where every log has frames without a route."""
    root = tmp_path_factory.mktemp("world_a")
    summary = generate_split(root, "mini", 2, seed=7, image_size=TINY_SIZE, progress=False, config=TINY_CONFIG)
    return root, summary
