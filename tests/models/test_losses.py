"""Losses against hand-computed values."""
from __future__ import annotations

import math

import pytest
import torch

from models.losses import confidence_loss, direction_loss, residual_loss, verifier_loss


def _unit(i: int) -> torch.Tensor:
    u = torch.zeros(8, 3)
    u.view(-1)[i] = 1.0
    return u


def test_direction_loss_hand_values():
    e0, e1 = _unit(0), _unit(1)
    u_hat = torch.stack([e0, e0, (e0 + e1) / math.sqrt(2)])[None]  # (1, 3, 8, 3)
    u_gt = torch.stack([e0, -e0, e1])[None]
    # 1 - cos: 0, 2, 1 - 1/sqrt(2)
    assert direction_loss(u_hat, u_gt).item() == pytest.approx((0 + 2 + 1 - 1 / math.sqrt(2)) / 3, abs=1e-6)


def test_direction_loss_mask_ignores_undefined_targets():
    e0 = _unit(0)
    u_hat = torch.stack([e0, e0])[None]
    u_gt = torch.stack([torch.full((8, 3), float("nan")), -e0])[None]  # the human row's u_gt is undefined
    mask = torch.tensor([[False, True]])
    loss = direction_loss(u_hat.requires_grad_(), u_gt, mask)
    assert loss.item() == pytest.approx(2.0)
    loss.backward()
    assert torch.isfinite(u_hat.grad).all()
    assert direction_loss(u_hat, u_gt, torch.zeros(1, 2, dtype=torch.bool)).item() == 0.0  # nothing valid: 0


def test_confidence_loss_is_bce_of_the_probability():
    logit = torch.tensor([[0.0, 2.0, -1.0]])
    p_gt = torch.tensor([[1.0, 0.0, 0.0]])
    p = torch.sigmoid(logit)
    want = -(math.log(0.5) + math.log(1 - p[0, 1].item()) + math.log(1 - p[0, 2].item())) / 3
    assert confidence_loss(logit, p_gt).item() == pytest.approx(want, abs=1e-6)
    assert confidence_loss(logit, p_gt).item() == pytest.approx(
        torch.nn.functional.binary_cross_entropy(p, p_gt).item(), abs=1e-6)


def test_residual_loss_hand_values():
    r_hat = torch.zeros(1, 2, 8, 3)
    r_gt = torch.zeros(1, 2, 8, 3)
    r_gt[0, 0, :, 0] = 3.0  # 8 of 24 entries off by 3 m -> mean 1.0
    r_gt[0, 1] = 100.0  # masked out
    mask = torch.tensor([[True, False]])
    assert residual_loss(r_hat, r_gt, mask).item() == pytest.approx(1.0)
    scale = torch.tensor([3.0, 1.0, 1.0])
    assert residual_loss(r_hat, r_gt, mask, scale).item() == pytest.approx(1.0 / 3)


def test_combined_loss_weights_the_terms():
    logit = torch.tensor([[0.0, 0.0]])
    p_gt = torch.tensor([[1.0, 0.0]])  # conf = ln 2
    u_hat = torch.stack([_unit(0), _unit(0)])[None]
    u_gt = torch.stack([_unit(0), -_unit(0)])[None]  # dir = (0 + 2) / 2 = 1
    terms = verifier_loss(logit, u_hat, p_gt, u_gt, lam=0.5)
    assert terms.refine.item() == pytest.approx(1.0)
    assert terms.conf.item() == pytest.approx(math.log(2))
    assert terms.total.item() == pytest.approx(0.5 * 1.0 + 0.5 * math.log(2))
    assert verifier_loss(logit, u_hat, p_gt, u_gt, lam=0.2).total.item() == pytest.approx(0.2 + 0.8 * math.log(2))
    # padding: the second candidate is excluded from both terms
    valid = torch.tensor([[True, False]])
    t = verifier_loss(logit, u_hat, p_gt, u_gt, valid=valid)
    assert (t.refine.item(), t.conf.item()) == pytest.approx((0.0, math.log(2)))
    r = verifier_loss(logit, torch.zeros(1, 2, 8, 3), p_gt, torch.ones(1, 2, 8, 3), refine_target="residual")
    assert r.refine.item() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="refine_target"):
        verifier_loss(logit, u_hat, p_gt, u_gt, refine_target="cos")
