"""A DINOv2-style ViT with registers (pre-norm blocks, LayerScale, fused qkv with optional LoRA on q and v).

Parameter names follow the timm layout of drivor-reference.md 5.1 (`patch_embed.proj`, `blocks.{i}.attn.qkv`,
`ls1.gamma`, ...), so a timm state dict loads 1:1; the LoRA factors add `blocks.{i}.attn.qkv.lora_{a,b}_{q,v}`.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class LoRAQKV(nn.Module):
    """Fused qkv projection (the frozen pretrained weight) plus rank-r updates of q and v (k gets none)."""

    def __init__(self, dim: int, rank: int):
        super().__init__()
        self.dim, self.rank = dim, rank
        self.weight = nn.Parameter(torch.empty(3 * dim, dim))  # rows: q, k, v
        self.bias = nn.Parameter(torch.zeros(3 * dim))
        nn.init.trunc_normal_(self.weight, std=0.02)
        if rank:
            self.lora_a_q = nn.Linear(dim, rank, bias=False)
            self.lora_b_q = nn.Linear(rank, dim, bias=False)
            self.lora_a_v = nn.Linear(dim, rank, bias=False)
            self.lora_b_v = nn.Linear(rank, dim, bias=False)
            for a, b in ((self.lora_a_q, self.lora_b_q), (self.lora_a_v, self.lora_b_v)):
                nn.init.kaiming_uniform_(a.weight, a=math.sqrt(5))
                nn.init.zeros_(b.weight)  # step 0 equals the pretrained ViT

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return q, k, v, each (..., dim)."""
        q, k, v = F.linear(x, self.weight, self.bias).split(self.dim, dim=-1)
        if self.rank:
            q = q + self.lora_b_q(self.lora_a_q(x))
            v = v + self.lora_b_v(self.lora_a_v(x))
        return q, k, v


class ViTAttention(nn.Module):
    """Multi-head self-attention over all tokens of one image."""

    def __init__(self, dim: int, heads: int, lora_rank: int):
        super().__init__()
        self.heads = heads
        self.qkv = LoRAQKV(dim, lora_rank)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m, n, d = x.shape
        q, k, v = (t.reshape(m, n, self.heads, d // self.heads).transpose(1, 2) for t in self.qkv(x))  # (M, h, N, hd)
        y = F.scaled_dot_product_attention(q, k, v)  # scale 1/sqrt(hd)
        return self.proj(y.transpose(1, 2).reshape(m, n, d))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init: float):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()  # exact erf GELU, as DINOv2
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class ViTBlock(nn.Module):
    """x + ls1(attn(norm1 x)), then x + ls2(mlp(norm2 x))."""

    def __init__(self, dim: int, heads: int, mlp_dim: int, eps: float, ls_init: float, lora_rank: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = ViTAttention(dim, heads, lora_rank)
        self.ls1 = LayerScale(dim, ls_init)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, mlp_dim)
        self.ls2 = LayerScale(dim, ls_init)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class PatchEmbed(nn.Module):
    def __init__(self, patch: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch, stride=patch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)  # (M, gh*gw, D), row-major over the grid


class VisionTransformer(nn.Module):
    """Patch embedding + absolute position table on the patches only; tokens [prefix | cls | reg | patches]."""

    def __init__(self, image_size: tuple[int, int], patch: int, dim: int, depth: int, heads: int, mlp_dim: int,
                 registers: int, eps: float, ls_init: float, lora_rank: int):
        super().__init__()
        self.image_size = tuple(image_size)
        self.grid = (image_size[0] // patch, image_size[1] // patch)
        self.patch_embed = PatchEmbed(patch, dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))  # includes its position embedding (timm layout)
        self.reg_token = nn.Parameter(torch.zeros(1, registers, dim))  # no position embedding
        self.pos_embed = nn.Parameter(torch.zeros(1, self.grid[0] * self.grid[1], dim))  # (1, gh*gw, D)
        self.blocks = nn.ModuleList(ViTBlock(dim, heads, mlp_dim, eps, ls_init, lora_rank) for _ in range(depth))
        self.norm = nn.LayerNorm(dim, eps=eps)
        for p in (self.cls_token, self.reg_token, self.pos_embed):
            nn.init.trunc_normal_(p, std=0.02)

    def forward(self, images: torch.Tensor, prefix: torch.Tensor) -> torch.Tensor:
        """images (M, 3, H, W) normalised, prefix (M, S, D) -> normed tokens (M, S + 1 + R + gh*gw, D)."""
        torch._assert(tuple(images.shape[-2:]) == self.image_size, "image size differs from the model's")
        m = images.shape[0]
        x = self.patch_embed(images) + self.pos_embed  # (M, P, D)
        x = torch.cat([prefix, self.cls_token.expand(m, -1, -1), self.reg_token.expand(m, -1, -1), x], dim=1)
        for block in self.blocks:
            x = block(x)
        return self.norm(x)
