"""Load DINOv2 weights (timm .safetensors or Meta .pth) and DrivoR checkpoints into a SceneEncoder, and say what
was loaded from where (`EncoderWeights`: file name, sha256, layout), for the token cache and the ONNX manifest.

Local files only; nothing is ever downloaded. `load_encoder_weights` detects the file's layout
(drivor-reference.md section 5):
- `drivor`: a DrivoR checkpoint (Lightning's `agent._drivor_model.` prefix, DrivoR's renamed `_drivor_model.`, or
  none): the ViT (with its LoRA factors when DrivoR trained with LoRA), the neck and the per-camera scene
  registers; the decoders and heads are not the encoder and are counted as ignored. When the config has no LoRA
  (lora_rank 0) DrivoR's LoRA updates are merged into the qkv weights, which computes the same function;
- `dinov2-timm`: timm's `vit_*_patch14_reg4_dinov2` state dict (`model.safetensors`);
- `dinov2-meta`: Meta's `dinov2_vits14_reg4_pretrain.pth`, converted to timm's layout as timm does.
A DINOv2 file holds the ViT only: the position table is resampled to the config's grid (bicubic, antialias, as
timm and DrivoR do); LoRA factors, scene registers and the neck keep the encoder's own values.

A file that does not match the encoder is refused with every missing and mis-shaped key (the encoder's names)
and every unexpected key (the file's names) listed, unless the caller asks for a partial load
(allow_partial=True): then the tensors that fit are loaded, the rest keep the encoder's values, and the same
lists are recorded in the returned `EncoderWeights`.
"""
from __future__ import annotations

import math
import os
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F

from models.const import DRIVOR_CAMERA_ORDER
from models.encoder import SceneEncoder
from models.safetensors_io import read_safetensors
from runtime.manifest import sha256_file

DRIVOR, DINOV2_TIMM, DINOV2_META = "drivor", "dinov2-timm", "dinov2-meta"
LAYOUTS = {DRIVOR: "DrivoR checkpoint", DINOV2_TIMM: "DINOv2, timm layout", DINOV2_META: "DINOv2, Meta layout"}
DRIVOR_PREFIXES = ("agent._drivor_model.", "_drivor_model.")  # Lightning's, and DrivoR's renamed one
DRIVOR_BACKBONE = "image_backbone."
DRIVOR_VIT_LORA = "image_backbone.model.lora_vit."  # the timm ViT inside DrivoR's LoRA wrapper
DRIVOR_VIT = "image_backbone.model."  # the timm ViT when DrivoR trained without LoRA
DRIVOR_NECK = "image_backbone.neck."
_DRIVOR_LORA = {"linear_a_q": "lora_a_q", "linear_b_q": "lora_b_q", "linear_a_v": "lora_a_v", "linear_b_v": "lora_b_v"}


class PartialLoadError(ValueError):
    """A weights file that does not fully match the encoder, refused (the message lists every bad key)."""


