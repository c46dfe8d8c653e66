"""DINOv2 (timm .safetensors and Meta .pth) and DrivoR checkpoint loading on small fabricated state dicts."""
from __future__ import annotations

from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from models.config import tiny
from models.const import DRIVOR_CAMERA_ORDER
from models.encoder import SceneEncoder
from models.pretrained import load_dinov2, load_drivor_encoder, resample_pos_embed
from models.safetensors_io import read_safetensors, write_safetensors

SRC = 3  # the fabricated "pretrained" position table is 3x3 (DINOv2's is 37x37)


def _cfg(image_size=(56, 84)):  # patch 14 -> a 4x6 grid: a different, non-square grid
    return replace(tiny(), image_size=image_size, vit_dim=32, vit_heads=2, vit_mlp_dim=64, vit_depth=2, lora_rank=2)


def _timm_state_dict(cfg) -> dict[str, torch.Tensor]:
    """A random ViT's weights in the timm layout at the square SRC x SRC grid."""
    torch.manual_seed(7)
    src = SceneEncoder(replace(cfg, image_size=(SRC * cfg.patch_size, SRC * cfg.patch_size)))
    sd = {k: v.clone() for k, v in src.vit.state_dict().items() if ".lora_" not in k}
    for v in sd.values():
        v.normal_()  # make every tensor distinctive (e.g. LayerScale gammas are not all 1e-5)
    return sd


