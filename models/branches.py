"""The confidence and refinement branches: a Decoder over the trajectory tokens plus a small head each."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from models.config import ModelConfig
from models.const import N_POSES, POSE_DIM
from models.decoder import Decoder
from models.trajectory_encoder import mlp


class ConfidenceBranch(nn.Module):
    """tokens (B, K, 9, d), scene (B, S, d) -> logit (B, K) of "this candidate needs correcting"."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.decoder = Decoder(cfg.d_model, cfg.n_heads, cfg.ffn_dim, cfg.n_layers, cfg.dropout)
        self.head = mlp(2 * cfg.d_model, cfg.head_hidden, 1)  # [context token ; mean pose token] -> logit

    def forward(self, tokens: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
        x = self.decoder(tokens, scene)  # (B, K, 9, d)
        summary = torch.cat([x[:, :, 0], x[:, :, 1:].mean(dim=2)], dim=-1)  # (B, K, 2d)
        return self.head(summary).squeeze(-1)  # (B, K)


class RefinementBranch(nn.Module):
    """tokens (B, K, 9, d), scene (B, S, d) -> raw (B, K, 8, 3): one (x, y, heading) output per pose token."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.decoder = Decoder(cfg.d_model, cfg.n_heads, cfg.ffn_dim, cfg.n_layers, cfg.dropout)
        self.head = mlp(2 * cfg.d_model, cfg.head_hidden, POSE_DIM)  # [pose token ; context token] -> 3

    def forward(self, tokens: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
        x = self.decoder(tokens, scene)  # (B, K, 9, d)
        ctx = x[:, :, :1].expand(-1, -1, N_POSES, -1)  # (B, K, 8, d)
        return self.head(torch.cat([x[:, :, 1:], ctx], dim=-1))  # (B, K, 8, 3)


def unit_direction(raw: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """(..., 8, 3) -> the same shape with unit L2 norm over the flattened 24 numbers."""
    flat = raw.flatten(-2)
    return F.normalize(flat, dim=-1, eps=eps).reshape(raw.shape)
