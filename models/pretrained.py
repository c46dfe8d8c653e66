"""Load DINOv2 weights (timm .safetensors or Meta .pth) and DrivoR checkpoints into a SceneEncoder.

Local files only; nothing is ever downloaded. A file that does not match the model is a ValueError that names
every missing, unexpected and mis-shaped key (drivor-reference.md section 5 gives the layouts).
"""
from __future__ import annotations

import math
import os
import pickle
import re
from pathlib import Path

import torch
import torch.nn.functional as F

from models.checkpoint import check_state_dict
from models.const import DRIVOR_CAMERA_ORDER
from models.encoder import SceneEncoder
from models.safetensors_io import read_safetensors

DRIVOR_PREFIXES = ("agent._drivor_model.", "_drivor_model.")  # Lightning's, and DrivoR's renamed one
DRIVOR_VIT = "image_backbone.model.lora_vit."
DRIVOR_NECK = "image_backbone.neck."
_DRIVOR_LORA = {"linear_a_q": "lora_a_q", "linear_b_q": "lora_b_q", "linear_a_v": "lora_a_v", "linear_b_v": "lora_b_v"}


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Read a flat {name: tensor} dict from .safetensors (own reader) or a torch file (weights_only=True)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    if path.suffix == ".safetensors":
        return read_safetensors(path)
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


def load_dinov2(encoder: SceneEncoder, path: str | os.PathLike) -> dict:
    """Load a DINOv2 ViT (timm or Meta layout) into encoder.vit, resampling the position table to its grid.

    LoRA factors, scene registers and the neck are left as they are. Returns a short report for logs.
    """
    raw = read_state_dict(path)
    layout = "meta" if ("mask_token" in raw or "register_tokens" in raw) else "timm"
    sd = meta_to_timm(raw)
    src_entries = None
    if "pos_embed" in sd and sd["pos_embed"].dim() == 3:
        src_entries = sd["pos_embed"].shape[1]
        sd["pos_embed"] = resample_pos_embed(sd["pos_embed"], encoder.vit.grid)
    expected = {k: v for k, v in encoder.vit.state_dict().items() if ".lora_" not in k}
    _copy_checked(encoder.vit, sd, expected, f"{path} ({layout} DINOv2 layout)")
    return {"layout": layout, "tensors": len(expected), "pos_embed_from": src_entries, "grid": encoder.vit.grid}


def load_drivor_encoder(encoder: SceneEncoder, path: str | os.PathLike) -> dict:
    """Load the encoder part of a DrivoR checkpoint (ViT + LoRA, neck, scene_embeds); other keys are ignored.

    DrivoR's scene_embeds rows are in its camera order (F0, B0, L0, R0); they are reordered to the config's.
    The stored position table must already match the config's grid (DrivoR stores the resampled table).
    """
    sd = read_state_dict(path)
    prefix = next((p for p in DRIVOR_PREFIXES if any(k.startswith(p) for k in sd)), "")
    sd = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
    mapped: dict[str, torch.Tensor] = {}
    for k, v in sd.items():
        if k.startswith(DRIVOR_VIT):
            name = k[len(DRIVOR_VIT):].replace(".attn.qkv.qkv.", ".attn.qkv.")
            for theirs, ours in _DRIVOR_LORA.items():
                name = name.replace(f".attn.qkv.{theirs}.", f".attn.qkv.{ours}.")
            mapped["vit." + name] = v
        elif k.startswith(DRIVOR_NECK):
            mapped["neck." + k[len(DRIVOR_NECK):]] = v
        elif k == "scene_embeds":
            mapped[k] = v
    if "scene_embeds" in mapped and mapped["scene_embeds"].dim() == 4:
        order = encoder.cfg.camera_order
        if sorted(order) != sorted(DRIVOR_CAMERA_ORDER):
            raise ValueError(f"camera_order {order} is not a permutation of DrivoR's {DRIVOR_CAMERA_ORDER}")
        mapped["scene_embeds"] = mapped["scene_embeds"][:, [DRIVOR_CAMERA_ORDER.index(c) for c in order]]
    _copy_checked(encoder, mapped, encoder.state_dict(), f"{path} (DrivoR checkpoint, prefix {prefix!r})")
    return {"prefix": prefix, "tensors": len(mapped)}


def _copy_checked(module: torch.nn.Module, sd: dict[str, torch.Tensor], expected: dict[str, torch.Tensor],
                  what: str) -> None:
    """Copy sd into module's parameters after checking its key set and every shape against expected."""
    check_state_dict(sd, expected, what)
    own = module.state_dict(keep_vars=True)
    with torch.no_grad():
        for k in expected:
            own[k].copy_(sd[k].to(own[k].dtype))
