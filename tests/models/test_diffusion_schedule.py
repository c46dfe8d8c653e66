"""mini-diffusion's truncated schedule against its definitions: diffusers' "scaled_linear" betas with DDPM's
beta_start/beta_end, alphas_cumprod, DiffusionDrive's two inference timesteps from t = 8, and the DDIM step of a
sample-predicting model computed by hand."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from models.config import tiny
from models.planners.diffusion_config import DiffusionConfig
from models.planners.diffusion_schedule import TruncatedSchedule, scaled_linear_betas

DC = DiffusionConfig(model=tiny(), n_anchors=20)


def _alphas_cumprod() -> np.ndarray:
    """diffusers' "scaled_linear": linspace(sqrt(beta_start), sqrt(beta_end), 1000) ** 2, DDPM's 0.00085, 0.012."""
    betas = np.linspace(np.sqrt(0.00085), np.sqrt(0.012), 1000) ** 2
    return np.cumprod(1.0 - betas)


def test_scaled_linear_betas_and_alphas_cumprod():
    assert (DC.train_steps, DC.beta_start, DC.beta_end) == (1000, 0.00085, 0.012)
    betas = scaled_linear_betas(1000, 0.00085, 0.012).numpy()
    assert betas.shape == (1000,)
    np.testing.assert_allclose(betas[[0, -1]], [0.00085, 0.012], rtol=1e-12)
    # equal steps in sqrt(beta)
    np.testing.assert_allclose(np.diff(np.sqrt(betas)), (np.sqrt(0.012) - np.sqrt(0.00085)) / 999, rtol=1e-9)
    s = TruncatedSchedule(DC)
    np.testing.assert_allclose(s.alphas_cumprod.numpy(), _alphas_cumprod(), rtol=1e-12)
    # by hand: alpha_bar_2 = (1 - b0)(1 - b1)(1 - b2)
    b = betas[:3]
    assert float(s.alpha_bar(2)) == pytest.approx((1 - b[0]) * (1 - b[1]) * (1 - b[2]), rel=1e-12)
    assert float(s.alpha_bar(-1)) == 1.0  # DDIM's final alpha (set_alpha_to_one)
    with pytest.raises(ValueError, match="timesteps must be < 1000"):
        s.alpha_bar(1000)


def test_inference_timesteps_are_diffusiondrives():
    # DiffusionDrive: step_ratio = 20 / step_num; (arange(step_num) * step_ratio).round()[::-1] with 2 steps
    roll = (np.arange(0, 2) * (20 / 2)).round()[::-1].astype(int)
    assert tuple(roll) == DC.infer_timesteps == (10, 0)
    assert DC.infer_t_start == 8 and DC.train_t_max == 50
    # set_timesteps(1000): each step goes from t to t - 1 on the 1000-step grid
    assert [TruncatedSchedule.previous(t) for t in DC.infer_timesteps] == [9, -1]


def test_add_noise_is_q_sample():
    s = TruncatedSchedule(DC)
    x0 = torch.tensor([[0.5, -0.25], [0.0, 1.0]])
    noise = torch.tensor([[1.0, 2.0], [-1.0, 0.5]])
    t = torch.tensor([8, 49])
    ab = _alphas_cumprod()[[8, 49]]
    want = np.sqrt(ab)[:, None] * x0.numpy() + np.sqrt(1 - ab)[:, None] * noise.numpy()
    np.testing.assert_allclose(s.add_noise(x0, noise, t).numpy(), want, rtol=0, atol=1e-6)  # float32 inputs


def test_ddim_step_of_a_sample_prediction_by_hand():
    s = TruncatedSchedule(DC)
    ac = _alphas_cumprod()
    x_t = torch.tensor([0.3, -0.8, 0.95], dtype=torch.float64)
    x0 = torch.tensor([0.2, -1.3, 0.9], dtype=torch.float64)  # -1.3 lies outside the box: clipped, eps is not
    got = s.ddim_step(x_t, x0, 10, 9).numpy()
    ab, ab_prev = ac[10], ac[9]
    eps = (x_t.numpy() - np.sqrt(ab) * x0.numpy()) / np.sqrt(1 - ab)
    want = np.sqrt(ab_prev) * np.clip(x0.numpy(), -1, 1) + np.sqrt(1 - ab_prev) * eps
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # the last step (t = 0 -> -1): alpha_prev = 1, so the result is the clipped prediction
    np.testing.assert_allclose(s.ddim_step(x_t, x0, 0, -1).numpy(), np.clip(x0.numpy(), -1, 1), rtol=1e-12)
    with pytest.raises(ValueError, match="back in time"):
        s.ddim_step(x_t, x0, 3, 3)


def test_config_checks_and_round_trip():
    assert DiffusionConfig.from_dict(DC.to_dict()) == DC
    with pytest.raises(ValueError, match="decrease"):
        replace(DC, infer_timesteps=(0, 10))
    with pytest.raises(ValueError, match="train_t_max"):
        replace(DC, train_t_max=1001)
    with pytest.raises(ValueError, match="x_range"):
        replace(DC, x_range=(5.0, 1.0))
    with pytest.raises(ValueError, match="unknown keys"):
        DiffusionConfig.from_dict({**DC.to_dict(), "anchors": 3})
