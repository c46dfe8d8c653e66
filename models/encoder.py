"""DrivoR's image encoder: a frozen DINOv2 ViT with 16 learned scene registers per camera -> 64 scene tokens."""
from __future__ import annotations

import torch
from torch import nn

from models.config import ModelConfig
from models.const import N_CAMERAS
from models.vit import VisionTransformer


class SceneEncoder(nn.Module):
    """images (B, 4, 3, H, W) normalised -> scene_tokens (B, 4 * scene_registers, d_model), camera-major."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.vit = VisionTransformer(cfg.image_size, cfg.patch_size, cfg.vit_dim, cfg.vit_depth, cfg.vit_heads,
                                     cfg.vit_mlp_dim, cfg.vit_registers, cfg.vit_ln_eps, cfg.layerscale_init,
                                     cfg.lora_rank)
        # One learned set per camera, in cfg.camera_order; no camera geometry is used (as DrivoR).
        self.scene_embeds = nn.Parameter(torch.randn(1, N_CAMERAS, cfg.scene_registers, cfg.vit_dim) * 1e-6)
        self.neck = nn.Linear(cfg.vit_dim, cfg.d_model)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b = images.shape[0]
        s = self.cfg.scene_registers
        torch._assert(images.dim() == 5 and images.shape[1] == N_CAMERAS and images.shape[2] == 3,
                      "images must be (B, 4, 3, H, W)")
        prefix = self.scene_embeds.expand(b, -1, -1, -1).reshape(b * N_CAMERAS, s, self.cfg.vit_dim)  # (B*4, S, D)
        tokens = self.vit(images.flatten(0, 1), prefix)  # (B*4, S+1+R+P, D)
        return self.neck(tokens[:, :s]).reshape(b, N_CAMERAS * s, self.cfg.d_model)  # (B, 64, d)

    def lora_parameters(self) -> list[nn.Parameter]:
        """The LoRA factors (trainable when DrivoR trains the encoder; frozen in DriveVer)."""
        return [p for n, p in self.vit.named_parameters() if ".lora_" in n]
