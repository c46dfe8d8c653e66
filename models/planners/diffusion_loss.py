"""mini-diffusion's loss (DiffusionDrive's): per denoiser layer, a sigmoid focal loss classifying the mode whose
anchor lies nearest the human trajectory, plus the L1 of that mode's trajectory to the human's; weights 10 and 8,
summed over the layers. So the classification scores learn "nearest the human", not the PDM score."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from models.const import wrap_heading_tensor


def sigmoid_focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float, gamma: float) -> torch.Tensor:
    """Mean over every element of FL = -a_t (1 - p_t)^gamma log(p_t) (Lin et al. 2017), p = sigmoid(logit),
    p_t = p where the target is 1 else 1 - p, a_t = alpha where the target is 1 else 1 - alpha."""
    p = torch.sigmoid(logits)
    p_t = p * targets + (1.0 - p) * (1.0 - targets)
    a_t = alpha * targets + (1.0 - alpha) * (1.0 - targets)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")  # -log(p_t), stable
    return (a_t * (1.0 - p_t) ** gamma * ce).mean()


def nearest_anchor(anchors_xy: torch.Tensor, target_xy: torch.Tensor) -> torch.Tensor:
    """(B,) index of the anchor (K, 8, 2) with the smallest mean pose distance [m] to each target (B, 8, 2)."""
    d = torch.linalg.norm(target_xy[:, None] - anchors_xy[None], dim=-1).mean(-1)  # (B, K)
    return d.argmin(dim=1)


def diffusion_loss(regs: list[torch.Tensor], logits: list[torch.Tensor], anchors_xy: torch.Tensor,
                   target: torch.Tensor, *, cls_weight: float, reg_weight: float, alpha: float,
                   gamma: float) -> dict[str, torch.Tensor]:
    """{"loss", "cls", "reg"} summed over the layers: regs (B, K, 8, 3) and logits (B, K) of each layer, target
    (B, 8, 3). reg is the mean L1 over (x [m], y [m], heading [rad], wrapped) of the nearest mode alone."""
    mode = nearest_anchor(anchors_xy, target[..., :2])  # (B,)
    onehot = F.one_hot(mode, anchors_xy.shape[0]).to(target.dtype)  # (B, K)
    rows = torch.arange(target.shape[0], device=target.device)
    cls = reg = torch.zeros((), device=target.device)
    for r, lg in zip(regs, logits):
        cls = cls + sigmoid_focal_loss(lg, onehot, alpha, gamma)
        diff = r[rows, mode] - target  # (B, 8, 3)
        diff = torch.cat([diff[..., :2], wrap_heading_tensor(diff[..., 2:])], dim=-1)
        reg = reg + diff.abs().mean()
    return {"loss": cls_weight * cls + reg_weight * reg, "cls": cls, "reg": reg}
