"""What a mini-diffusion planner is: its encoder's config, its anchors' count, its denoiser, its truncated
noise schedule and its loss. Stored in every mini-diffusion checkpoint (torch-free)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from models.config import ModelConfig

DIFFUSION_KIND = "mini-diffusion"
OFFSET_FROM = ("noisy", "anchor")


@dataclass(frozen=True)
class DiffusionConfig:
    """mini-diffusion: DiffusionDrive's truncated diffusion over fixed anchors, on a frozen mini-drivor encoder.

    `model` is the frozen encoder's config (its scene tokens (T, d_model) are the denoiser's memory; the denoiser
    takes its width d_model, heads n_heads, FFN ffn_dim and head width head_hidden from it). Defaults are
    DiffusionDrive's (hustvl/DiffusionDrive, transfuser_model_v2.py) unless said otherwise."""

    model: ModelConfig
    n_anchors: int  # K modes; the anchors themselves are a buffer of the network (they travel with the weights)
    n_layers: int = 2  # cascaded denoiser layers (each predicts; the next starts from its detached positions)
    dropout: float = 0.1
    # where the first layer's predicted offsets start: "noisy", the noisy positions (DiffusionDrive's: that layer
    # must cancel the noise it is given, which it did not learn on the quickstart-size world), or "anchor", each
    # mode's clean anchor. Top-mode PDMS on 8 held-out navtrain logs (48 challenging scenes): "noisy" 63.6 and 61.7
    # (seeds 0, 1), "anchor" 76.7 and 71.8 at 30 epochs; 64.2 vs 69.2 at 100 (seed 0); oracle of K 93-95 vs 97-99
    offset_from: str = "anchor"
    point_freqs: int = 6  # sin/cos frequencies 2^0..2^(F-1) (x pi) of each normalised position (DD: a sine embedding)
    # truncated DDIM ("scaled_linear" betas, predicting the sample)
    train_steps: int = 1000
    beta_start: float = 0.00085
    beta_end: float = 0.012
    train_t_max: int = 50  # training noises the anchors at t uniform in [0, train_t_max)
    infer_t_start: int = 8  # inference noises the anchors to t = infer_t_start ...
    infer_timesteps: tuple[int, ...] = (10, 0)  # ... then denoises at these timesteps (DD: 2 steps, 10 -> 0)
    # positions are diffused in [-1, 1]: x over x_range, y over y_range [m] (DD's NAVSIM box)
    x_range: tuple[float, float] = (-1.2, 55.7)
    y_range: tuple[float, float] = (-20.0, 26.0)
    # loss: focal classification of the mode nearest the human + L1 of that mode (summed over the layers)
    cls_weight: float = 10.0
    reg_weight: float = 8.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0

    def __post_init__(self) -> None:
        for name in ("n_anchors", "n_layers", "train_steps", "train_t_max"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.point_freqs, int) or self.point_freqs < 0:
            raise ValueError(f"point_freqs must be an integer >= 0, got {self.point_freqs!r}")
        if self.offset_from not in OFFSET_FROM:
            raise ValueError(f"offset_from must be one of {OFFSET_FROM}, got {self.offset_from!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout!r}")
        if not 0.0 < self.beta_start < self.beta_end < 1.0:
            raise ValueError(f"need 0 < beta_start < beta_end < 1, got {self.beta_start}, {self.beta_end}")
        if self.train_t_max > self.train_steps:
            raise ValueError(f"train_t_max {self.train_t_max} exceeds train_steps {self.train_steps}")
        steps = (self.infer_t_start, *self.infer_timesteps)
        if not self.infer_timesteps or any(not isinstance(t, int) or not 0 <= t < self.train_steps for t in steps):
            raise ValueError(f"infer_t_start and infer_timesteps must be integers in [0, {self.train_steps}), got "
                             f"{self.infer_t_start}, {self.infer_timesteps}")
        if list(self.infer_timesteps) != sorted(set(self.infer_timesteps), reverse=True):
            raise ValueError(f"infer_timesteps must decrease strictly, got {self.infer_timesteps}")
        for name in ("x_range", "y_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} must be (min, max) with min < max, got {getattr(self, name)}")
        if not (self.cls_weight >= 0 and self.reg_weight >= 0 and self.focal_gamma >= 0
                and 0.0 <= self.focal_alpha <= 1.0):
            raise ValueError("loss weights and focal_gamma must be >= 0 and focal_alpha in [0, 1]")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        for k in ("infer_timesteps", "x_range", "y_range"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "DiffusionConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown or "model" not in d or "n_anchors" not in d:
            raise ValueError(f"mini-diffusion config: unknown keys {unknown}; needs 'model' and 'n_anchors'")
        tuples = {k: tuple(d[k]) for k in ("infer_timesteps", "x_range", "y_range") if k in d}
        return cls(**{**d, **tuples, "model": ModelConfig.from_dict(d["model"])})
