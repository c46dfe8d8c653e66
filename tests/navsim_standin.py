"""Stand-ins for what a NAVSIM user has, for the recipe of docs/real-navsim.md (tests/test_navsim_recipe.py):

- OPENSCENE_DATA_ROOT: the logs of the shared real-format cache fixture (shared/golden/navsim-cache-v1.1, logs of
  `drivever world` copied byte for byte) laid out under OpenScene's folder names, `navsim_logs/trainval` (navtrain's
  data split) and `navsim_logs/test` (navtest's), with a JPEG at every camera path they name under
  `sensor_blobs/<folder>/`. The fixture has no images and today's world no longer writes those logs, so the images
  are stand-ins: smooth random colour fields, seeded by the image's path (the same bytes on every run);
- NAVSIM_EXP_ROOT/metric_cache: the fixture's official-format metric caches (NAVSIM v1.1's `MetricCache` pickles);
- NAVSIM's split definitions: navtrain.yaml and navtest.yaml in the format of NAVSIM's
  `train_test_split/scene_filter/*.yaml`, listing the fixture's cached tokens (navtest.yaml also one log that is
  not "downloaded", as a partial download would);
- a DrivoR checkpoint: a Lightning checkpoint with DrivoR's key layout (drivor-reference.md 5.5: the LoRA-wrapped
  timm ViT, the neck, the per-camera scene registers in DrivoR's camera order, and decoder / head tensors, which
  are not the encoder), random values, at the widths of a given model config.
"""
from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import torch

from models.config import ModelConfig
from models.const import DRIVOR_CAMERA_ORDER
from scoring.golden import default_golden_root

FIXTURE_NAME = "navsim-cache-v1.1"
# the fixture's logs that stand in for navtest's data split (the other 9 for navtrain's): 6 cached scenes
TEST_LOGS = ("synth_navtest_s123_00000", "synth_navtest_s123_00001", "synth_navtest_s123_00002",
             "synth_navtest_s123_00003", "synth_navtest_s7_00009", "synth_navtest_s7_00010")
NOT_DOWNLOADED = "synth_navtest_s7_00099"  # navtest.yaml lists it; the stand-in install lacks it
FOLDERS = {"navtrain": "trainval", "navtest": "test"}  # NAVSIM split -> OpenScene data split folder
PREFIX = "agent._drivor_model."  # Lightning's prefix of DrivoR's model
LIGHTNING_VIT = "image_backbone.model.lora_vit."


def fixture() -> Path:
    path = default_golden_root() / FIXTURE_NAME
    if not (path / "metric_cache").is_dir():
        raise FileNotFoundError(f"NAVSIM cache fixture not found at {path} (set $DRIVEVER_GOLDEN_DIR)")
    return path


def cached_scenes() -> dict[str, list[str]]:
    """log name -> the fixture's cached tokens of that log (its metric_cache/<log>/unknown/<token>/ folders)."""
    out: dict[str, list[str]] = {}
    for p in sorted((fixture() / "metric_cache").glob("*/unknown/*/metric_cache.pkl")):
        out.setdefault(p.parts[-4], []).append(p.parts[-2])
    return out


def split_logs() -> dict[str, list[str]]:
    """NAVSIM split -> its stand-in logs."""
    logs = sorted(cached_scenes())
    return {"navtrain": [lg for lg in logs if lg not in TEST_LOGS], "navtest": [lg for lg in logs if lg in TEST_LOGS]}


def _standin_jpeg(path: Path, key: str, size: tuple[int, int]) -> None:
    """A smooth random colour field of size (W, H), seeded by `key`."""
    import cv2

    seed = int(hashlib.sha256(key.encode()).hexdigest()[:8], 16)
    small = np.random.default_rng(seed).integers(0, 256, (9, 16, 3), dtype=np.uint8)
    image = cv2.resize(small, tuple(size), interpolation=cv2.INTER_CUBIC)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise ValueError(f"cannot encode {path}")
    path.write_bytes(buf.tobytes())


def build_openscene(root: Path, image_size: tuple[int, int] = (320, 180),
                    cameras: tuple[str, ...] | None = None) -> Path:
    """OPENSCENE_DATA_ROOT: navsim_logs/{trainval,test}/<log>.pkl and their camera JPEGs (`cameras`: every camera a
    frame names when None)."""
    from scenes.navsim_io import read_log

    logs_src = fixture() / "navsim_logs" / "navtest"
    for split, logs in split_logs().items():
        folder = FOLDERS[split]
        (root / "navsim_logs" / folder).mkdir(parents=True, exist_ok=True)
        for lg in logs:
            src = logs_src / f"{lg}.pkl"
            (root / "navsim_logs" / folder / src.name).write_bytes(src.read_bytes())
            for frame in read_log(src):
                for cam, c in frame["cams"].items():
                    if c.get("data_path") and (cameras is None or cam in cameras):
                        _standin_jpeg(root / "sensor_blobs" / folder / c["data_path"], c["data_path"], image_size)
    return root


