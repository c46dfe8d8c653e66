"""Encoder weights from files with the real layouts, built here from drivor-reference.md section 5 (random values):
DINOv2 ViT-S/14-reg4 as timm's model.safetensors and as Meta's .pth, and a DrivoR Lightning checkpoint. Each
lands as the layout says (checked against an encoder loaded by hand from the same file), partial loads are
refused with every bad key named, and the provenance names the file, its sha256 and its layout."""
from __future__ import annotations

import copy
import functools
import hashlib
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from models.config import paper, tiny
from models.encoder import SceneEncoder
from models.pretrained import (DINOV2_META, DINOV2_TIMM, DRIVOR, detect_layout, load_dinov2, load_drivor_encoder,
                               load_encoder_weights, resample_pos_embed)
from models.safetensors_io import read_safetensors, write_safetensors
from navsim_standin import drivor_encoder_by_hand

D, DEPTH, MLP, REG, RANK, SCENE, NECK = 384, 12, 1536, 4, 32, 16, 256  # ViT-S/14-reg4, DrivoR's LoRA and neck
SRC = 37  # DINOv2's 518 px / 14 position grid
GRID = (2, 3)  # the test encoder's grid: 28 x 42 px (paper widths, small images, so a CPU forward is quick)
PREFIX = "agent._drivor_model."


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One torch thread: the ViT-S forwards are small, and two threads on a shared 2-core machine contend."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _cfg(**kw):
    return replace(paper(), image_size=(GRID[0] * 14, GRID[1] * 14), **kw)


def _timm_vits14_reg4(seed: int = 0) -> dict[str, torch.Tensor]:
    """timm's vit_small_patch14_reg4_dinov2.lvd142m state dict, key by key from the table of section 5.1."""
    return dict(_timm_tensors(seed))  # a new dict of the same (never modified) tensors: 22M random numbers once


@functools.lru_cache(maxsize=None)
def _timm_tensors(seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)

    def t(*shape):
        return torch.randn(*shape, generator=g)

    sd = {"cls_token": t(1, 1, D), "reg_token": t(1, REG, D), "pos_embed": t(1, SRC * SRC, D),
          "patch_embed.proj.weight": t(D, 3, 14, 14) * 0.05, "patch_embed.proj.bias": t(D),
          "norm.weight": t(D), "norm.bias": t(D)}
    for i in range(DEPTH):
        b = f"blocks.{i}."
        sd.update({b + "norm1.weight": t(D), b + "norm1.bias": t(D),
                   b + "attn.qkv.weight": t(3 * D, D) * 0.05, b + "attn.qkv.bias": t(3 * D),
                   b + "attn.proj.weight": t(D, D) * 0.05, b + "attn.proj.bias": t(D),
                   b + "ls1.gamma": t(D) * 0.1, b + "norm2.weight": t(D), b + "norm2.bias": t(D),
                   b + "mlp.fc1.weight": t(MLP, D) * 0.05, b + "mlp.fc1.bias": t(MLP),
                   b + "mlp.fc2.weight": t(D, MLP) * 0.05, b + "mlp.fc2.bias": t(D), b + "ls2.gamma": t(D) * 0.1})
    assert len(sd) == 175 and sum(v.numel() for v in sd.values()) == 22_057_344  # section 5.1's counts
    return sd


def _meta_vits14_reg4(seed: int = 0) -> dict[str, torch.Tensor]:
    """Meta's dinov2_vits14_reg4_pretrain.pth (section 5.2): pos_embed with the cls entry, register_tokens and
    mask_token."""
    sd = _timm_vits14_reg4(seed)
    g = torch.Generator().manual_seed(seed + 1)
    meta = {k: v for k, v in sd.items() if k not in ("reg_token", "pos_embed")}
    meta["pos_embed"] = torch.cat([torch.randn(1, 1, D, generator=g), sd["pos_embed"]], dim=1)  # (1, 1370, D)
    meta["register_tokens"] = sd["reg_token"]
    meta["mask_token"] = torch.zeros(1, D)
    return meta


