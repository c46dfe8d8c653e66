"""Torch checkpoint -> onnx_dir: encoder.onnx, confidence.onnx, refinement.onnx + manifest.json, self-checked.

The export pins the opset, names every input, output and dynamic axis, runs `onnx.checker`, compares ONNX
Runtime with torch (heads at N = 1, 7, 64; encoder on the given or random images) and finally loads the
onnx_dir with the runtime's own `Verifier`, which checks the manifest against the graphs.
"""
from __future__ import annotations

import copy
import logging
import math
import os
import platform
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import onnx
import onnxruntime as ort
import torch
import torch.nn.functional as F

from export.profiles import DEFAULT_REALTIME_BUDGET_MS, EDGE_IMAGE_SIZE, PROFILES, Profile  # noqa: F401 (re-exported)
from models.checkpoint import load_checkpoint
from models.config import PRESETS, ModelConfig
from models.trajectory_encoder import command_one_hot
from models.verifier import ConfidenceGraph, DriveVer, EncoderGraph, RefinementGraph, parameter_breakdown
from runtime.contract import (
    COMMAND,
    DEFAULT_ALPHA,
    DEFAULT_THRESHOLD,
    EGO_STATUS,
    GRAPH_NAMES,
    IMAGE_MEAN,
    IMAGE_STD,
    IMAGES,
    N_COMMANDS,
    N_POSES,
    POSE_DIM,
    SCENE_KV,
    SCENE_KV_GRAPH,
    SCENE_TOKENS,
    STATUS_DIM,
    TRAJECTORY,
)
from runtime.manifest import (
    MANIFEST_FORMAT,
    graph_names,
    scene_kv_shape,
    check_alpha,
    check_threshold,
    expected_signature,
    sha256_file,
    write_manifest,
)
from runtime.preprocess import DEFAULT_INTERPOLATION, DEFAULT_JPEG_DECODE, Preprocessing
from scenes.atomic import atomic_path

OPSET = 20  # torchlib's ops are written for 18; 20 keeps SDPA as MatMul/Softmax, which the INT8 pipeline needs
EXAMPLE_N = 64  # candidates in the traced example: >= 2 so the axis stays symbolic (0/1 specialisation)
EXAMPLE_B = 2  # scenes in the encoder's traced example, for the same reason
PARITY_N = (1, 7, 64)  # candidate counts compared against torch
PARITY_ATOL = 1e-4  # max abs difference allowed on every output (FP32)
FILES = {g: f"{g}.onnx" for g in GRAPH_NAMES + (SCENE_KV_GRAPH,)}
_ARCH_FREE = ("image_size", "dropout", "refine_target", "layerscale_init")  # may differ from the preset

def matching_profile(cfg: ModelConfig) -> str:
    """The name of the profile whose preset and image size this config has, else "custom"."""
    for name, prof in PROFILES.items():
        preset = PRESETS[prof.preset]()
        size = prof.image_size or preset.image_size
        if not _arch_diff(cfg, preset) and tuple(cfg.image_size) == tuple(size):
            return name
    return "custom"


def apply_profile(model: DriveVer, profile: str | None, image_size: tuple[int, int] | None = None) -> DriveVer:
    """Check the model's architecture against the profile's preset; resize the encoder if the profile says so.

    `image_size` (H, W): the edge profile's encoder input instead of its preset (export.profiles.edge_image_size)."""
    if image_size is not None and profile != "edge":
        raise ValueError(f"image_size {tuple(image_size)} goes with profile 'edge' (the one whose input size is "
                         f"chosen per machine), got profile {profile!r}")
    if profile is None:
        return model
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}, expected one of {sorted(PROFILES)}")
    prof = PROFILES[profile]
    diff = _arch_diff(model.cfg, PRESETS[prof.preset]())
    if diff:
        raise ValueError(f"the checkpoint is not a {prof.preset!r} model (profile {profile!r}): {'; '.join(diff)}")
    size = tuple(image_size) if image_size is not None else prof.image_size
    if size is not None and tuple(size) != tuple(model.cfg.image_size):
        return resize_encoder(model, size)
    return model


