"""Test-run header: which SIMD targets and BLAS kernels this run uses (results are compared across CPU classes)."""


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