def _meta_state_dict(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The same weights in DINOv2's own layout: cls position in pos_embed[:, 0], register_tokens, mask_token."""
    meta = {k: v.clone() for k, v in sd.items() if k not in ("cls_token", "reg_token", "pos_embed")}
    cls_pos = torch.randn(1, 1, sd["cls_token"].shape[-1])
    meta["cls_token"] = sd["cls_token"] - cls_pos
    meta["pos_embed"] = torch.cat([cls_pos, sd["pos_embed"]], dim=1)  # (1, 1 + SRC^2, D)
    meta["register_tokens"] = sd["reg_token"].clone()
    meta["mask_token"] = torch.zeros(1, sd["cls_token"].shape[-1])
    return meta


def _expected_pos(sd, grid):
    d = sd["pos_embed"].shape[-1]
    x = sd["pos_embed"].reshape(1, SRC, SRC, d).permute(0, 3, 1, 2)
    x = F.interpolate(x, size=grid, mode="bicubic", antialias=True, align_corners=False)
    return x.permute(0, 2, 3, 1).reshape(1, -1, d)


def test_safetensors_round_trip(tmp_path):
    tensors = {"a": torch.randn(3, 4), "b": torch.arange(5, dtype=torch.int64), "c": torch.randn(2).bfloat16(),
               "empty": torch.zeros(0, 3)}
    write_safetensors(tmp_path / "t.safetensors", tensors, metadata={"format": "pt"})
    back = read_safetensors(tmp_path / "t.safetensors")
    assert set(back) == set(tensors)
    for k in tensors:
        assert back[k].dtype == tensors[k].dtype and torch.equal(back[k], tensors[k])


def test_safetensors_rejects_bad_offsets(tmp_path):
    path = tmp_path / "t.safetensors"
    write_safetensors(path, {"a": torch.randn(4)})
    raw = bytearray(path.read_bytes())
    path.write_bytes(bytes(raw[:-4]))  # truncated data
    with pytest.raises(ValueError, match="'a'"):
        read_safetensors(path)


@pytest.mark.parametrize("layout", ["timm", "meta"])
def test_dinov2_weights_land(tmp_path, layout):
    cfg = _cfg()
    sd = _timm_state_dict(cfg)
    if layout == "timm":
        path = tmp_path / "model.safetensors"
        write_safetensors(path, sd)
    else:
        path = tmp_path / "dinov2_vits14_reg4_pretrain.pth"
        torch.save(_meta_state_dict(sd), path)
    enc = SceneEncoder(cfg)
    report = load_dinov2(enc, path)
    assert report["layout"] == layout and report["pos_embed_from"] == SRC * SRC and report["grid"] == (4, 6)
    got = enc.vit.state_dict()
    for k, v in sd.items():
        if k == "pos_embed":
            continue
        torch.testing.assert_close(got[k], v, rtol=0, atol=1e-6, msg=k)  # cls: folded back exactly (to fp)
    torch.testing.assert_close(got["pos_embed"], _expected_pos(sd, (4, 6)), rtol=0, atol=1e-6)
    assert all((got[k] == 0).all() for k in got if ".lora_b_" in k)  # LoRA untouched: still the pretrained ViT


def test_timm_and_meta_files_give_the_same_encoder(tmp_path):
    cfg = _cfg()
    sd = _timm_state_dict(cfg)
    write_safetensors(tmp_path / "a.safetensors", sd)
    torch.save(_meta_state_dict(sd), tmp_path / "b.pth")
    a, b = SceneEncoder(cfg).eval(), SceneEncoder(cfg).eval()
    b.load_state_dict(a.state_dict())
    load_dinov2(a, tmp_path / "a.safetensors")
    load_dinov2(b, tmp_path / "b.pth")
    images = torch.randn(1, 4, 3, *cfg.image_size)
    with torch.no_grad():
        torch.testing.assert_close(a(images), b(images), rtol=1e-5, atol=1e-5)


def test_resample_matches_interpolate_and_keeps_same_grid():
    pos = torch.randn(1, 16, 8)
    out = resample_pos_embed(pos, (5, 7))
    want = F.interpolate(pos.reshape(1, 4, 4, 8).permute(0, 3, 1, 2), size=(5, 7), mode="bicubic", antialias=True)
    torch.testing.assert_close(out, want.permute(0, 2, 3, 1).reshape(1, 35, 8), rtol=0, atol=0)
    assert resample_pos_embed(pos, (4, 4)) is pos
    with pytest.raises(ValueError, match="not a square"):
        resample_pos_embed(torch.randn(1, 15, 8), (4, 4))


def test_missing_key_is_named(tmp_path):
    cfg = _cfg()
    sd = _timm_state_dict(cfg)
    del sd["blocks.1.mlp.fc2.bias"]
    write_safetensors(tmp_path / "m.safetensors", sd)
    with pytest.raises(ValueError, match=r"missing keys \['blocks.1.mlp.fc2.bias'\]"):
        load_dinov2(SceneEncoder(cfg), tmp_path / "m.safetensors")


def test_mismatched_and_unexpected_keys_are_named(tmp_path):
    cfg = _cfg()
    sd = _timm_state_dict(cfg)
    sd["blocks.0.attn.proj.weight"] = torch.zeros(5, 5)
    sd["head.weight"] = torch.zeros(3)
    torch.save(sd, tmp_path / "m.pth")
    with pytest.raises(ValueError, match=r"unexpected keys \['head.weight'\].*blocks.0.attn.proj.weight: file \(5, 5\)"):
        load_dinov2(SceneEncoder(cfg), tmp_path / "m.pth")


def test_wrong_width_file_is_an_error(tmp_path):
    sd = _timm_state_dict(replace(_cfg(), vit_dim=48, vit_heads=3))  # a "ViT-B" for a "ViT-S" model
    write_safetensors(tmp_path / "b.safetensors", sd)
    with pytest.raises(ValueError, match="shape mismatches.*norm.weight: file \\(48,\\) vs model \\(32,\\)"):
        load_dinov2(SceneEncoder(_cfg()), tmp_path / "b.safetensors")


def test_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_dinov2(SceneEncoder(_cfg()), tmp_path / "nope.safetensors")


def test_drivor_checkpoint_encoder_part(tmp_path):
    cfg = _cfg()
    torch.manual_seed(3)
    src = SceneEncoder(cfg)
    for p in src.parameters():
        p.data.normal_()
    prefix = "agent._drivor_model."
    state = {}
    for k, v in src.vit.state_dict().items():
        k = k.replace(".attn.qkv.weight", ".attn.qkv.qkv.weight").replace(".attn.qkv.bias", ".attn.qkv.qkv.bias")
        k = k.replace(".lora_", ".linear_")
        state[prefix + "image_backbone.model.lora_vit." + k] = v
    for k, v in src.neck.state_dict().items():
        state[prefix + "image_backbone.neck." + k] = v
    # DrivoR stores the per-camera registers in its own order (F0, B0, L0, R0)
    theirs = src.scene_embeds.detach()[:, [cfg.camera_order.index(c) for c in DRIVOR_CAMERA_ORDER]]
    state[prefix + "scene_embeds"] = theirs
    state[prefix + "trajectory_decoder.layers.0.mlp.fc1.weight"] = torch.zeros(4, 4)  # not the encoder: ignored
    torch.save({"state_dict": state, "epoch": 3}, tmp_path / "drivor.ckpt")
    enc = SceneEncoder(cfg)
    load_drivor_encoder(enc, tmp_path / "drivor.ckpt")
    for k, v in src.state_dict().items():
        assert torch.equal(enc.state_dict()[k], v), k
    del state[prefix + "image_backbone.model.lora_vit.blocks.0.attn.qkv.linear_b_v.weight"]
    torch.save({"state_dict": state}, tmp_path / "partial.ckpt")
    with pytest.raises(ValueError, match=r"missing keys \['vit.blocks.0.attn.qkv.lora_b_v.weight'\]"):
        load_drivor_encoder(SceneEncoder(cfg), tmp_path / "partial.ckpt")