def resize_encoder(model: DriveVer, image_size: tuple[int, int]) -> DriveVer:
    """The same weights at another input size: the patch position table is resampled (bicubic, antialiased)."""
    cfg = replace(model.cfg, image_size=tuple(int(v) for v in image_size))  # validates the size
    new = DriveVer(cfg).eval()
    state = dict(model.state_dict())
    key = "encoder.vit.pos_embed"
    (gh, gw), (nh, nw) = model.cfg.grid, cfg.grid
    pos = state[key]  # (1, gh*gw, D)
    d = pos.shape[-1]
    grid = pos.reshape(1, gh, gw, d).permute(0, 3, 1, 2).float()  # (1, D, gh, gw)
    grid = F.interpolate(grid, size=(nh, nw), mode="bicubic", antialias=True, align_corners=False)
    state[key] = grid.permute(0, 2, 3, 1).reshape(1, nh * nw, d).to(pos.dtype)
    new.load_state_dict(state, strict=True)
    return new


def export_onnx(checkpoint: str | os.PathLike, out_dir: str | os.PathLike, profile: str | None = None, *,
                threshold: float | None = None, alpha: float | None = None, check_encoder: bool = True,
                realtime_budget_ms: float | None = None, lora_fold: bool = True, shared_kv: bool = False,
                image_size: tuple[int, int] | None = None, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Export a checkpoint to out_dir (three graphs, four with `shared_kv`, + manifest.json); returns the manifest.
    `image_size` (H, W): the edge profile's encoder input (apply_profile)."""
    checkpoint = Path(checkpoint)
    ckpt = load_checkpoint(checkpoint)
    log(f"loaded {checkpoint} ({ckpt.config.image_size[0]}x{ckpt.config.image_size[1]} per camera)")
    source = {"file": checkpoint.name, "sha256": sha256_file(checkpoint)}
    return export_model(ckpt.model, out_dir, profile, threshold=threshold, alpha=alpha,
                        check_encoder=check_encoder, source=source, realtime_budget_ms=realtime_budget_ms,
                        lora_fold=lora_fold, shared_kv=shared_kv, encoder_weights=ckpt.extra.get("encoder_weights"),
                        image_size=image_size, log=log)


def export_random(out_dir: str | os.PathLike, profile: str, seed: int = 0, *, threshold: float | None = None,
                  alpha: float | None = None, check_encoder: bool = True, realtime_budget_ms: float | None = None,
                  lora_fold: bool = True, shared_kv: bool = False, encoder: str | os.PathLike | None = None,
                  allow_partial: bool = False, image_size: tuple[int, int] | None = None,
                  log: Callable[[str], None] = print) -> dict[str, Any]:
    """A complete onnx_dir of `profile` with seeded random weights, so `drivever profile` can be run on a target
    machine before any training; the manifest says `trained: false` and the Verifier warns when it loads one.
    `encoder`: a file whose weights replace the encoder's (models.token_encoder.load_weights_into: a DriveVer file,
    a DrivoR checkpoint, DINOv2), recorded as the manifest's `encoder_weights`.

    The weights are "lively" (models.verifier.liven_random_weights: LayerScale 1, visible scene registers,
    non-zero LoRA-B) so the scene tokens depend on the image, as a trained model's do; latency does not depend on
    the values.
    """
    model = random_weights_model(profile, seed)
    log(f"random weights (seed {seed}) for profile {profile!r}: untrained, for profiling only")
    weights = None
    if encoder is not None:
        from models.token_encoder import load_weights_into

        weights = load_weights_into(model.encoder, encoder, allow_partial=allow_partial)
        log(f"encoder weights from {weights['file']} ({weights['layout']}, sha256 {weights['sha256'][:12]})")
    source = {"random_weights": True, "seed": seed}
    return export_model(model, out_dir, profile, threshold=threshold, alpha=alpha, check_encoder=check_encoder,
                        source=source, realtime_budget_ms=realtime_budget_ms, trained=False, lora_fold=lora_fold,
                        shared_kv=shared_kv, encoder_weights=weights, image_size=image_size, log=log)


def random_weights_model(profile: str, seed: int = 0) -> DriveVer:
    """The profile preset's architecture with seeded "lively" random weights (same seed, same weights)."""
    from models.verifier import liven_random_weights

    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}, expected one of {sorted(PROFILES)}")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    torch.manual_seed(seed)
    return liven_random_weights(DriveVer(PRESETS[PROFILES[profile].preset]()).eval())