def _drivor_state(seed: int = 0, lora: bool = True, grid=GRID) -> dict[str, torch.Tensor]:
    """A DrivoR Lightning state_dict (section 5.5): the LoRA-wrapped timm ViT at the training grid, the neck, the
    scene registers in DrivoR's camera order, and the decoders and heads (which are not the encoder)."""
    g = torch.Generator().manual_seed(seed + 2)

    def t(*shape):
        return torch.randn(*shape, generator=g) * 0.05

    vit = _timm_vits14_reg4(seed)
    vit["pos_embed"] = t(1, grid[0] * grid[1], D)  # DrivoR stores the resampled table
    sd = {}
    for k, v in vit.items():
        if lora:
            k = k.replace(".attn.qkv.", ".attn.qkv.qkv.")
            sd[PREFIX + "image_backbone.model.lora_vit." + k] = v
        else:
            sd[PREFIX + "image_backbone.model." + k] = v
    if lora:
        for i in range(DEPTH):
            b = f"{PREFIX}image_backbone.model.lora_vit.blocks.{i}.attn.qkv."
            sd.update({b + "linear_a_q.weight": t(RANK, D), b + "linear_b_q.weight": t(D, RANK),
                       b + "linear_a_v.weight": t(RANK, D), b + "linear_b_v.weight": t(D, RANK)})
    sd.update({PREFIX + "image_backbone.neck.weight": t(NECK, D), PREFIX + "image_backbone.neck.bias": t(NECK),
               PREFIX + "scene_embeds": t(1, 4, SCENE, D), PREFIX + "hist_encoding.weight": t(256, 11),
               PREFIX + "hist_encoding.bias": t(256), PREFIX + "init_feature.weight": t(64, 256),
               PREFIX + "pos_embed.0.weight": t(1024, 24), PREFIX + "pos_embed.2.weight": t(256, 1024)})
    for dec in ("trajectory_decoder", "scorer_attention"):
        for i in range(4):
            b = f"{PREFIX}{dec}.layers.{i}."
            for a in ("self_attn", "cross_attn"):
                sd.update({b + f"{a}.attn.in_proj_weight": t(768, 256), b + f"{a}.attn.in_proj_bias": t(768),
                           b + f"{a}.attn.out_proj.weight": t(256, 256), b + f"{a}.attn.out_proj.bias": t(256)})
            for n in ("self_attn_norm", "cross_attn_norm_q", "cross_attn_norm_kv", "mlp_norm"):
                sd.update({b + f"{n}.weight": t(256), b + f"{n}.bias": t(256)})
            sd.update({b + "mlp.fc1.weight": t(1024, 256), b + "mlp.fc2.weight": t(256, 1024)})
    for i in range(5):
        sd[f"{PREFIX}traj_head.{i}.mlp.6.weight"] = t(24, 1024)
    for s in ("no_at_fault_collisions", "drivable_area_compliance", "ego_progress"):
        sd[f"{PREFIX}scorer.pred_score.{s}.0.weight"] = t(8, 256)
    return sd


def _images(cfg, seed=5):
    return torch.randn(1, 4, 3, *cfg.image_size, generator=torch.Generator().manual_seed(seed))


def _fresh(cfg, seed=11):
    """A randomly initialised encoder (the same for the same cfg and seed)."""
    return copy.deepcopy(_initialised(cfg, seed))


@functools.lru_cache(maxsize=None)
def _initialised(cfg, seed):
    torch.manual_seed(seed)
    return SceneEncoder(cfg).eval()


def _bicubic(pos, grid):
    x = pos.reshape(1, SRC, SRC, D).permute(0, 3, 1, 2)
    x = F.interpolate(x, size=grid, mode="bicubic", antialias=True, align_corners=False)
    return x.permute(0, 2, 3, 1).reshape(1, grid[0] * grid[1], D)


def _by_hand_from_timm(enc: SceneEncoder, sd: dict) -> SceneEncoder:
    """What loading timm's weights means, written out: every tensor into the same-named ViT parameter."""
    own = enc.vit.state_dict()
    with torch.no_grad():
        for k, v in sd.items():
            own[k].copy_(_bicubic(v, GRID) if k == "pos_embed" else v)
    return enc


def _tokens(enc, images):
    with torch.no_grad():
        return enc(images)


