"""Shared fixtures: the real-format NAVSIM v1.1 cache fixture (shared/golden/navsim-cache-v1.1) and its import."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from navsim_import.importer import import_navsim_cache
from _cache_fixture import fixture_dir


@pytest.fixture(scope="session")
def fixture() -> Path:
    return fixture_dir()


@pytest.fixture(scope="session")
def scenes(fixture) -> list[dict]:
    with open(fixture / "scenes.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="session")
def candidates(fixture) -> tuple[list[str], list[str], np.ndarray]:
    with np.load(fixture / "candidates.npz", allow_pickle=False) as z:
        return [str(t) for t in z["tokens"]], [str(n) for n in z["names"]], z["trajectories"].astype(np.float64)


@pytest.fixture(scope="session")
def imported(fixture, tmp_path_factory) -> tuple[Path, list]:
    """(data root, results) of importing the whole fixture, with its logs linked as navsim_logs/test."""
    root = tmp_path_factory.mktemp("imported")
    results = import_navsim_cache(fixture / "metric_cache", root, progress=False)
    (root / "navsim_logs").mkdir()
    (root / "navsim_logs" / "test").symlink_to(fixture / "navsim_logs" / "navtest")
    return root, results