def fold_lora(model: DriveVer) -> DriveVer:
    """A copy whose LoRA updates are merged into the fused qkv weights: W_q += B_q A_q, W_v += B_v A_v.

    `F.linear(x, W) + B(A(x)) == F.linear(x, W + B A)`, so the encoder graph loses the four rank-r MatMuls and two
    Adds per block (small FP32 kernels that INT8 calibration keeps in float) at no change in the function; the
    product is formed in float64 and rounded once.
    """
    folded = copy.deepcopy(model)
    with torch.no_grad():
        for block in folded.encoder.vit.blocks:
            qkv = block.attn.qkv
            if not qkv.rank:
                continue
            d = qkv.dim
            w = qkv.weight.double()
            w[:d] += qkv.lora_b_q.weight.double() @ qkv.lora_a_q.weight.double()
            w[2 * d:] += qkv.lora_b_v.weight.double() @ qkv.lora_a_v.weight.double()
            qkv.weight.copy_(w.to(qkv.weight.dtype))
            for name in ("lora_a_q", "lora_b_q", "lora_a_v", "lora_b_v"):
                delattr(qkv, name)
            qkv.rank = 0
    return folded


def fold_layerscale(model: DriveVer) -> DriveVer:
    """A copy whose LayerScale gammas are merged into the Linear before them: `g * (x W^T + b)` becomes
    `x (diag(g) W)^T + g b` for attn.proj (ls1) and mlp.fc2 (ls2), and the LayerScale turns into an identity, so
    the encoder graph loses two elementwise Mul nodes per block (ORT fuses none of them)."""
    folded = copy.deepcopy(model)
    with torch.no_grad():
        for block in folded.encoder.vit.blocks:
            for ls, lin in ((block.ls1, block.attn.proj), (block.ls2, block.mlp.fc2)):
                g = ls.gamma.double()
                lin.weight.copy_((lin.weight.double() * g[:, None]).to(lin.weight.dtype))
                lin.bias.copy_((lin.bias.double() * g).to(lin.bias.dtype))
            block.ls1, block.ls2 = torch.nn.Identity(), torch.nn.Identity()
    return folded


