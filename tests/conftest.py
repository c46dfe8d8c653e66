"""Fixtures shared by several test folders, and the test-run header: which SIMD targets and BLAS kernels this run
uses (results are compared across CPU classes)."""
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def pytest_report_header(config):
    import numpy as np
    from threadpoolctl import threadpool_info

    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    active = [t for t in __cpu_dispatch__ if __cpu_features__.get(t)]
    blas = [f"{i.get('internal_api')} {i.get('architecture', '?')} x{i.get('num_threads')}"
            for i in threadpool_info() if i.get("user_api") == "blas"]
    return f"numpy {np.__version__} SIMD targets in use: {' '.join(active) or 'baseline only'}; BLAS: {', '.join(blas)}"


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


@pytest.fixture
def log_filter() -> dict:
    """A navtrain challenging-filter document over three logs: a1, b1, c1 kept; a2, b2 solved by constant velocity."""
    from scenes.scene_filters import FILTER_FORMAT

    scenes = {"a1": ("logA", True), "a2": ("logA", False), "b1": ("logB", True), "b2": ("logB", False),
              "c1": ("logC", True)}
    return {"format": FILTER_FORMAT, "split": "navtrain", "rule": {"name": "challenging", "cv_max": 0.8},
            "tokens": sorted(t for t, (_, k) in scenes.items() if k),
            "scenes": {t: {"log": lg, "kept": k, "reason": "kept" if k else "constant velocity solves it"}
                       for t, (lg, k) in scenes.items()}}