@dataclass(frozen=True)
class EncoderWeights:
    """Provenance of an encoder's pretrained weights: which file (name, sha256), its layout, and what of it landed."""

    file: str  # file name
    sha256: str  # of the whole file
    layout: str  # one of LAYOUTS
    loaded: int  # tensors of the encoder loaded from the file
    prefix: str = ""  # DrivoR: the key prefix stripped
    missing: tuple[str, ...] = ()  # encoder tensors the file lacks (kept the encoder's values)
    unexpected: tuple[str, ...] = ()  # file tensors of the encoder's part with no place in it (not loaded)
    mismatched: tuple[str, ...] = ()  # "name: file (shape) vs model (shape)" (kept the encoder's values)
    ignored: int = 0  # DrivoR: tensors that are not the encoder (decoders, heads)
    notes: tuple[str, ...] = field(default_factory=tuple)  # conversions made (resampling, reordering, LoRA merge)

    @property
    def partial(self) -> bool:
        return bool(self.missing or self.unexpected or self.mismatched)

    def to_dict(self) -> dict:
        """Plain JSON-able record (for the token cache index and the ONNX manifest)."""
        return {"file": self.file, "sha256": self.sha256, "layout": self.layout, "prefix": self.prefix,
                "loaded": self.loaded, "missing": list(self.missing), "unexpected": list(self.unexpected),
                "mismatched": list(self.mismatched), "ignored": self.ignored, "notes": list(self.notes)}

    def describe(self) -> str:
        """One line for logs."""
        extra = f", {self.ignored} non-encoder tensors ignored" if self.ignored else ""
        part = (f"; PARTIAL: {len(self.missing)} missing, {len(self.unexpected)} unexpected, {len(self.mismatched)} "
                f"mis-shaped" if self.partial else "")
        return (f"encoder weights {self.file} ({LAYOUTS[self.layout]}, sha256 {self.sha256[:12]}, {self.loaded} "
                f"tensors{extra}{part})")


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Read a flat {name: tensor} dict from .safetensors (own reader) or a torch file (weights_only=True)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    if path.suffix == ".safetensors":
        return read_safetensors(path)
    with open(path, "rb") as f:
        head = f.read(4)
    if head != b"PK\x03\x04" and head[:1] != b"\x80":  # torch.save writes a zip archive; older files, a pickle
        raise ValueError(f"{path}: not a weights file: neither .safetensors nor a torch file (a zip archive or a "
                         f"pickle); expected a DrivoR checkpoint or DINOv2 weights (timm .safetensors, Meta .pth)")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise ValueError(f"{path}: not loadable with weights_only=True; it holds non-tensor objects (e.g. Lightning "
                         f"hyper-parameters): save its state_dict alone in a trusted environment ({e})") from None
    for wrapper in ("state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(wrapper), dict):
            obj = obj[wrapper]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ValueError(f"{path}: expected a flat state dict of tensors")
    return dict(obj)


def detect_layout(sd: dict[str, torch.Tensor], what: str = "state dict") -> str:
    """DRIVOR, DINOV2_META or DINOV2_TIMM from the key names; anything else is a ValueError naming some keys."""
    keys = list(sd)
    if any(k.startswith(p) for k in keys for p in DRIVOR_PREFIXES) or any(k.startswith(DRIVOR_BACKBONE) for k in keys):
        return DRIVOR
    if "mask_token" in sd or "register_tokens" in sd:
        return DINOV2_META
    if "cls_token" in sd and "patch_embed.proj.weight" in sd:
        return DINOV2_TIMM
    hint = ""
    if any(k.startswith("embeddings.") for k in keys):
        hint = ("; it looks like a Hugging Face transformers Dinov2Model (embeddings.*, encoder.layer.*): use timm's "
                "model.safetensors or Meta's .pth")
    elif any(k.startswith(("vit.", "encoder.vit.")) for k in keys):
        hint = "; it looks like a DriveVer encoder or model file: load it with models.planners.load_encoder"
    raise ValueError(f"{what}: not a DrivoR checkpoint (keys under {DRIVOR_PREFIXES} or {DRIVOR_BACKBONE!r}) nor "
                     f"DINOv2 weights (timm: cls_token + patch_embed.proj.weight; Meta: mask_token or "
                     f"register_tokens); its first keys are {keys[:6]}{hint}")


def meta_to_timm(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Convert DINOv2's own layout to timm's (drivor-reference.md 5.3); a timm-layout dict is returned as is.

    Meta layout (recognised by `mask_token` or `register_tokens`): fold pos_embed[:, 0] into cls_token, keep
    pos_embed[:, 1:], rename register_tokens -> reg_token, drop mask_token, un-chunk `blocks.{c}.{i}.`.
    """
    if "mask_token" not in sd and "register_tokens" not in sd:
        return dict(sd)
    out = {}
    for k, v in sd.items():
        if k == "mask_token":
            continue
        m = re.match(r"blocks\.\d+\.(\d+)\.(.*)", k)  # block_chunks > 0 nests blocks one level deeper
        out[f"blocks.{m.group(1)}.{m.group(2)}" if m else k] = v
    if "register_tokens" in out:
        out["reg_token"] = out.pop("register_tokens")
    if "pos_embed" in out and "cls_token" in out:
        pos = out["pos_embed"]
        out["cls_token"] = out["cls_token"] + pos[:, :1]
        out["pos_embed"] = pos[:, 1:]
    return out


def resample_pos_embed(pos: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """(1, s*s, D) square table -> (1, gh*gw, D): bicubic with antialias, in float32, as timm and DINOv2 do."""
    n, d = pos.shape[1], pos.shape[2]
    s = math.isqrt(n)
    if s * s != n:
        raise ValueError(f"pos_embed has {n} entries, not a square grid; cannot resample to {grid}")
    if (s, s) == tuple(grid):
        return pos
    x = pos.reshape(1, s, s, d).permute(0, 3, 1, 2).float()  # (1, D, s, s)
    x = F.interpolate(x, size=tuple(grid), mode="bicubic", antialias=True, align_corners=False)
    return x.permute(0, 2, 3, 1).reshape(1, grid[0] * grid[1], d).to(pos.dtype)


def load_encoder_weights(encoder: SceneEncoder, path: str | os.PathLike, *, allow_partial: bool) -> EncoderWeights:
    """Load a DrivoR checkpoint or DINOv2 weights (layout detected) into `encoder`; see the module docstring."""
    return _load(encoder, path, allow_partial, LAYOUTS)


def load_dinov2(encoder: SceneEncoder, path: str | os.PathLike, *, allow_partial: bool = False) -> EncoderWeights:
    """Load DINOv2 weights (timm or Meta layout) into encoder.vit, resampling the position table to its grid."""
    return _load(encoder, path, allow_partial, (DINOV2_TIMM, DINOV2_META))


def load_drivor_encoder(encoder: SceneEncoder, path: str | os.PathLike, *,
                        allow_partial: bool = False) -> EncoderWeights:
    """Load the encoder part of a DrivoR checkpoint (ViT + LoRA, neck, scene_embeds); its other keys are ignored.

    DrivoR's scene_embeds rows are in its camera order (F0, B0, L0, R0); they are reordered to the config's.
    The stored position table must already match the config's grid (DrivoR stores the resampled table).
    """
    return _load(encoder, path, allow_partial, (DRIVOR,))


@dataclass
class _Plan:
    """What a file offers the encoder: tensors under the encoder's names, and the file's leftovers."""

    tensors: dict  # encoder key -> tensor from the file
    expected: dict  # encoder key -> the encoder's tensor, for every key the file should provide
    unexpected: list  # file keys of the encoder's part that have no place in it
    prefix: str = ""
    ignored: int = 0
    notes: list = field(default_factory=list)


def _load(encoder: SceneEncoder, path, allow_partial: bool, layouts) -> EncoderWeights:
    path = Path(path)
    raw = read_state_dict(path)
    layout = detect_layout(raw, str(path))
    if layout not in layouts:
        raise ValueError(f"{path} is a {LAYOUTS[layout]}, expected {' or '.join(LAYOUTS[x] for x in layouts)}")
    plan = _drivor_plan(encoder, raw) if layout == DRIVOR else _dinov2_plan(encoder, raw)
    missing = sorted(set(plan.expected) - set(plan.tensors))
    mismatched = [f"{k}: file {tuple(plan.tensors[k].shape)} vs model {tuple(plan.expected[k].shape)}"
                  for k in sorted(set(plan.expected) & set(plan.tensors))
                  if plan.tensors[k].shape != plan.expected[k].shape]
    unexpected = sorted(plan.unexpected)
    fitting = [k for k in plan.expected if k in plan.tensors and plan.tensors[k].shape == plan.expected[k].shape]
    what = f"{path} ({LAYOUTS[layout]}{f', prefix {plan.prefix!r}' if plan.prefix else ''})"
    if (missing or unexpected or mismatched) and not allow_partial:
        raise PartialLoadError(f"{what} does not match the encoder: missing keys {missing}, unexpected keys "
                               f"{unexpected}, shape mismatches {mismatched}; refusing a partial load "
                               f"(allow_partial=True loads the {len(fitting)} tensors that fit and keeps the "
                               f"encoder's own values for the rest)")
    own = encoder.state_dict(keep_vars=True)
    with torch.no_grad():
        for k in fitting:
            own[k].copy_(plan.tensors[k].to(own[k].dtype))
    return EncoderWeights(file=path.name, sha256=sha256_file(path), layout=layout, loaded=len(fitting),
                          prefix=plan.prefix, missing=tuple(missing), unexpected=tuple(unexpected),
                          mismatched=tuple(mismatched), ignored=plan.ignored, notes=tuple(plan.notes))


def _dinov2_plan(encoder: SceneEncoder, raw: dict) -> _Plan:
    """DINOv2 into encoder.vit (timm names = ours): Meta converted, the position table resampled to the grid."""
    sd = meta_to_timm(raw)
    notes = []
    if "mask_token" in raw or "register_tokens" in raw:
        notes.append("Meta layout converted to timm's (cls position folded into cls_token, register_tokens -> "
                     "reg_token, mask_token dropped)")
    grid = encoder.vit.grid
    pos = sd.get("pos_embed")
    s = math.isqrt(pos.shape[1]) if pos is not None and pos.dim() == 3 else 0
    if s and s * s == pos.shape[1] and pos.shape[1] != grid[0] * grid[1]:  # else a mismatch, if any, is listed
        sd["pos_embed"] = resample_pos_embed(pos, grid)
        notes.append(f"pos_embed resampled from {s}x{s} to {grid[0]}x{grid[1]} (bicubic, antialias)")
    notes.append("LoRA factors, scene registers and neck are not in DINOv2: the encoder's own values are kept")
    expected = {k: v for k, v in encoder.state_dict().items() if k.startswith("vit.") and ".lora_" not in k}
    tensors = {f"vit.{k}": v for k, v in sd.items()}
    unexpected = [k for k in sd if f"vit.{k}" not in expected]
    return _Plan({k: v for k, v in tensors.items() if k in expected}, expected, unexpected, notes=notes)


def _drivor_plan(encoder: SceneEncoder, raw: dict) -> _Plan:
    """DrivoR's encoder part under our names (ViT, LoRA, neck, scene_embeds); decoders and heads ignored."""
    prefix = next((p for p in DRIVOR_PREFIXES if any(k.startswith(p) for k in raw)), "")
    sd = {k[len(prefix):]: v for k, v in raw.items() if k.startswith(prefix)}
    ignored = len(raw) - len(sd)  # keys outside the DrivoR model (none in DrivoR's own files)
    tensors: dict[str, torch.Tensor] = {}
    source: dict[str, str] = {}  # encoder key -> the file key it came from
    unexpected: list[str] = []
    for k, v in sd.items():
        ours = None
        if k.startswith(DRIVOR_VIT_LORA) or k.startswith(DRIVOR_VIT):
            name = k[len(DRIVOR_VIT_LORA if k.startswith(DRIVOR_VIT_LORA) else DRIVOR_VIT):]
            name = name.replace(".attn.qkv.qkv.", ".attn.qkv.")
            for theirs, mine in _DRIVOR_LORA.items():
                name = name.replace(f".attn.qkv.{theirs}.", f".attn.qkv.{mine}.")
            ours = "vit." + name
        elif k.startswith(DRIVOR_NECK):
            ours = "neck." + k[len(DRIVOR_NECK):]
        elif k == "scene_embeds":
            ours = k
        if ours is not None:
            tensors[ours], source[ours] = v, prefix + k
        elif k.startswith(DRIVOR_BACKBONE):
            unexpected.append(prefix + k)  # part of the image backbone we do not have (e.g. compress_fc_layer)
        else:
            ignored += 1  # decoders, heads, ego encoding: not the encoder
    notes = []
    lora = sorted(k for k in tensors if ".attn.qkv.lora_" in k)
    if lora and encoder.cfg.lora_rank == 0:
        notes.append(_merge_lora(tensors, encoder.vit.blocks[0].attn.qkv.dim))
    emb = tensors.get("scene_embeds")
    order = encoder.cfg.camera_order
    if emb is not None and emb.dim() == 4 and emb.shape[1] == len(DRIVOR_CAMERA_ORDER):
        if sorted(order) != sorted(DRIVOR_CAMERA_ORDER):
            raise ValueError(f"camera_order {order} is not a permutation of DrivoR's {DRIVOR_CAMERA_ORDER}")
        tensors["scene_embeds"] = emb[:, [DRIVOR_CAMERA_ORDER.index(c) for c in order]]
        if tuple(order) != DRIVOR_CAMERA_ORDER:
            notes.append(f"scene_embeds reordered from DrivoR's cameras {DRIVOR_CAMERA_ORDER} to {tuple(order)}")
    expected = encoder.state_dict()
    unexpected += [source[k] for k in tensors if k not in expected]
    return _Plan({k: v for k, v in tensors.items() if k in expected}, expected, unexpected, prefix, ignored, notes)


def _merge_lora(tensors: dict, dim: int) -> str:
    """Fold each block's q and v LoRA updates into its fused qkv weight (W_q += B_q A_q, W_v += B_v A_v), in place:
    the same function for a config without LoRA (DrivoR's LoRA has no scaling, drivor-reference.md 2.3)."""
    blocks = sorted({int(m.group(1)) for k in tensors if (m := re.match(r"vit\.blocks\.(\d+)\.attn\.qkv\.lora_", k))})
    rank = None
    for i in blocks:
        base = f"vit.blocks.{i}.attn.qkv."
        w = tensors.get(base + "weight")
        parts = {n: tensors.pop(base + f"lora_{n}.weight", None) for n in ("a_q", "b_q", "a_v", "b_v")}
        if w is None or any(p is None for p in parts.values()) or w.shape[0] != 3 * dim:
            raise ValueError(f"block {i}: cannot merge DrivoR's LoRA into qkv: it needs qkv.qkv.weight (3*{dim}, "
                             f"{dim}) and all of linear_a_q, linear_b_q, linear_a_v, linear_b_v")
        merged = w.double().clone()
        merged[:dim] += parts["b_q"].double() @ parts["a_q"].double()
        merged[2 * dim:] += parts["b_v"].double() @ parts["a_v"].double()
        tensors[base + "weight"] = merged.to(w.dtype)
        rank = parts["a_q"].shape[0]
    return f"LoRA (rank {rank}, {len(blocks)} blocks) merged into qkv: the config has lora_rank 0"
