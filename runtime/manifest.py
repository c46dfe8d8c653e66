"""`manifest.json` of an onnx_dir: read it, check it against its graphs, and register precision variants.

The manifest is the runtime's only source of truth (no import of the training code): the model config, the
image size and camera order, the normalisation, the gate defaults, the refinement target, the tensor contract
(trajectory, ego-status, command and scene-token shapes) and, per precision, every graph's file, sha256 and
input/output signature; optionally `encoder_weights`, which pretrained weights the encoder carries (file name,
sha256, layout). Everything here is plain json + hashlib.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from runtime.contract import (COMMAND, CONFIDENCE, DIRECTION, EGO_STATUS, GRAPH_NAMES, HEAD_GRAPHS, IMAGES,
                              REFINE_TARGETS, SCENE_KV, SCENE_KV_GRAPH, SCENE_TOKENS, TRAJECTORY)

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "drivever-onnx/1"
INTERPOLATIONS = ("INTER_AREA", "INTER_LINEAR")  # cv2.resize flags the preprocessing may name
JPEG_DECODES = ("reduced", "full")  # preprocessing.jpeg_decode (runtime/preprocess.py); absent = "full" (older exports)

_REQUIRED = (
    "format", "profile", "model_config", "image_size", "camera_order", "normalization", "preprocessing",
    "threshold", "alpha", "refine_target", "opset", "precision", "contract", "graphs", "parameter_counts",
    "versions",
)
_CONTRACT_KEYS = ("n_poses", "pose_dim", "status_dim", "n_commands", "n_scene_tokens", "token_dim")
ENCODER_WEIGHTS_KEYS = ("file", "sha256", "layout")  # of the optional `encoder_weights` record (pretrained weights)


@dataclass(frozen=True)
class TensorSpec:
    """One graph input or output: name, element type and shape (ints, or strings for symbolic axes)."""

    name: str
    dtype: str  # "float32"
    shape: tuple  # e.g. ("N", 8, 3)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "dtype": self.dtype, "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str) -> "TensorSpec":
        _need(d, ("name", "dtype", "shape"), where)
        shape = tuple(d["shape"])
        if not all(isinstance(s, str) or (isinstance(s, int) and not isinstance(s, bool) and s > 0) for s in shape):
            raise ValueError(f"{where}: shape {list(shape)} must hold positive ints or axis names")
        return cls(str(d["name"]), str(d["dtype"]), shape)


@dataclass(frozen=True)
class GraphEntry:
    """One graph file of one precision."""

    file: str  # relative to the onnx_dir
    sha256: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]


@dataclass(frozen=True)
class Manifest:
    """The parsed manifest; `raw` keeps the whole JSON document (model config, versions, counts, ...)."""

    path: Path
    image_size: tuple[int, int]  # (H, W) [px] of each camera at the model input
    camera_order: tuple[str, ...]
    mean: tuple[float, float, float]  # applied after /255
    std: tuple[float, float, float]
    interpolation: str  # one of INTERPOLATIONS
    jpeg_decode: str  # one of JPEG_DECODES
    threshold: float  # default p_th: refine when p > p_th
    alpha: float  # default step along u ("direction" models)
    refine_target: str  # one of REFINE_TARGETS
    n_poses: int
    pose_dim: int
    status_dim: int
    n_commands: int
    n_scene_tokens: int
    token_dim: int
    graphs: dict[str, dict[str, GraphEntry]]  # precision -> graph name -> entry
    raw: dict[str, Any]
    scene_kv_shape: tuple[int, ...] | None = None  # SCENE_KV's shape when the heads share a K/V graph, else None

    @property
    def precisions(self) -> tuple[str, ...]:
        return tuple(self.graphs)

    @property
    def graph_names(self) -> tuple[str, ...]:
        """The graphs every precision lists: GRAPH_NAMES, plus SCENE_KV_GRAPH when the heads share scene K/V."""
        return graph_names(self.raw)

    def graph_path(self, precision: str, graph: str) -> Path:
        return self.path.parent / self.graphs[precision][graph].file


def graph_names(raw: dict) -> tuple[str, ...]:
    """The graph names a manifest document must list per precision."""
    return GRAPH_NAMES + ((SCENE_KV_GRAPH,) if raw.get("scene_kv") is not None else ())


def scene_kv_shape(cfg: dict, n_scene_tokens: int, token_dim: int) -> tuple[int, ...]:
    """SCENE_KV's shape for a model config (its `n_layers` and `n_heads` decoder settings)."""
    layers, heads = int(cfg["n_layers"]), int(cfg["n_heads"])
    return (len(HEAD_GRAPHS), layers, 2, heads, int(n_scene_tokens), int(token_dim) // heads)


def expected_signature(m: "Manifest | dict", graph: str) -> tuple[tuple[TensorSpec, ...], tuple[TensorSpec, ...]]:
    """The inputs and outputs every `graph` must have under the manifest's contract (any precision)."""
    if isinstance(m, dict):
        kv = m.get("scene_kv")
        kv = tuple(kv["shape"]) if kv is not None else None
        h, w = m["image_size"]
        c = m["contract"]
        n_cams = len(m["camera_order"])
        s, d = c["n_scene_tokens"], c["token_dim"]
        t, p, st, nc = c["n_poses"], c["pose_dim"], c["status_dim"], c["n_commands"]
    else:
        (h, w), n_cams = m.image_size, len(m.camera_order)
        s, d, t, p, st, nc = m.n_scene_tokens, m.token_dim, m.n_poses, m.pose_dim, m.status_dim, m.n_commands
        kv = m.scene_kv_shape
    f = "float32"
    if graph == "encoder":
        return (TensorSpec(IMAGES, f, ("B", n_cams, 3, h, w)),), (TensorSpec(SCENE_TOKENS, f, ("B", s, d)),)
    if graph == SCENE_KV_GRAPH and kv is not None:
        return (TensorSpec(SCENE_TOKENS, f, (1, s, d)),), (TensorSpec(SCENE_KV, f, kv),)
    scene = TensorSpec(SCENE_KV, f, kv) if kv is not None else TensorSpec(SCENE_TOKENS, f, (1, s, d))
    heads_in = (scene, TensorSpec(TRAJECTORY, f, ("N", t, p)), TensorSpec(EGO_STATUS, f, (1, st)),
                TensorSpec(COMMAND, f, (1, nc)))
    if graph == "confidence":
        return heads_in, (TensorSpec(CONFIDENCE, f, ("N",)),)
    if graph == "refinement":
        return heads_in, (TensorSpec(DIRECTION, f, ("N", t, p)),)
    raise ValueError(f"unknown graph {graph!r}, expected one of {graph_names(m if isinstance(m, dict) else m.raw)}")


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(onnx_dir: str | os.PathLike) -> Manifest:
    """Parse and check `onnx_dir/manifest.json` (keys, types, ranges); graph files are checked by `verify_files`."""
    onnx_dir = Path(onnx_dir)
    path = onnx_dir / MANIFEST_NAME
    if not onnx_dir.is_dir():
        raise FileNotFoundError(f"onnx_dir not found: {onnx_dir}")
    if not path.is_file():
        raise FileNotFoundError(f"no {MANIFEST_NAME} in {onnx_dir} (write one with export/to_onnx.py)")
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(raw).__name__}")
    where = str(path)
    if raw.get("format") != MANIFEST_FORMAT:
        raise ValueError(f"{where}: format {raw.get('format')!r} is not {MANIFEST_FORMAT!r}")
    _need(raw, _REQUIRED, where)
    _need(raw["contract"], _CONTRACT_KEYS, f"{where} contract")
    _need(raw["normalization"], ("mean", "std"), f"{where} normalization")
    _need(raw["preprocessing"], ("interpolation",), f"{where} preprocessing")

    image_size = tuple(raw["image_size"])
    if len(image_size) != 2 or not all(_is_pos_int(v) for v in image_size):
        raise ValueError(f"{where}: image_size {raw['image_size']!r} must be [H, W] positive ints")
    cams = tuple(raw["camera_order"])
    if not cams or len(set(cams)) != len(cams) or not all(isinstance(c, str) for c in cams):
        raise ValueError(f"{where}: camera_order {raw['camera_order']!r} must list distinct camera names")
    mean, std = (tuple(float(v) for v in raw["normalization"][k]) for k in ("mean", "std"))
    if len(mean) != 3 or len(std) != 3 or not all(s > 0 for s in std):
        raise ValueError(f"{where}: normalization needs 3 means and 3 positive stds, got {mean}, {std}")
    interp = raw["preprocessing"]["interpolation"]
    if interp not in INTERPOLATIONS:
        raise ValueError(f"{where}: preprocessing.interpolation {interp!r} is not one of {INTERPOLATIONS}")
    jpeg_decode = raw["preprocessing"].get("jpeg_decode", "full")
    if jpeg_decode not in JPEG_DECODES:
        raise ValueError(f"{where}: preprocessing.jpeg_decode {jpeg_decode!r} is not one of {JPEG_DECODES}")
    threshold, alpha = float(raw["threshold"]), float(raw["alpha"])
    check_threshold(threshold, f"{where}: threshold")
    check_alpha(alpha, f"{where}: alpha")
    if raw["refine_target"] not in REFINE_TARGETS:
        raise ValueError(f"{where}: refine_target {raw['refine_target']!r} is not one of {REFINE_TARGETS}")
    contract = raw["contract"]
    for k in _CONTRACT_KEYS:
        if not _is_pos_int(contract[k]):
            raise ValueError(f"{where}: contract.{k} {contract[k]!r} must be a positive int")

    weights = raw.get("encoder_weights")  # optional: where the encoder's pretrained weights came from
    if weights is not None:
        _need(weights, ENCODER_WEIGHTS_KEYS, f"{where} encoder_weights")
        if not all(isinstance(weights[k], str) and weights[k] for k in ENCODER_WEIGHTS_KEYS):
            raise ValueError(f"{where}: encoder_weights {ENCODER_WEIGHTS_KEYS} must be non-empty strings, got "
                             f"{[weights[k] for k in ENCODER_WEIGHTS_KEYS]}")

    kv_shape = None
    if raw.get("scene_kv") is not None:
        _need(raw["scene_kv"], ("shape",), f"{where} scene_kv")
        kv_shape = tuple(raw["scene_kv"]["shape"])
        want = scene_kv_shape(raw["model_config"], contract["n_scene_tokens"], contract["token_dim"]) \
            if isinstance(raw["model_config"], dict) and {"n_layers", "n_heads"} <= set(raw["model_config"]) else None
        if not all(_is_pos_int(v) for v in kv_shape) or kv_shape != want:
            raise ValueError(f"{where}: scene_kv.shape {list(kv_shape)} is not the model config's "
                             f"{list(want) if want else '(n_layers/n_heads missing)'} = (heads, decoder layers, "
                             "key/value, attention heads, scene tokens, head dim)")
    names = graph_names(raw)
    graphs: dict[str, dict[str, GraphEntry]] = {}
    if not isinstance(raw["graphs"], dict) or not raw["graphs"]:
        raise ValueError(f"{where}: graphs must map precision -> {{graph -> entry}}")
    for precision, entries in raw["graphs"].items():
        missing = [g for g in names if g not in entries]
        if missing:
            raise ValueError(f"{where}: precision {precision!r} lacks graphs {missing}")
        graphs[precision] = {}
        for g in names:
            e, w = entries[g], f"{where} graphs.{precision}.{g}"
            _need(e, ("file", "sha256", "inputs", "outputs"), w)
            if Path(e["file"]).is_absolute() or ".." in Path(e["file"]).parts:
                raise ValueError(f"{w}: file {e['file']!r} must be a plain path inside the onnx_dir")
            graphs[precision][g] = GraphEntry(
                file=str(e["file"]), sha256=str(e["sha256"]),
                inputs=tuple(TensorSpec.from_dict(s, f"{w} input") for s in e["inputs"]),
                outputs=tuple(TensorSpec.from_dict(s, f"{w} output") for s in e["outputs"]),
            )
    if raw["precision"] not in graphs:
        raise ValueError(f"{where}: base precision {raw['precision']!r} has no graphs (have {list(graphs)})")

    m = Manifest(
        path=path, image_size=(int(image_size[0]), int(image_size[1])), camera_order=cams, mean=mean, std=std,
        interpolation=interp, jpeg_decode=jpeg_decode, threshold=threshold, alpha=alpha, refine_target=raw["refine_target"],
        n_poses=contract["n_poses"], pose_dim=contract["pose_dim"], status_dim=contract["status_dim"],
        n_commands=contract["n_commands"], n_scene_tokens=contract["n_scene_tokens"],
        token_dim=contract["token_dim"], graphs=graphs, raw=raw, scene_kv_shape=kv_shape,
    )
    for precision, entries in graphs.items():  # the listed signatures must be the contract's
        for g, e in entries.items():
            ins, outs = expected_signature(m, g)
            if e.inputs != ins or e.outputs != outs:
                raise ValueError(f"{where} graphs.{precision}.{g}: listed signature "
                                 f"{_fmt(e.inputs)} -> {_fmt(e.outputs)} differs from the contract "
                                 f"{_fmt(ins)} -> {_fmt(outs)}")
    return m