def export_model(model: DriveVer, out_dir: str | os.PathLike, profile: str | None = None, *,
                 threshold: float | None = None, alpha: float | None = None, check_encoder: bool = True,
                 images: np.ndarray | None = None, source: dict | None = None,
                 realtime_budget_ms: float | None = None, trained: bool = True, lora_fold: bool = True,
                 shared_kv: bool = False, encoder_weights: dict | None = None,
                 image_size: tuple[int, int] | None = None, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Export a DriveVer model (see export_onnx); `images` (B, 4, 3, H, W) normalised feed the encoder check;
    `image_size` (H, W) is the edge profile's encoder input (apply_profile).

    `encoder_weights`: where the encoder's pretrained weights came from (file, sha256, layout: the token cache's
    record, models/pretrained.py), written to the manifest as `encoder_weights` (absent when None).

    `shared_kv` adds scene_kv.onnx (both heads' cross-attention K/V of the scene tokens, export/kv_graphs.py)
    and exports the heads to take its output instead of the scene tokens (manifest "scene_kv").

    `trained=False` marks the manifest as untrained (random weights: latency profiling only). `lora_fold` merges
    LoRA into qkv (`fold_lora`) and LayerScale into the Linear before it (`fold_layerscale`) in the exported
    graphs; the parity check compares them with the unfolded model."""
    threshold = DEFAULT_THRESHOLD if threshold is None else check_threshold(threshold)
    budget = DEFAULT_REALTIME_BUDGET_MS if realtime_budget_ms is None else float(realtime_budget_ms)
    if not (math.isfinite(budget) and budget > 0):
        raise ValueError(f"realtime_budget_ms must be a finite number > 0, got {realtime_budget_ms!r}")
    alpha = DEFAULT_ALPHA if alpha is None else check_alpha(alpha)
    original_size = tuple(model.cfg.image_size)
    model = apply_profile(model.eval(), profile, image_size)
    cfg = model.cfg
    profile_name = profile or matching_profile(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    graph_model = fold_layerscale(fold_lora(model)) if lora_fold else model
    for g in graph_names(_contract(cfg, shared_kv)):
        log(f"exporting {g} (opset {OPSET})")
        export_graph(graph_model, g, out_dir / FILES[g], shared_kv=shared_kv)
        onnx.checker.check_model(str(out_dir / FILES[g]), full_check=True)
    manifest = build_manifest(model, out_dir, profile_name, threshold, alpha, source, shared_kv)
    manifest["realtime_budget_ms"] = budget  # read by `drivever profile` for its verdict
    manifest["trained"] = bool(trained)  # False: random weights; runtime.Verifier warns on load
    if encoder_weights is not None:  # absent otherwise, so a manifest without provenance keeps its bytes
        manifest["encoder_weights"] = encoder_weights
    manifest["export_transforms"] = {"lora_folded_into_qkv": bool(lora_fold and cfg.lora_rank > 0),
                                     "layerscale_folded_into_linear": bool(lora_fold)}
    if original_size != tuple(cfg.image_size):
        manifest["image_size_override"] = {"from": list(original_size), "to": list(cfg.image_size),
                                           "pos_embed": "bicubic, antialiased"}
    write_manifest(out_dir, manifest)
    log("checking against torch")
    report = check_parity(model, out_dir, images=images, check_encoder=check_encoder, shared_kv=shared_kv)
    manifest["export_check"] = report
    write_manifest(out_dir, manifest)
    from runtime.verifier import Verifier  # the runtime's own load checks the manifest against the graphs

    Verifier(out_dir, threads=1)
    log(f"wrote {out_dir} (max abs diff vs torch: " +
        ", ".join(f"{k} {v:.2e}" for k, v in report["max_abs_diff"].items()) + ")")
    return manifest


def _graph_module(model: DriveVer, graph: str, shared_kv: bool = False) -> torch.nn.Module:
    from export.kv_graphs import SceneKVGraph, with_given_kv

    if shared_kv and graph in ("confidence", "refinement"):
        model = with_given_kv(model)
    return {"encoder": EncoderGraph, "confidence": ConfidenceGraph, "refinement": RefinementGraph,
            SCENE_KV_GRAPH: SceneKVGraph}[graph](model).eval()


def example_inputs(cfg: ModelConfig, graph: str, n: int = EXAMPLE_N, b: int = EXAMPLE_B, seed: int = 0):
    """Random, realistically scaled example inputs of one graph."""
    g = torch.Generator().manual_seed(seed)
    if graph == "encoder":
        return (torch.randn(b, len(cfg.camera_order), 3, *cfg.image_size, generator=g),)
    tokens = torch.randn(1, cfg.n_scene_tokens, cfg.d_model, generator=g)
    traj = torch.randn(n, N_POSES, POSE_DIM, generator=g) * torch.tensor([10.0, 3.0, 0.3])
    status = torch.randn(1, STATUS_DIM, generator=g) * torch.tensor([5.0, 0.5, 1.0, 1.0])
    command = command_one_hot(torch.randint(0, N_COMMANDS, (1,), generator=g))
    return tokens, traj, status, command


def export_graph(model: DriveVer, graph: str, path: Path, opset: int = OPSET, shared_kv: bool = False) -> None:
    """torch.onnx.export (dynamo) of one graph into a single .onnx file with named inputs/outputs/axes."""
    from export.kv_graphs import scene_kv

    ins, outs = expected_signature(_contract(model.cfg, shared_kv), graph)
    args = example_inputs(model.cfg, graph)
    if graph == "encoder":
        dynamic = ({0: "B"},)
    elif graph == SCENE_KV_GRAPH:
        args, dynamic = args[:1], (None,)
    else:
        if shared_kv:
            with torch.no_grad():
                args = (scene_kv(model, args[0]),) + args[1:]
        dynamic = (None, {0: "N"}, None, None)
    # the exporter logs a warning per torchvision op it cannot register; our graphs use none of them
    registration_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration_log.level
    registration_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prog = torch.onnx.export(_graph_module(model, graph, shared_kv), args, input_names=[s.name for s in ins],
                                     output_names=[s.name for s in outs], dynamo=True, dynamic_shapes=dynamic,
                                     opset_version=opset, optimize=True, verbose=False)
    finally:
        registration_log.setLevel(level)
    with atomic_path(path) as tmp:
        prog.save(str(tmp))  # one file: external data only above 2 GB


def _contract(cfg: ModelConfig, shared_kv: bool = False) -> dict[str, Any]:
    out = {"image_size": list(cfg.image_size), "camera_order": list(cfg.camera_order),
           "contract": {"n_poses": N_POSES, "pose_dim": POSE_DIM, "status_dim": STATUS_DIM,
                        "n_commands": N_COMMANDS, "n_scene_tokens": cfg.n_scene_tokens, "token_dim": cfg.d_model}}
    if shared_kv:
        out["scene_kv"] = {"graph": SCENE_KV_GRAPH, "shape": list(scene_kv_shape(
            cfg.to_dict(), cfg.n_scene_tokens, cfg.d_model))}
    return out


def build_manifest(model: DriveVer, out_dir: Path, profile: str, threshold: float, alpha: float,
                   source: dict | None, shared_kv: bool = False) -> dict[str, Any]:
    cfg = model.cfg
    base = _contract(cfg, shared_kv)
    graphs = {}
    for g in graph_names(base):
        ins, outs = expected_signature(base, g)
        graphs[g] = {"file": FILES[g], "sha256": sha256_file(out_dir / FILES[g]),
                     "inputs": [s.to_dict() for s in ins], "outputs": [s.to_dict() for s in outs]}
    parts = parameter_breakdown(model)
    counts = {"model": parts, "graphs": {
        "encoder": sum(p.numel() for p in model.encoder.parameters()),
        "confidence": sum(p.numel() for p in model.trajectory_encoder.parameters())
        + sum(p.numel() for p in model.confidence_branch.parameters()),
        "refinement": sum(p.numel() for p in model.trajectory_encoder.parameters())
        + sum(p.numel() for p in model.refinement_branch.parameters()),
    }}
    import cv2
    import onnxscript

    return {
        "format": MANIFEST_FORMAT,
        "profile": profile,
        "model_config": cfg.to_dict(),
        "image_size": base["image_size"],
        "camera_order": base["camera_order"],
        "normalization": {"scale": 1.0 / 255.0, "mean": list(IMAGE_MEAN), "std": list(IMAGE_STD)},
        "preprocessing": {"decode": "cv2.imdecode, BGR -> RGB; JPEG files at the largest DCT reduction "
                                    "(IMREAD_REDUCED_COLOR_2/4/8) that covers image_size when jpeg_decode is reduced",
                          "jpeg_decode": DEFAULT_JPEG_DECODE, "resize": "cv2.resize of the uint8 image",
                          "interpolation": DEFAULT_INTERPOLATION, "layout": "(cameras, 3, H, W) float32"},
        "threshold": threshold,
        "alpha": alpha,
        "refine_target": cfg.refine_target,
        "opset": OPSET,
        "precision": "fp32",
        "contract": base["contract"],
        **({"scene_kv": base["scene_kv"]} if shared_kv else {}),
        "graphs": {"fp32": graphs},
        "parameter_counts": counts,
        "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": ort.__version__,
                     "onnxscript": onnxscript.__version__, "numpy": np.__version__, "opencv": cv2.__version__,
                     "python": platform.python_version()},
        "source_checkpoint": source,
    }


@torch.no_grad()
def check_parity(model: DriveVer, out_dir: Path, images: np.ndarray | None = None, check_encoder: bool = True,
                 n_values=PARITY_N, atol: float = PARITY_ATOL, shared_kv: bool = False) -> dict[str, Any]:
    """Max abs difference ONNX Runtime vs torch for every output; raises ValueError above atol.

    With `shared_kv` the heads run on scene_kv.onnx's output and are compared with the torch heads on the tokens."""
    from runtime.session import inference_session

    cfg = model.cfg
    sess = {g: inference_session(out_dir / FILES[g]) for g in graph_names(_contract(cfg, shared_kv))}
    diffs: dict[str, float] = {}
    tokens = None
    if check_encoder:
        x = torch.from_numpy(np.ascontiguousarray(images, dtype=np.float32)) if images is not None \
            else example_inputs(cfg, "encoder", b=1)[0]
        ref = EncoderGraph(model)(x).numpy()
        got = sess["encoder"].run(None, {IMAGES: x.numpy()})[0]
        diffs["encoder"] = _maxdiff(got, ref)
        tokens = torch.from_numpy(ref[:1])
    for n in n_values:
        t, traj, status, cmd = example_inputs(cfg, "confidence", n=n, seed=n)
        t = tokens if tokens is not None else t
        feeds = {SCENE_TOKENS: t.numpy(), TRAJECTORY: traj.numpy(), EGO_STATUS: status.numpy(), COMMAND: cmd.numpy()}
        if shared_kv:
            from export.kv_graphs import scene_kv

            kv = sess[SCENE_KV_GRAPH].run(None, {SCENE_TOKENS: feeds.pop(SCENE_TOKENS)})[0]
            diffs[f"{SCENE_KV_GRAPH}@N={n}"] = _maxdiff(kv, scene_kv(model, t).numpy())
            feeds[SCENE_KV] = kv
        for g, cls in (("confidence", ConfidenceGraph), ("refinement", RefinementGraph)):
            ref = cls(model)(t, traj, status, cmd).numpy()
            got = sess[g].run(None, feeds)[0]
            if got.shape != ref.shape:
                raise ValueError(f"{g}.onnx at N={n}: output shape {got.shape}, torch {ref.shape}")
            diffs[f"{g}@N={n}"] = _maxdiff(got, ref)
    bad = {k: v for k, v in diffs.items() if not v <= atol}
    if bad:
        raise ValueError(f"ONNX Runtime differs from torch by more than {atol}: {bad}")
    return {"atol": atol, "n_values": list(n_values), "encoder_checked": bool(check_encoder),
            "max_abs_diff": diffs}


def _maxdiff(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return math.inf
    return float(np.max(np.abs(a.astype(np.float64) - b.astype(np.float64)), initial=0.0))


def _arch_diff(cfg: ModelConfig, preset: ModelConfig) -> list[str]:
    return [f"{f.name} {getattr(cfg, f.name)!r} (preset {getattr(preset, f.name)!r})" for f in fields(ModelConfig)
            if f.name not in _ARCH_FREE and getattr(cfg, f.name) != getattr(preset, f.name)]


def torch_preprocess(images: dict, cfg: ModelConfig) -> torch.Tensor:
    """The torch side's image pipeline: the runtime's numpy preprocessing, wrapped -> (1, 4, 3, H, W)."""
    pre = Preprocessing(cfg.image_size, cfg.camera_order, IMAGE_MEAN, IMAGE_STD, DEFAULT_INTERPOLATION)
    return torch.from_numpy(pre(images))[None]