def test_timm_safetensors_lands_and_gives_the_tokens_of_a_hand_load(tmp_path):
    cfg = _cfg()
    sd = _timm_vits14_reg4()
    path = tmp_path / "model.safetensors"
    write_safetensors(path, sd)
    enc = _fresh(cfg)
    w = load_encoder_weights(enc, path, allow_partial=False)
    assert w.layout == DINOV2_TIMM and w.file == "model.safetensors" and not w.partial
    assert w.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert w.loaded == 175 and w.ignored == 0
    assert "pos_embed resampled from 37x37 to 2x3 (bicubic, antialias)" in w.notes
    assert all((enc.state_dict()[k] == 0).all() for k in enc.state_dict() if ".lora_b_" in k)  # LoRA still identity
    direct = _by_hand_from_timm(_fresh(cfg), sd)
    assert torch.equal(_tokens(enc, _images(cfg)), _tokens(direct, _images(cfg)))


def test_meta_pth_lands_as_timm_converts_it(tmp_path):
    cfg = _cfg()
    meta = _meta_vits14_reg4()
    path = tmp_path / "dinov2_vits14_reg4_pretrain.pth"
    torch.save(meta, path)
    enc = _fresh(cfg)
    w = load_encoder_weights(enc, path, allow_partial=False)
    assert w.layout == DINOV2_META and w.loaded == 175 and not w.partial
    assert any("Meta layout converted" in n for n in w.notes)
    # by hand (section 5.3): cls + the cls position, the grid positions resampled, register_tokens as reg_token
    timm = {k: v for k, v in meta.items() if k not in ("mask_token", "register_tokens", "pos_embed", "cls_token")}
    timm.update(cls_token=meta["cls_token"] + meta["pos_embed"][:, :1], pos_embed=meta["pos_embed"][:, 1:],
                reg_token=meta["register_tokens"])
    direct = _by_hand_from_timm(_fresh(cfg), timm)
    assert torch.equal(_tokens(enc, _images(cfg)), _tokens(direct, _images(cfg)))
    # and the Meta file of the timm weights gives the timm file's encoder (cls folded exactly up to rounding)
    write_safetensors(tmp_path / "model.safetensors", timm)
    from_timm = _fresh(cfg)
    load_dinov2(from_timm, tmp_path / "model.safetensors")
    torch.testing.assert_close(_tokens(enc, _images(cfg)), _tokens(from_timm, _images(cfg)), rtol=0, atol=0)


def test_drivor_checkpoint_lands_with_lora_and_registers(tmp_path):
    cfg = _cfg()
    state = _drivor_state()
    path = tmp_path / "drivor_navsim_v1.ckpt"
    torch.save({"state_dict": state, "epoch": 24, "global_step": 33200, "pytorch-lightning_version": "2.3.3"}, path)
    enc = _fresh(cfg)
    w = load_encoder_weights(enc, path, allow_partial=False)
    assert w.layout == DRIVOR and w.prefix == PREFIX and not w.partial
    assert w.loaded == 175 + 4 * DEPTH + 2 + 1 == len(enc.state_dict())  # ViT, LoRA, neck, scene registers
    assert w.ignored == len(state) - w.loaded  # the decoders and heads
    assert any("scene_embeds reordered" in n for n in w.notes)
    direct = drivor_encoder_by_hand(cfg, state)  # section 5.5 read by hand
    for k, v in direct.state_dict().items():
        assert torch.equal(enc.state_dict()[k], v), k
    assert torch.equal(_tokens(enc, _images(cfg)), _tokens(direct, _images(cfg)))
    # DrivoR's own rename (`_drivor_model.`) and a bare state dict load the same
    renamed = {k.replace("agent.", "", 1): v for k, v in state.items()}
    torch.save(renamed, tmp_path / "renamed.pth")
    enc2 = _fresh(cfg, seed=99)
    assert load_drivor_encoder(enc2, tmp_path / "renamed.pth").prefix == "_drivor_model."
    assert torch.equal(_tokens(enc2, _images(cfg)), _tokens(enc, _images(cfg)))


