"""The truncated diffusion schedule of mini-diffusion: DDPM's "scaled_linear" betas, forward noising, and the
deterministic DDIM step of a model that predicts the sample (diffusers' DDIMScheduler with eta = 0,
clip_sample to [-1, 1], set_alpha_to_one), the scheduler DiffusionDrive uses.

DiffusionDrive calls `set_timesteps(1000)` before its two inference steps at t = 10 and t = 0, so each DDIM step
goes from t to t - 1 (the 1000-step grid), not from 10 to 0; below t = 0 the cumulative alpha is 1. `previous`
gives that grid's predecessor; `ddim_step` takes any pair.
"""
from __future__ import annotations

import torch

from models.planners.diffusion_config import DiffusionConfig


def scaled_linear_betas(steps: int, beta_start: float, beta_end: float) -> torch.Tensor:
    """beta_t = (sqrt(beta_start) + t / (steps - 1) (sqrt(beta_end) - sqrt(beta_start)))^2, t = 0..steps-1, float64."""
    return torch.linspace(beta_start ** 0.5, beta_end ** 0.5, steps, dtype=torch.float64) ** 2


class TruncatedSchedule:
    """alphas_cumprod of the config's betas, and the operations on it (float64 tables, results in the input's
    dtype and device)."""

    def __init__(self, dc: DiffusionConfig):
        self.dc = dc
        self.betas = scaled_linear_betas(dc.train_steps, dc.beta_start, dc.beta_end)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)

    def alpha_bar(self, t: torch.Tensor | int) -> torch.Tensor:
        """Cumulative alpha at timesteps t (any shape; t < 0 gives 1, DDIM's final alpha)."""
        t = torch.as_tensor(t, dtype=torch.long)
        if bool((t >= self.dc.train_steps).any()):
            raise ValueError(f"timesteps must be < {self.dc.train_steps}, got {t.max().item()}")
        return torch.where(t >= 0, self.alphas_cumprod[t.clamp(min=0)], torch.ones((), dtype=torch.float64))

    @staticmethod
    def previous(t: int) -> int:
        """The step before t on the 1000-step inference grid DiffusionDrive sets: t - 1."""
        return t - 1

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """q(x_t | x_0): sqrt(ab_t) x0 + sqrt(1 - ab_t) noise, t (B,) per sample of x0 (B, ...)."""
        ab = self.alpha_bar(t.cpu()).to(x0.device, x0.dtype).reshape(-1, *([1] * (x0.dim() - 1)))
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise

    def ddim_step(self, sample: torch.Tensor, predicted: torch.Tensor, t: int, t_prev: int) -> torch.Tensor:
        """x_{t_prev} from x_t = `sample` and the model's x_0 = `predicted` (eta = 0): eps = (x_t - sqrt(ab_t) x_0) /
        sqrt(1 - ab_t) with the unclipped x_0, then sqrt(ab_prev) clip(x_0, -1, 1) + sqrt(1 - ab_prev) eps."""
        if not t_prev < t:
            raise ValueError(f"a DDIM step goes back in time: t_prev {t_prev} must be < t {t}")
        ab, ab_prev = (float(self.alpha_bar(s)) for s in (t, t_prev))
        eps = (sample - ab ** 0.5 * predicted) / (1.0 - ab) ** 0.5
        return ab_prev ** 0.5 * predicted.clamp(-1.0, 1.0) + (1.0 - ab_prev) ** 0.5 * eps