def build_exp_root(root: Path) -> Path:
    """NAVSIM_EXP_ROOT with metric_cache/: a copy of the fixture's official-format caches (metadata included)."""
    shutil.copytree(fixture() / "metric_cache", root / "metric_cache", copy_function=shutil.copyfile)
    return root


def write_navsim_filters(folder: Path) -> dict[str, Path]:
    """navtrain.yaml and navtest.yaml in NAVSIM's scene-filter format, listing the stand-in logs and cached tokens
    (navtest.yaml also NOT_DOWNLOADED and a token of it)."""
    import yaml

    scenes = cached_scenes()
    out = {}
    folder.mkdir(parents=True, exist_ok=True)
    for split, logs in split_logs().items():
        tokens = [t for lg in logs for t in scenes[lg]]
        if split == "navtest":
            logs, tokens = [*logs, NOT_DOWNLOADED], [*tokens, "00000000deadbeef"]
        doc = {"_target_": "navsim.common.dataclasses.SceneFilter", "_convert_": "all", "num_history_frames": 4,
               "num_future_frames": 10, "frame_interval": 1, "has_route": True, "max_scenes": None,
               "log_names": logs, "tokens": tokens}
        out[split] = folder / f"{split}.yaml"
        out[split].write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def expected_tokens() -> dict[str, list[str]]:
    """NAVSIM split -> the tokens its stand-in filter keeps: the cached ones of the logs present, sorted."""
    scenes = cached_scenes()
    return {split: sorted(t for lg in logs for t in scenes[lg]) for split, logs in split_logs().items()}


def drivor_state_dict(cfg: ModelConfig, seed: int = 0, lora: bool = True) -> dict[str, torch.Tensor]:
    """A DrivoR Lightning `state_dict` with DrivoR's key names (drivor-reference.md 5.1 and 5.5), random values at
    the widths of `cfg`: the LoRA-wrapped timm ViT (qkv one level down, linear_{a,b}_{q,v}), its position table at
    cfg's grid (DrivoR stores the resampled one), the neck, scene_embeds (1, 4, S, D) in DrivoR's camera order
    (F0, B0, L0, R0), and a sample of the decoder and head tensors (not the encoder)."""
    g = torch.Generator().manual_seed(seed)
    d, mlp, p = cfg.vit_dim, cfg.vit_mlp_dim, cfg.patch_size

    def t(*shape, scale=0.05):
        return torch.randn(*shape, generator=g) * scale

    vit = {"cls_token": t(1, 1, d), "reg_token": t(1, cfg.vit_registers, d),
           "pos_embed": t(1, cfg.grid[0] * cfg.grid[1], d), "patch_embed.proj.weight": t(d, 3, p, p),
           "patch_embed.proj.bias": t(d), "norm.weight": 1 + t(d), "norm.bias": t(d)}
    for i in range(cfg.vit_depth):
        b = f"blocks.{i}."
        vit.update({b + "norm1.weight": 1 + t(d), b + "norm1.bias": t(d),
                    b + "attn.qkv.weight": t(3 * d, d), b + "attn.qkv.bias": t(3 * d),
                    b + "attn.proj.weight": t(d, d), b + "attn.proj.bias": t(d), b + "ls1.gamma": t(d, scale=0.5),
                    b + "norm2.weight": 1 + t(d), b + "norm2.bias": t(d),
                    b + "mlp.fc1.weight": t(mlp, d), b + "mlp.fc1.bias": t(mlp),
                    b + "mlp.fc2.weight": t(d, mlp), b + "mlp.fc2.bias": t(d), b + "ls2.gamma": t(d, scale=0.5)})
    sd = {}
    for k, v in vit.items():
        if lora:
            sd[PREFIX + LIGHTNING_VIT + k.replace(".attn.qkv.", ".attn.qkv.qkv.")] = v
        else:
            sd[PREFIX + "image_backbone.model." + k] = v
    if lora:
        r = cfg.lora_rank
        for i in range(cfg.vit_depth):
            b = f"{PREFIX}{LIGHTNING_VIT}blocks.{i}.attn.qkv."
            sd.update({b + "linear_a_q.weight": t(r, d), b + "linear_b_q.weight": t(d, r),
                       b + "linear_a_v.weight": t(r, d), b + "linear_b_v.weight": t(d, r)})
    sd.update({PREFIX + "image_backbone.neck.weight": t(cfg.d_model, d),
               PREFIX + "image_backbone.neck.bias": t(cfg.d_model),
               PREFIX + "scene_embeds": t(1, len(DRIVOR_CAMERA_ORDER), cfg.scene_registers, d, scale=1.0),
               PREFIX + "hist_encoding.weight": t(256, 11), PREFIX + "hist_encoding.bias": t(256),
               PREFIX + "init_feature.weight": t(64, 256), PREFIX + "pos_embed.0.weight": t(1024, 24)})
    for a in ("self_attn", "cross_attn"):
        b = f"{PREFIX}trajectory_decoder.layers.0.{a}.attn."
        sd.update({b + "in_proj_weight": t(768, 256), b + "in_proj_bias": t(768), b + "out_proj.weight": t(256, 256)})
    sd[PREFIX + "traj_head.4.mlp.6.weight"] = t(24, 1024)
    sd[PREFIX + "scorer.pred_score.no_at_fault_collisions.0.weight"] = t(8, 256)
    return sd


