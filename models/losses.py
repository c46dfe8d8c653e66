"""DriveVer's losses: L = lambda * L_dir + (1 - lambda) * L_conf (design.md section 3.5)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from models.const import DEFAULT_LOSS_LAMBDA, REFINE_TARGETS


def _masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of x over the entries where mask is true; 0 (still differentiable) when none are."""
    if mask is None:
        return x.mean()
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def direction_loss(u_hat: torch.Tensor, u_gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over valid candidates of 1 - <u_hat, u_gt> on the flattened 24-vectors.

    Args:
        u_hat, u_gt: (..., 8, 3) unit directions; u_gt may hold anything (e.g. NaN) where mask is false.
        mask: (...) bool, false where u_gt is undefined (the human trajectory itself).
    """
    if mask is not None:
        u_gt = torch.where(mask[..., None, None], u_gt, torch.zeros_like(u_gt))
    cos = (u_hat * u_gt).flatten(-2).sum(-1)  # (...)
    return _masked_mean(1.0 - cos, mask)


def residual_loss(r_hat: torch.Tensor, r_gt: torch.Tensor, mask: torch.Tensor | None = None,
                  scale: torch.Tensor | None = None) -> torch.Tensor:
    """Mean absolute error of the residual tau_gt - tau, over the 24 numbers and the valid candidates.

    Args:
        r_hat, r_gt: (..., 8, 3) residuals [m, m, rad].
        mask: (...) bool of the candidates that count.
        scale: optional (3,) divisors (the config's traj_scale) that balance metres against radians.
    """
    err = (r_hat - r_gt).abs()
    if scale is not None:
        err = err / scale
    if mask is not None:
        err = torch.where(mask[..., None, None], err, torch.zeros_like(err))
    return _masked_mean(err.flatten(-2).mean(-1), mask)


def confidence_loss(logit: torch.Tensor, p_gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """BCE(sigmoid(logit), p_gt), computed from the logit for numerical stability."""
    bce = F.binary_cross_entropy_with_logits(logit, p_gt.to(logit.dtype), reduction="none")
    return _masked_mean(bce, mask)


@dataclass
class LossTerms:
    total: torch.Tensor  # lambda * refine + (1 - lambda) * conf
    refine: torch.Tensor  # L_dir (cosine) or the L1 residual loss
    conf: torch.Tensor  # L_conf


def verifier_loss(logit: torch.Tensor, u_hat: torch.Tensor, p_gt: torch.Tensor, target: torch.Tensor,
                  target_mask: torch.Tensor | None = None, valid: torch.Tensor | None = None,
                  lam: float = DEFAULT_LOSS_LAMBDA, refine_target: str = "direction",
                  scale: torch.Tensor | None = None) -> LossTerms:
    """The combined loss for B scenes x K candidates.

    Args:
        logit: (B, K) confidence logits; p_gt: (B, K) labels in {0, 1}.
        u_hat: (B, K, 8, 3) the refinement output; target: u_gt ("direction") or tau_gt - tau ("residual").
        target_mask: (B, K) bool, false where the refinement target is undefined.
        valid: (B, K) bool, false for padding candidates (excluded from both terms).
        lam: weight of the refinement term, in [0, 1].
        scale: (3,) residual divisors, used only for "residual".
    """
    if refine_target not in REFINE_TARGETS:
        raise ValueError(f"refine_target {refine_target!r} is not one of {REFINE_TARGETS}")
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"lam must lie in [0, 1], got {lam!r}")
    mask = target_mask
    if valid is not None:
        mask = valid if mask is None else mask & valid
    if refine_target == "direction":
        refine = direction_loss(u_hat, target, mask)
    else:
        refine = residual_loss(u_hat, target, mask, scale)
    conf = confidence_loss(logit, p_gt, valid)
    return LossTerms(total=lam * refine + (1.0 - lam) * conf, refine=refine, conf=conf)
