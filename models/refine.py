"""Run-time refinement in torch: gate by confidence, then move the gated candidates (evaluation and tests)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from models.const import DEFAULT_ALPHA, DEFAULT_THRESHOLD, wrap_heading_tensor
from models.verifier import DriveVer


@dataclass(frozen=True)
class RefineOptions:
    """Inference knobs (not architecture)."""

    threshold: float = DEFAULT_THRESHOLD  # p_th: a candidate is refined when p > p_th
    alpha: float = DEFAULT_ALPHA  # step along u ("direction" models); "residual" models add the residual as is
    use_confidence: bool = True  # False: the ablation that skips the confidence branch and refines everything

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"threshold must lie in [0, 1], got {self.threshold!r}")
        if not math.isfinite(self.alpha) or self.alpha < 0:
            raise ValueError(f"alpha must be finite and >= 0, got {self.alpha!r}")


@dataclass
class Refined:
    trajectory: torch.Tensor  # (N, 8, 3) refined where gated, else the input
    confidence: torch.Tensor  # (N,) p; NaN where the confidence branch was skipped
    refined: torch.Tensor  # (N,) bool


@torch.no_grad()
def refine(model: DriveVer, scene_tokens: torch.Tensor, trajectory: torch.Tensor, ego_status: torch.Tensor,
           command: torch.Tensor, options: RefineOptions = RefineOptions()) -> Refined:
    """scene_tokens (1, S, d), trajectory (N, 8, 3), ego_status (1, 4), command (1, 4) one-hot -> Refined.

    Headings are wrapped back to [-pi, pi] after the step.
    """
    n = trajectory.shape[0]
    if options.use_confidence:
        p = model.confidence_head(scene_tokens, trajectory, ego_status, command)
        gate = p > options.threshold
    else:
        p = torch.full((n,), float("nan"), dtype=trajectory.dtype)
        gate = torch.ones(n, dtype=torch.bool)
    out = trajectory.clone()
    if gate.any():
        step = model.refinement_head(scene_tokens, trajectory[gate], ego_status, command)
        if model.cfg.refine_target == "direction":
            step = options.alpha * step
        moved = trajectory[gate] + step
        moved[..., 2] = wrap_heading_tensor(moved[..., 2])
        out[gate] = moved
    return Refined(trajectory=out, confidence=p, refined=gate)
