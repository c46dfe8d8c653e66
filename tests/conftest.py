"""Fixtures shared by several test folders."""
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def small_benchmark(tmp_path_factory):
    """One `drivever benchmark --scale small` run (a few minutes), shared by the pipeline and browser tests.

    Returns the root holding run/ (the run folder, with its browser/) and out/ (the results document)."""
    from drivever.cli import main

    root = tmp_path_factory.mktemp("bench")
    docs = REPO / "docs" / "results.md"
    before = docs.stat().st_mtime_ns if docs.exists() else None
    rc = main(["benchmark", "--out", str(root / "run"), "--scale", "small", "--workers", "1",
               "--results", str(root / "out" / "results.md")])
    assert rc == 0
    assert (docs.stat().st_mtime_ns if docs.exists() else None) == before  # the test never writes docs/
    return root