def write_drivor_checkpoint(path: Path, cfg: ModelConfig, seed: int = 0,
                            state: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """A Lightning checkpoint file of `drivor_state_dict(cfg, seed)` (or `state`); returns the state dict."""
    state = drivor_state_dict(cfg, seed) if state is None else state
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"epoch": 24, "global_step": 33200, "pytorch-lightning_version": "2.3.3", "state_dict": state,
                "loops": {"fit_loop": {"epoch_progress": {"current": {"completed": 25}}}}}, path)
    return state


def drivor_encoder_by_hand(cfg: ModelConfig, state: dict[str, torch.Tensor], seed: int = 0):
    """A SceneEncoder(cfg) that holds DrivoR's encoder tensors, read from `state` by hand (drivor-reference.md 5.5):
    the ViT one qkv level up, linear_* -> lora_*, the neck, the scene registers reordered to cfg's cameras."""
    from models.encoder import SceneEncoder

    torch.manual_seed(seed)
    enc = SceneEncoder(cfg).eval()
    own = enc.state_dict()
    vit = PREFIX + LIGHTNING_VIT
    with torch.no_grad():
        for k, v in state.items():
            if k.startswith(vit):
                name = k[len(vit):].replace("attn.qkv.qkv.", "attn.qkv.").replace("attn.qkv.linear_", "attn.qkv.lora_")
                own["vit." + name].copy_(v)
        own["neck.weight"].copy_(state[PREFIX + "image_backbone.neck.weight"])
        own["neck.bias"].copy_(state[PREFIX + "image_backbone.neck.bias"])
        theirs = state[PREFIX + "scene_embeds"]
        for j, cam in enumerate(cfg.camera_order):
            own["scene_embeds"][0, j].copy_(theirs[0, DRIVOR_CAMERA_ORDER.index(cam)])
    return enc.requires_grad_(False)




RECIPE_DOC = Path(__file__).resolve().parents[1] / "README.md"  # its "Real NAVSIM data" recipe block
FILTERS_SUBDIR = "navsim/planning/script/config/common/train_test_split/scene_filter"  # under NAVSIM_DEVKIT_ROOT


def recipe_lines(doc: Path = RECIPE_DOC) -> list[str]:
    """The shell lines of the recipe block (between the recipe:begin / recipe:end markers), comments left out."""
    text = doc.read_text()
    block = text.split("<!-- recipe:begin -->", 1)[1].split("<!-- recipe:end -->", 1)[0]
    body = block.split("```bash\n", 1)[1].split("```", 1)[0]
    return [ln for ln in body.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def at_scale(lines: list[str], replace: dict[str, str], extra: dict[str, str]) -> list[str]:
    """The recipe's lines with the stand-in scale: each `replace` key replaced by its value, and `extra[stage]`
    appended to every `drivever STAGE` line."""
    out = []
    for ln in lines:
        for old, new in replace.items():
            ln = ln.replace(old, new)
        words = ln.split()
        if len(words) > 1 and words[0] == "drivever" and words[1] in extra:
            ln = f"{ln} {extra[words[1]]}"
        out.append(ln)
    return out


def standin_install(base: Path, cfg: ModelConfig, image_size: tuple[int, int] = (320, 180),
                    cameras: tuple[str, ...] | None = None) -> dict[str, str]:
    """Every stand-in under `base` (openscene/, exp/, devkit/ with the YAMLs, drivor.ckpt, work/); the environment
    the recipe reads (OPENSCENE_DATA_ROOT, NAVSIM_EXP_ROOT, NAVSIM_DEVKIT_ROOT, DRIVOR_CKPT, W)."""
    build_openscene(base / "openscene", image_size, cameras)
    build_exp_root(base / "exp")
    write_navsim_filters(base / "devkit" / FILTERS_SUBDIR)
    write_drivor_checkpoint(base / "drivor.ckpt", cfg)
    (base / "work").mkdir(parents=True, exist_ok=True)
    return {"OPENSCENE_DATA_ROOT": str(base / "openscene"), "NAVSIM_EXP_ROOT": str(base / "exp"),
            "NAVSIM_DEVKIT_ROOT": str(base / "devkit"), "DRIVOR_CKPT": str(base / "drivor.ckpt"),
            "W": str(base / "work")}
