"""Transformer decoder over trajectory tokens: self-attention within one candidate, cross-attention to scenes.

Candidates never attend to each other: self-attention runs on each candidate's own tokens, and cross-attention
treats every query independently, so a candidate's output does not depend on the others in the batch. The scene
tokens' keys/values are projected once per call (B, 64, d) and shared by all candidates of that scene.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention with a query projection and a packed key/value projection."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, d)

    def project_kv(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, Lk, d) -> k, v, each (B, heads, Lk, d / heads)."""
        b, n, d = x.shape
        k, v = self.kv(x).reshape(b, n, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        return k, v

    def forward(self, x: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """x (B, Lq, d) attends to k, v (B, heads, Lk, hd) -> (B, Lq, d)."""
        b, n, d = x.shape
        q = self.q(x).reshape(b, n, self.heads, d // self.heads).transpose(1, 2)  # (B, h, Lq, hd)
        y = F.scaled_dot_product_attention(q, k, v)  # (B, h, Lq, hd)
        return self.out(y.transpose(1, 2).reshape(b, n, d))


class DecoderBlock(nn.Module):
    """Pre-norm: self-attention within a candidate, cross-attention to the scene tokens, MLP."""

    def __init__(self, d: int, heads: int, ffn: int, dropout: float):
        super().__init__()
        self.self_norm = nn.LayerNorm(d)
        self.self_attn = Attention(d, heads)
        self.cross_norm_q = nn.LayerNorm(d)
        self.cross_norm_kv = nn.LayerNorm(d)
        self.cross_attn = Attention(d, heads)
        self.mlp_norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, ffn), nn.GELU(), nn.Dropout(dropout), nn.Linear(ffn, d))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
        """x (B, K, L, d) trajectory tokens, scene (B, S, d) -> (B, K, L, d)."""
        b, k, n, d = x.shape
        h = self.self_norm(x).reshape(b * k, n, d)  # each candidate is its own sequence
        x = x + self.drop(self.self_attn(h, *self.self_attn.project_kv(h))).reshape(b, k, n, d)
        sk, sv = self.cross_attn.project_kv(self.cross_norm_kv(scene))  # once per scene, shared by its K candidates
        q = self.cross_norm_q(x).reshape(b, k * n, d)  # queries attend independently of each other
        x = x + self.drop(self.cross_attn(q, sk, sv)).reshape(b, k, n, d)
        return x + self.drop(self.mlp(self.mlp_norm(x)))


class Decoder(nn.Module):
    """n_layers DecoderBlocks and a final LayerNorm."""

    def __init__(self, d: int, heads: int, ffn: int, n_layers: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(DecoderBlock(d, heads, ffn, dropout) for _ in range(n_layers))
        self.norm = nn.LayerNorm(d)

    def forward(self, x: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, scene)
        return self.norm(x)
