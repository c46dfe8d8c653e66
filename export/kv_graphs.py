"""Shared scene K/V: the heads' cross-attention keys/values of the scene tokens, made once per scene.

Every decoder layer of both branches projects the same scene tokens into its own keys and values
(`cross_attn.project_kv(cross_norm_kv(scene))`): the weights differ per layer and per head, so "sharing" means
one graph (`SceneKVGraph`, scene_tokens -> scene_kv) that makes all of them at once, and head graphs that read
their slice of that one tensor instead of projecting the tokens themselves. The runtime then runs the projection
once per scene, not once per head and call (runtime.verifier remembers the last scene's K/V).

The head graphs are the model's own `confidence_head` / `refinement_head` on a copy whose cross-attention reads
the given K/V (`with_given_kv`), so the exported function is the same code path with the projection moved out.
"""
from __future__ import annotations

import copy

import torch
from torch import nn

from models.verifier import DriveVer

BRANCHES = ("confidence_branch", "refinement_branch")  # in runtime.contract.HEAD_GRAPHS order


def scene_kv(model: DriveVer, scene_tokens: torch.Tensor) -> torch.Tensor:
    """scene_tokens (1, S, d) -> (2 heads, n_layers, 2 = key/value, n_heads, S, d / n_heads)."""
    per_branch = []
    for name in BRANCHES:
        layers = getattr(model, name).decoder.layers
        per_branch.append(torch.stack([torch.stack(layer.cross_attn.project_kv(layer.cross_norm_kv(scene_tokens)))
                                       for layer in layers]))  # (L, 2, 1, h, S, hd)
    return torch.stack(per_branch)[:, :, :, 0]


class SceneKVGraph(nn.Module):
    """scene_kv.onnx: scene_tokens (1, S, d) -> scene_kv (2, L, 2, h, S, hd)."""

    def __init__(self, model: DriveVer):
        super().__init__()
        self.model = model

    def forward(self, scene_tokens: torch.Tensor) -> torch.Tensor:
        return scene_kv(self.model, scene_tokens)


class _LayerKV(nn.Module):
    """Stands in for a layer's `cross_norm_kv`: picks this (head, layer)'s (2, h, S, hd) out of scene_kv."""

    def __init__(self, branch: int, layer: int):
        super().__init__()
        self.branch, self.layer = branch, layer

    def forward(self, kv: torch.Tensor) -> torch.Tensor:
        return kv[self.branch, self.layer]


def _split_kv(kv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Stands in for `cross_attn.project_kv`: (2, h, S, hd) -> k, v each (1, h, S, hd), already projected."""
    return kv[0][None], kv[1][None]


def with_given_kv(model: DriveVer) -> DriveVer:
    """A copy of `model` whose heads take scene_kv (from `scene_kv`) where they took the scene tokens."""
    out = copy.deepcopy(model).eval()
    for b, name in enumerate(BRANCHES):
        for i, layer in enumerate(getattr(out, name).decoder.layers):
            layer.cross_norm_kv = _LayerKV(b, i)
            layer.cross_attn.project_kv = _split_kv
    return out