def verify_files(m: Manifest, precision: str) -> None:
    """Every graph file of `precision` exists and has the listed sha256."""
    for g, e in m.graphs[precision].items():
        p = m.path.parent / e.file
        if not p.is_file():
            raise FileNotFoundError(f"{m.path}: graph {g} ({precision}) file not found: {p}")
        got = sha256_file(p)
        if got != e.sha256:
            raise ValueError(f"{p}: sha256 {got} differs from the manifest's {e.sha256} "
                             "(the graph was changed or replaced after export)")


def check_session_signature(m: Manifest, precision: str, graph: str, session) -> None:
    """The ONNX Runtime session's inputs/outputs have the manifest's names, element types and shapes."""
    e = m.graphs[precision][graph]
    got_in = tuple(_spec_of(a) for a in session.get_inputs())
    got_out = tuple(_spec_of(a) for a in session.get_outputs())
    if got_in != e.inputs or got_out != e.outputs:
        raise ValueError(f"{m.path.parent / e.file}: graph signature {_fmt(got_in)} -> {_fmt(got_out)} differs "
                         f"from the manifest's {_fmt(e.inputs)} -> {_fmt(e.outputs)}")


def write_manifest(onnx_dir: str | os.PathLike, manifest: dict[str, Any]) -> Path:
    """Write manifest.json atomically (temp file + os.replace)."""
    path = Path(onnx_dir) / MANIFEST_NAME
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=MANIFEST_NAME + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(manifest, f, indent=2, sort_keys=False)
            f.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def add_precision_variant(onnx_dir: str | os.PathLike, precision: str, files: dict[str, str],
                          notes: dict[str, Any] | None = None) -> Path:
    """List graphs of another precision (e.g. "int8") in the manifest, with their sha256.

    `files` maps every graph name to a file inside onnx_dir (an FP32 file may be reused for a graph that was not
    quantized). Signatures are the contract's; `Verifier(onnx_dir, precision=...)` checks them on load.
    """
    onnx_dir = Path(onnx_dir)
    raw = json.loads((onnx_dir / MANIFEST_NAME).read_text())
    names = graph_names(raw)
    missing = [g for g in names if g not in files]
    if missing or set(files) - set(names):
        raise ValueError(f"files must name exactly the graphs {names}, got {sorted(files)}")
    entry = {}
    for g in names:
        p = onnx_dir / files[g]
        if not p.is_file():
            raise FileNotFoundError(f"graph file not found: {p}")
        ins, outs = expected_signature(raw, g)
        entry[g] = {"file": files[g], "sha256": sha256_file(p), "inputs": [s.to_dict() for s in ins],
                    "outputs": [s.to_dict() for s in outs]}
    raw["graphs"][precision] = entry
    if notes:
        raw.setdefault("precision_notes", {})[precision] = notes
    path = write_manifest(onnx_dir, raw)
    read_manifest(onnx_dir)  # still a valid manifest
    return path


def check_threshold(v: float, what: str = "threshold") -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= float(v) <= 1.0:
        raise ValueError(f"{what} must be a number in [0, 1], got {v!r}")
    return float(v)


def check_alpha(v: float, what: str = "alpha") -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{what} must be a finite number >= 0, got {v!r}")
    return float(v)


_ORT_TYPES = {"tensor(float)": "float32", "tensor(float16)": "float16", "tensor(double)": "float64",
              "tensor(int64)": "int64", "tensor(int32)": "int32", "tensor(uint8)": "uint8", "tensor(bool)": "bool"}


def _spec_of(arg) -> TensorSpec:
    shape = tuple(s if isinstance(s, (int, str)) else "?" for s in arg.shape)
    return TensorSpec(arg.name, _ORT_TYPES.get(arg.type, arg.type), shape)


def _fmt(specs) -> str:
    return "(" + ", ".join(f"{s.name}: {s.dtype}{list(s.shape)}" for s in specs) + ")"


def _is_pos_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def _need(d, keys, where: str) -> None:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
    missing = [k for k in keys if k not in d]
    if missing:
        raise ValueError(f"{where}: missing keys {missing}")
