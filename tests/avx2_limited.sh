#!/usr/bin/env bash
# Run pytest with every library's SIMD dispatch limited to AVX2 and one BLAS thread, so that an AVX-512 or AMX
# machine exercises the code paths of an AVX2-only one (README "Numerical guarantees"). Arguments go to pytest;
# the default is the scoring and dataset tests:   bash tests/avx2_limited.sh [PYTEST ARGS]
set -euo pipefail
cd "$(dirname "$0")/.."
# numpy: disable every dispatched target above AVX2 (X86_V4 / AVX512_* in numpy >= 2.4, AVX512* before).
NPY_DISABLE_CPU_FEATURES="$(python - <<'PY'
try:
    from numpy._core._multiarray_umath import __cpu_dispatch__ as targets
except ImportError:  # numpy 1.x
    from numpy.core._multiarray_umath import __cpu_dispatch__ as targets
print(" ".join(t for t in targets if "AVX512" in t or t == "X86_V4"))
PY
)"
export NPY_DISABLE_CPU_FEATURES
export OPENBLAS_CORETYPE=Haswell      # OpenBLAS: Haswell (AVX2 + FMA) kernels
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1
export ATEN_CPU_CAPABILITY=avx2       # torch's vectorised kernels
export ONEDNN_MAX_CPU_ISA=AVX2        # oneDNN (torch matmul/conv): no AVX-512 / AMX
echo "AVX2-limited run: NPY_DISABLE_CPU_FEATURES='${NPY_DISABLE_CPU_FEATURES}' OPENBLAS_CORETYPE=Haswell," \
     "1 BLAS/OpenMP thread, ATEN_CPU_CAPABILITY=avx2, ONEDNN_MAX_CPU_ISA=AVX2"
if [ "$#" -eq 0 ]; then set -- tests/scoring tests/dataset; fi
exec python -m pytest "$@"