def test_drivor_lora_is_merged_for_a_config_without_lora(tmp_path):
    state = _drivor_state()
    path = tmp_path / "drivor.ckpt"
    torch.save({"state_dict": state}, path)
    with_lora, without = _fresh(_cfg()), _fresh(_cfg(lora_rank=0))
    load_encoder_weights(with_lora, path, allow_partial=False)
    w = load_encoder_weights(without, path, allow_partial=False)
    assert not w.partial and w.loaded == 175 + 2 + 1
    assert any(n.startswith("LoRA (rank 32, 12 blocks) merged into qkv") for n in w.notes)
    a, b = _tokens(with_lora, _images(_cfg())), _tokens(without, _images(_cfg()))
    torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-4)  # the same function, summed in another order
    # a DrivoR trained without LoRA into a config with LoRA: the factors are missing, so it is a partial load
    torch.save({"state_dict": _drivor_state(lora=False)}, tmp_path / "nolora.ckpt")
    with pytest.raises(ValueError, match=r"missing keys \['vit.blocks.0.attn.qkv.lora_a_q.weight', "):
        load_encoder_weights(_fresh(_cfg()), tmp_path / "nolora.ckpt", allow_partial=False)
    w = load_encoder_weights(_fresh(_cfg(lora_rank=0)), tmp_path / "nolora.ckpt", allow_partial=False)
    assert not w.partial and w.loaded == 175 + 2 + 1


def test_partial_drivor_load_is_refused_with_every_key_named(tmp_path):
    cfg = _cfg()
    state = _drivor_state()
    vit = PREFIX + "image_backbone.model.lora_vit."
    del state[vit + "blocks.3.attn.qkv.linear_b_v.weight"], state[vit + "norm.bias"]
    state[PREFIX + "image_backbone.compress_fc_layer.weight"] = torch.zeros(16, 3957)  # DrivoR's optional layer
    state[vit + "head.weight"] = torch.zeros(1000, D)
    state[PREFIX + "image_backbone.neck.weight"] = torch.zeros(128, D)  # a d_model-128 DrivoR
    path = tmp_path / "drivor.ckpt"
    torch.save({"state_dict": state}, path)
    with pytest.raises(ValueError) as e:
        load_encoder_weights(_fresh(cfg), path, allow_partial=False)
    msg = str(e.value)
    assert "(DrivoR checkpoint, prefix 'agent._drivor_model.') does not match the encoder" in msg
    assert "missing keys ['vit.blocks.3.attn.qkv.lora_b_v.weight', 'vit.norm.bias']" in msg
    assert (f"unexpected keys ['{PREFIX}image_backbone.compress_fc_layer.weight', "
            f"'{vit}head.weight']") in msg
    assert "shape mismatches ['neck.weight: file (128, 384) vs model (256, 384)']" in msg
    assert "refusing a partial load (allow_partial=True loads the 223 tensors that fit" in msg
    # asked for: what fits is loaded, the rest keeps the encoder's values, and all of it is recorded
    enc = _fresh(cfg)
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    w = load_encoder_weights(enc, path, allow_partial=True)
    assert w.partial and w.loaded == 223
    assert w.missing == ("vit.blocks.3.attn.qkv.lora_b_v.weight", "vit.norm.bias")
    assert w.unexpected == (f"{PREFIX}image_backbone.compress_fc_layer.weight", f"{vit}head.weight")
    assert w.mismatched == ("neck.weight: file (128, 384) vs model (256, 384)",)
    got = enc.state_dict()
    for k in ("vit.norm.bias", "neck.weight", "vit.blocks.3.attn.qkv.lora_b_v.weight"):
        assert torch.equal(got[k], before[k]), k
    assert torch.equal(got["vit.blocks.3.attn.qkv.weight"], state[vit + "blocks.3.attn.qkv.qkv.weight"])
    assert "PARTIAL: 2 missing, 2 unexpected, 1 mis-shaped" in w.describe()


def test_partial_dinov2_load_is_refused_unless_asked(tmp_path):
    sd = _timm_vits14_reg4()
    del sd["blocks.11.mlp.fc2.bias"]
    sd["head.weight"] = torch.zeros(3)
    path = tmp_path / "model.safetensors"
    write_safetensors(path, sd)
    with pytest.raises(ValueError, match=r"DINOv2, timm layout\) does not match the encoder: missing keys "
                                         r"\['vit.blocks.11.mlp.fc2.bias'\], unexpected keys \['head.weight'\]"):
        load_dinov2(_fresh(_cfg()), path)
    w = load_dinov2(_fresh(_cfg()), path, allow_partial=True)
    assert w.missing == ("vit.blocks.11.mlp.fc2.bias",) and w.unexpected == ("head.weight",) and w.loaded == 174


