"""runtime/ needs only numpy, onnxruntime and OpenCV: no torch, onnx, shapely, nor the repo's other folders; OpenVINO
(the optional engine) is imported only by runtime/engines.py, inside the functions that open a graph with it."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FORBIDDEN = ("torch", "onnx", "onnxscript", "shapely", "scipy", "tqdm",  # heavy or training-only packages
             "models", "scenes", "scoring", "dataset", "export", "evaluation", "calibration", "drivever", "perf",
             "openvino")  # the optional engine: the core install has it not
ALLOWED_THIRD_PARTY = {"numpy", "onnxruntime", "cv2"}
OPTIONAL = {"openvino": "runtime/engines.py"}  # optional package -> the one module that may import it, lazily


def _imports(path: Path, top_level_only: bool = False) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in (tree.body if top_level_only else ast.walk(tree)):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_runtime_source_imports_only_numpy_onnxruntime_cv2():
    files = sorted((REPO / "runtime").rglob("*.py"))
    assert files
    stdlib = set(sys.stdlib_module_names)
    for f in files:
        used = _imports(f)
        rel = f.relative_to(REPO).as_posix()
        optional = {name for name, home in OPTIONAL.items() if home == rel}
        bad = sorted(used - stdlib - ALLOWED_THIRD_PARTY - {"runtime"} - optional)
        assert not bad, f"{f.relative_to(REPO)} imports {bad}"
        assert not (_imports(f, top_level_only=True) & set(OPTIONAL)), f"{rel} imports an optional package at load"
        text = f.read_text()
        for name in ("import torch", "import onnx\n", "from onnx ", "import shapely", "__import__", "importlib"):
            assert name not in text, f"{f.relative_to(REPO)} contains {name!r}"


_BLOCKER = r"""
import importlib.abc, sys
FORBIDDEN = set(%r)
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in FORBIDDEN:
            raise ImportError(f"blocked import of {name} (the runtime must not need it)")
        return None
sys.meta_path.insert(0, Block())
for m in FORBIDDEN:
    try:
        __import__(m)
    except ImportError:
        pass
    else:
        raise SystemExit(f"blocker failed for {m}")
import json
import numpy as np
from runtime import Verifier, VerifiedAgent
v = Verifier(sys.argv[1], threads=1, threshold=0.0)
rng = np.random.default_rng(0)
images = {c: rng.integers(0, 256, (90, 160, 3), dtype=np.uint8) for c in v.camera_order}
traj = np.cumsum(np.tile([[1.0, 0.0, 0.0]], (8, 1)), axis=0)[None].repeat(3, 0).astype(np.float32)
r = v.refine(images, np.zeros(4), 1, traj)
auto = Verifier(sys.argv[1], threads=1, engine="auto")
try:
    Verifier(sys.argv[1], engine="openvino")
    missing = None
except ImportError as e:
    missing = str(e)
loaded = sorted(m for m in sys.modules if m.split(".")[0] in FORBIDDEN)
print(json.dumps({"refined": int(r.refined.sum()), "finite": bool(np.isfinite(r.trajectory).all()),
                  "loaded": loaded, "auto": [auto.engine, auto.engine_choice["reason"]], "missing": missing}))
"""


def test_runtime_runs_with_torch_onnx_shapely_blocked(tiny_dir):
    code = _BLOCKER % (list(FORBIDDEN),)
    proc = subprocess.run([sys.executable, "-c", code, str(tiny_dir)], capture_output=True, text=True, cwd=REPO,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert {k: out[k] for k in ("refined", "finite", "loaded")} == {"refined": 3, "finite": True, "loaded": []}
    # without the optional engine: auto takes ONNX Runtime and says why; openvino says how to install it
    assert out["auto"] == ["onnxruntime", "the only installed engine (openvino is not installed)"]
    assert "pip install \".[openvino]\"" in out["missing"] and "engine 'openvino' needs the openvino package" in \
        out["missing"]


def test_engine_specs():
    from runtime.engines import ENGINE_CHOICES, parse_engine

    assert parse_engine("openvino:bf16") == ("openvino", "bf16") and parse_engine("auto") == ("auto", "f32")
    assert ENGINE_CHOICES == ("onnxruntime", "openvino", "auto")
    with pytest.raises(ValueError, match="engine spec 'onnxruntime:bf16'.*needs engine 'openvino'"):
        parse_engine("onnxruntime:bf16")
    with pytest.raises(ValueError, match="engine spec 'tensorrt'.*is not one of"):
        parse_engine("tensorrt")
