"""`drivever --reproducible`: a small planner trained in two processes whose libraries are limited to different
ISAs (this machine's best, and an AVX2-only machine's) gives byte-identical weights; without the mode they differ
where this machine has AVX-512. Also: what the mode pins, and that OpenCV's image path needs no pin."""
import hashlib
import os
import subprocess
import sys

import pytest

from drivever.reproducible import PINS, is_pinned, pinned_environment
from parallel.threads import REPRODUCIBLE_CORES, REPRODUCIBLE_ENV, ThreadGovernor, fixed_threads

# what an AVX2-only machine's libraries pick (tests/avx2_limited.sh limits the same knobs)
AVX2_MACHINE = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_CBWR": "AVX2",
                "OPENBLAS_CORETYPE": "Haswell", "OMP_NUM_THREADS": "1"}
CLEAN = {k: v for k, v in os.environ.items() if k not in {*PINS, *AVX2_MACHINE, REPRODUCIBLE_ENV,
                                                          "NPY_DISABLE_CPU_FEATURES"}}


def _has_avx512() -> bool:
    try:
        return "avx512f" in open("/proc/cpuinfo").read()
    except OSError:
        return False


def test_the_mode_pins_every_library_and_the_thread_counts(monkeypatch):
    env = pinned_environment({"PATH": "/bin"})
    assert is_pinned(env) and not is_pinned({"PATH": "/bin"})
    assert env["ATEN_CPU_CAPABILITY"] == "avx2" and env["ONEDNN_MAX_CPU_ISA"] == "AVX2"
    assert env["MKL_CBWR"].startswith("AVX2") and env["OPENBLAS_CORETYPE"] == "Haswell"
    monkeypatch.setenv(REPRODUCIBLE_ENV, "1")
    assert fixed_threads(0, workers=1, cores=64) == REPRODUCIBLE_CORES  # not the machine's core count
    assert fixed_threads(3) == 3
    assert ThreadGovernor(0).threads == REPRODUCIBLE_CORES  # auto does not follow the load


def test_in_process_use_is_refused():
    from drivever.cli import main

    if is_pinned():
        pytest.skip("this test run is pinned already")
    with pytest.raises(ValueError, match="run it as a command"):
        main(["--reproducible", "world", "--help"])


def _train(root, out, env: dict, reproducible: bool) -> str:
    """sha256 of the trained weights (every tensor's bytes, in key order) of a 2-epoch mini-drivor."""
    cmd = [sys.executable, "-m", "drivever.cli", *(["--reproducible"] if reproducible else []), "train-planner",
           "--data", str(root), "--split", "mini", "--planner", "mini-drivor", "--out", str(out), "--epochs", "2",
           "--batch-size", "4", "--scene-filter", "all", "--device", "cpu", "--threads", "2", "--quiet"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    import torch

    state = torch.load(out, map_location="cpu", weights_only=False)["model"]
    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode() + state[k].contiguous().numpy().tobytes())
    return h.hexdigest()


def test_training_gives_the_same_bytes_under_different_isa_limits(tiny_world, tmp_path):
    best = _train(tiny_world, tmp_path / "best.pt", CLEAN, reproducible=True)
    avx2 = _train(tiny_world, tmp_path / "avx2.pt", {**CLEAN, **AVX2_MACHINE}, reproducible=True)
    assert best == avx2
    if _has_avx512():  # the control: without the mode, this machine's AVX-512 kernels give other weights
        assert _train(tiny_world, tmp_path / "free.pt", CLEAN, reproducible=False) != best


def test_opencv_image_path_is_the_same_with_its_avx512_paths_off(tmp_path):
    """JPEG decode and the runtime's resize are integer arithmetic: no pin needed (OpenCV names: AVX512-SKX...)."""
    code = ("import hashlib, cv2, numpy as np;"
            "img=(np.arange(1080*1920*3)%251).astype(np.uint8).reshape(1080,1920,3);"
            "ok,buf=cv2.imencode('.jpg',img); d=cv2.imdecode(buf,cv2.IMREAD_COLOR);"
            "d2=cv2.imdecode(buf,cv2.IMREAD_REDUCED_COLOR_2);"
            "r=cv2.resize(d,(224,126),interpolation=cv2.INTER_AREA);"
            "print(hashlib.sha256(d.tobytes()+d2.tobytes()+r.tobytes()).hexdigest())")
    outs = [subprocess.run([sys.executable, "-c", code], env={**CLEAN, **extra}, capture_output=True, text=True,
                           timeout=120).stdout for extra in ({}, {"OPENCV_CPU_DISABLE": "AVX512-SKX,AVX512-CLX"})]
    assert outs[0] and outs[0] == outs[1]