def test_wrong_width_and_wrong_grid_are_mismatches(tmp_path):
    write_safetensors(tmp_path / "s.safetensors", _timm_vits14_reg4())
    with pytest.raises(ValueError, match=r"shape mismatches \[.*'vit.blocks.0.attn.proj.weight: file \(384, 384\) "
                                         r"vs model \(96, 96\)'"):
        load_dinov2(SceneEncoder(tiny()), tmp_path / "s.safetensors")  # a ViT-S file for the 96-wide tiny model
    torch.save({"state_dict": _drivor_state(grid=(48, 82))}, tmp_path / "paper_grid.ckpt")  # DrivoR's 672x1148
    with pytest.raises(ValueError, match=r"vit.pos_embed: file \(1, 3936, 384\) vs model \(1, 6, 384\)"):
        load_drivor_encoder(_fresh(_cfg()), tmp_path / "paper_grid.ckpt")


def test_layout_is_detected_and_named(tmp_path):
    assert detect_layout(_timm_vits14_reg4()) == DINOV2_TIMM
    assert detect_layout(_meta_vits14_reg4()) == DINOV2_META
    assert detect_layout(_drivor_state()) == DRIVOR
    assert detect_layout({k[len(PREFIX):]: v for k, v in _drivor_state().items()}) == DRIVOR  # no prefix
    torch.save({"state_dict": _drivor_state()}, tmp_path / "drivor.ckpt")
    with pytest.raises(ValueError, match="drivor.ckpt is a DrivoR checkpoint, expected DINOv2, timm layout or "
                                         "DINOv2, Meta layout"):
        load_dinov2(_fresh(_cfg()), tmp_path / "drivor.ckpt")
    write_safetensors(tmp_path / "model.safetensors", _timm_vits14_reg4())
    with pytest.raises(ValueError, match="model.safetensors is a DINOv2, timm layout, expected DrivoR checkpoint"):
        load_drivor_encoder(_fresh(_cfg()), tmp_path / "model.safetensors")
    with pytest.raises(ValueError, match=r"Hugging Face transformers Dinov2Model"):
        detect_layout({"embeddings.cls_token": torch.zeros(1), "encoder.layer.0.norm1.weight": torch.zeros(1)})
    with pytest.raises(ValueError, match="a DriveVer encoder or model file"):
        detect_layout(SceneEncoder(tiny()).state_dict())
    with pytest.raises(ValueError, match=r"first keys are \['fc.weight'\]"):
        detect_layout({"fc.weight": torch.zeros(1)})
    with pytest.raises(FileNotFoundError):
        load_encoder_weights(_fresh(_cfg()), tmp_path / "nope.safetensors", allow_partial=False)


def test_provenance_record_is_plain_json(tmp_path):
    import json

    torch.save({"state_dict": _drivor_state()}, tmp_path / "drivor.ckpt")
    w = load_encoder_weights(_fresh(_cfg()), tmp_path / "drivor.ckpt", allow_partial=False)
    d = json.loads(json.dumps(w.to_dict()))
    assert d["file"] == "drivor.ckpt" and d["layout"] == "drivor" and d["sha256"] == w.sha256
    assert d["missing"] == [] and d["loaded"] == w.loaded and d["ignored"] == w.ignored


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


def test_resample_matches_interpolate_and_keeps_same_grid():
    pos = torch.randn(1, 16, 8)
    out = resample_pos_embed(pos, (5, 7))
    want = F.interpolate(pos.reshape(1, 4, 4, 8).permute(0, 3, 1, 2), size=(5, 7), mode="bicubic", antialias=True)
    torch.testing.assert_close(out, want.permute(0, 2, 3, 1).reshape(1, 35, 8), rtol=0, atol=0)
    assert resample_pos_embed(pos, (4, 4)) is pos
    with pytest.raises(ValueError, match="not a square"):
        resample_pos_embed(torch.randn(1, 15, 8), (4, 4))
