"""The one architecture record of a DriveVer model; it is stored in every checkpoint and the ONNX manifest."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from models.const import CAMERA_ORDER, N_CAMERAS, REFINE_TARGETS

_TUPLE_FIELDS = ("image_size", "camera_order", "traj_scale", "status_scale")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the encoder, the trajectory encoder and the two branches (no defaults: use a preset)."""

    # Image encoder: DINOv2-style ViT with registers, plus DrivoR's per-camera scene registers and LoRA.
    image_size: tuple[int, int]  # (H, W) [px] per camera; the ViT's position table is built for this grid
    patch_size: int  # [px]; H and W must be multiples of it
    vit_dim: int  # token width (384 for ViT-S)
    vit_depth: int  # transformer blocks (12)
    vit_heads: int  # attention heads (6, head dim 64)
    vit_mlp_dim: int  # MLP hidden width (1536)
    vit_registers: int  # DINOv2 register tokens (4); frozen, outputs discarded
    vit_ln_eps: float  # LayerNorm eps (1e-6)
    layerscale_init: float  # LayerScale gamma at init (1e-5; overwritten by pretrained weights)
    scene_registers: int  # learned scene tokens per camera, placed in front of [cls, reg, patches] (16)
    camera_order: tuple[str, ...]  # which camera each images[:, i] is; scene tokens are camera-major in this order
    lora_rank: int  # LoRA rank on the q and v parts of every block's qkv (32); 0 disables LoRA
    # Trajectory encoder and the two decoder branches.
    d_model: int  # scene-token and decoder width (256); the encoder's neck projects vit_dim -> d_model
    n_heads: int  # decoder attention heads
    ffn_dim: int  # decoder MLP hidden width (1024)
    n_layers: int  # decoder blocks per branch (4)
    dropout: float  # dropout on every decoder residual branch (training only)
    embed_hidden: int  # hidden width of the trajectory encoder's MLPs
    head_hidden: int  # hidden width of the confidence and refinement heads
    traj_scale: tuple[float, float, float]  # (x [m], y [m], heading [rad]) divisors applied to the trajectory input
    status_scale: tuple[float, float, float, float]  # (vx, vy [m/s], ax, ay [m/s^2]) divisors of the ego status
    refine_target: str  # "direction": unit u, cosine loss; "residual": tau_gt - tau in metres/rad, L1 loss

    def __post_init__(self) -> None:
        for name in ("patch_size", "vit_dim", "vit_depth", "vit_heads", "vit_mlp_dim", "scene_registers",
                     "d_model", "n_heads", "ffn_dim", "n_layers", "embed_hidden", "head_hidden"):
            _check_int(name, getattr(self, name), minimum=1)
        _check_int("vit_registers", self.vit_registers, minimum=0)
        _check_int("lora_rank", self.lora_rank, minimum=0)
        if len(self.image_size) != 2:
            raise ValueError(f"image_size must be (H, W), got {self.image_size!r}")
        for name, v in zip(("image height", "image width"), self.image_size):
            _check_int(name, v, minimum=1)
            if v % self.patch_size:
                raise ValueError(f"{name} {v} is not a multiple of patch_size {self.patch_size}")
        if self.vit_dim % self.vit_heads:
            raise ValueError(f"vit_dim {self.vit_dim} is not divisible by vit_heads {self.vit_heads}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by n_heads {self.n_heads}")
        if self.lora_rank > self.vit_dim:
            raise ValueError(f"lora_rank {self.lora_rank} exceeds vit_dim {self.vit_dim}")
        if len(self.camera_order) != N_CAMERAS or len(set(self.camera_order)) != N_CAMERAS:
            raise ValueError(f"camera_order must name {N_CAMERAS} distinct cameras, got {self.camera_order!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout!r}")
        if not self.vit_ln_eps > 0:
            raise ValueError(f"vit_ln_eps must be > 0, got {self.vit_ln_eps!r}")
        for name, n in (("traj_scale", 3), ("status_scale", 4)):
            v = getattr(self, name)
            if len(v) != n or not all(float(s) > 0 for s in v):
                raise ValueError(f"{name} must be {n} positive numbers, got {v!r}")
        if self.refine_target not in REFINE_TARGETS:
            raise ValueError(f"refine_target {self.refine_target!r} is not one of {REFINE_TARGETS}")

    @property
    def grid(self) -> tuple[int, int]:
        """Patch grid (rows, cols) of one camera image."""
        return self.image_size[0] // self.patch_size, self.image_size[1] // self.patch_size

    @property
    def n_scene_tokens(self) -> int:
        """Scene tokens per sample: scene_registers per camera x 4 cameras (64)."""
        return N_CAMERAS * self.scene_registers

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples become lists) for checkpoints and JSON manifests."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        """Rebuild from `to_dict()` output; a missing or unknown key is a ValueError naming it."""
        known = [f.name for f in fields(cls)]
        missing = [k for k in known if k not in d]
        unknown = sorted(set(d) - set(known))
        if missing or unknown:
            raise ValueError(f"model config: missing keys {missing}, unknown keys {unknown}")
        return cls(**{k: tuple(v) if k in _TUPLE_FIELDS else v for k, v in d.items()})


def _check_int(name: str, v: Any, minimum: int) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {v!r}")


def paper() -> ModelConfig:
    """The paper's configuration: DrivoR's ViT-S/14-reg4 encoder at 672x1148, 4-layer d-256 branches (~34M)."""
    return ModelConfig(
        image_size=(672, 1148), patch_size=14, vit_dim=384, vit_depth=12, vit_heads=6, vit_mlp_dim=1536,
        vit_registers=4, vit_ln_eps=1e-6, layerscale_init=1e-5, scene_registers=16, camera_order=CAMERA_ORDER,
        lora_rank=32, d_model=256, n_heads=8, ffn_dim=1024, n_layers=4, dropout=0.1, embed_hidden=1024,
        head_hidden=1024, traj_scale=(30.0, 10.0, 1.0), status_scale=(10.0, 1.0, 2.0, 2.0),
        refine_target="direction",
    )


def tiny() -> ModelConfig:
    """Same code, small: 4-block 96-wide ViT at 112x196, 2-layer d-128 branches (synthetic world, CI, CPU)."""
    return replace(
        paper(), image_size=(112, 196), vit_dim=96, vit_depth=4, vit_heads=3, vit_mlp_dim=384, lora_rank=4,
        d_model=128, n_heads=4, ffn_dim=512, n_layers=2, embed_hidden=256, head_hidden=256,
    )


PRESETS = {"paper": paper, "tiny": tiny}
