"""mini-diffusion's network: a frozen mini-drivor SceneEncoder and DiffusionDrive's truncated-diffusion denoiser.

Written after the public description of DiffusionDrive (hustvl/DiffusionDrive, transfuser_model_v2.py): K fixed
anchors, their positions noised in [-1, 1] and embedded per mode; cascaded layers that cross-attend to the scene
and the ego status, run an FFN and a timestep modulation (x (1 + scale) + shift), then predict each mode's pose
offsets from its noisy positions, its headings and a classification logit. Differences: the memory is the
encoder's 64 scene tokens plus one ego-status + command token (DiffusionDrive: BEV features sampled at the
positions, agent queries and the ego query; mini-drivor has no BEV map or agent detector); each layer adds the
embedding of its current positions to the mode features (DiffusionDrive re-samples BEV features there); and by
default the first layer's offsets start from each mode's clean anchor, not from its noisy positions
(`DiffusionConfig.offset_from`; DiffusionDrive's choice is "noisy").
"""
from __future__ import annotations

import math

import torch
from torch import nn

from models.const import N_COMMANDS, N_POSES, POSE_DIM, STATUS_DIM
from models.decoder import Attention
from models.encoder import SceneEncoder
from models.planners.diffusion_config import DiffusionConfig
from models.planners.diffusion_schedule import TruncatedSchedule
from models.trajectory_encoder import command_one_hot, mlp

CLS_PRIOR = 0.01  # every mode's score at init (RetinaNet's focal-loss start, as DiffusionDrive's classification head)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding (B, dim) of integer timesteps (B,): [sin(t w_i), cos(t w_i)], w_i = 10000^(-i / (dim/2 - 1))."""
    half = dim // 2
    w = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
    a = t.float()[:, None] * w[None]
    return torch.cat([a.sin(), a.cos()], dim=-1)


def fourier_features(u: torch.Tensor, freqs: int) -> torch.Tensor:
    """(..., n) -> (..., n (1 + 2 freqs)): u, sin(2^k pi u), cos(2^k pi u) for k < freqs."""
    if freqs == 0:
        return u
    scale = math.pi * 2.0 ** torch.arange(freqs, device=u.device, dtype=u.dtype)  # (F,)
    a = u[..., None] * scale  # (..., n, F)
    return torch.cat([u, a.sin().flatten(-2), a.cos().flatten(-2)], dim=-1)


class DenoiserLayer(nn.Module):
    """modes (B, K, d) -> (modes, pose offsets and headings (B, K, 8, 3) before traj_scale, logits (B, K)):
    pre-norm cross-attention to the memory (scene tokens + ego token), FFN, timestep modulation, then the
    regression head (starting at zero) and the classification head (starting at the score CLS_PRIOR)."""

    def __init__(self, d: int, heads: int, ffn: int, head_hidden: int, dropout: float):
        super().__init__()
        self.cross_norm_q = nn.LayerNorm(d)
        self.cross_norm_kv = nn.LayerNorm(d)
        self.cross_attn = Attention(d, heads)
        self.mlp_norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, ffn), nn.GELU(), nn.Dropout(dropout), nn.Linear(ffn, d))
        self.drop = nn.Dropout(dropout)
        self.out_norm = nn.LayerNorm(d)
        self.modulation = nn.Sequential(nn.Mish(), nn.Linear(d, 2 * d))
        self.reg = mlp(d, head_hidden, N_POSES * POSE_DIM)
        nn.init.zeros_(self.reg[-1].weight)  # offsets start at zero: each mode starts as its noisy anchor
        nn.init.zeros_(self.reg[-1].bias)
        self.cls = mlp(d, head_hidden, 1)
        nn.init.constant_(self.cls[-1].bias, -math.log((1.0 - CLS_PRIOR) / CLS_PRIOR))  # focal loss's prior start

    def forward(self, x: torch.Tensor, memory: torch.Tensor, temb: torch.Tensor):
        b, k, d = x.shape
        mk, mv = self.cross_attn.project_kv(self.cross_norm_kv(memory))
        x = x + self.drop(self.cross_attn(self.cross_norm_q(x), mk, mv))
        x = x + self.drop(self.mlp(self.mlp_norm(x)))
        scale, shift = self.modulation(temb)[:, None].chunk(2, dim=-1)  # (B, 1, d) each
        x = self.out_norm(x) * (1.0 + scale) + shift
        return x, self.reg(x).reshape(b, k, N_POSES, POSE_DIM), self.cls(x)[..., 0]


class MiniDiffusion(nn.Module):
    """Frozen encoder (images -> scene tokens) + denoiser (scene tokens, ego status, command, noisy anchors, t ->
    every mode's trajectory (B, K, 8, 3) and classification logit (B, K)). Trajectories are in the rear-axle frame
    (x forward, y left [m], heading [rad]); the anchors (K, 8, 3) are a buffer saved with the weights."""

    uses_images = True

    def __init__(self, dc: DiffusionConfig):
        super().__init__()
        self.dc = dc
        cfg = dc.model
        d = cfg.d_model
        self.encoder = SceneEncoder(cfg).requires_grad_(False)
        self.register_buffer("anchors", torch.zeros(dc.n_anchors, N_POSES, POSE_DIM))
        self.register_buffer("status_scale", torch.tensor(cfg.status_scale, dtype=torch.float32), persistent=False)
        self.register_buffer("traj_scale", torch.tensor(cfg.traj_scale, dtype=torch.float32), persistent=False)
        lo = torch.tensor([dc.x_range[0], dc.y_range[0]], dtype=torch.float32)
        hi = torch.tensor([dc.x_range[1], dc.y_range[1]], dtype=torch.float32)
        self.register_buffer("box_lo", lo, persistent=False)
        self.register_buffer("box_hi", hi, persistent=False)
        self.schedule = TruncatedSchedule(dc)
        self.points = mlp(N_POSES * 2 * (1 + 2 * dc.point_freqs), cfg.embed_hidden, d)
        self.context = mlp(STATUS_DIM + N_COMMANDS, cfg.embed_hidden, d)
        self.time = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        self.layers = nn.ModuleList(DenoiserLayer(d, cfg.n_heads, cfg.ffn_dim, cfg.head_hidden, dc.dropout)
                                    for _ in range(dc.n_layers))

    def set_anchors(self, anchors: torch.Tensor) -> None:
        """Copy the (K, 8, 3) anchors in (`models.planners.anchors`); they stay fixed."""
        anchors = torch.as_tensor(anchors, dtype=torch.float32)
        if anchors.shape != self.anchors.shape:
            raise ValueError(f"anchors {tuple(anchors.shape)} do not fit this planner's {tuple(self.anchors.shape)}")
        self.anchors.copy_(anchors)

    def normalise(self, xy: torch.Tensor) -> torch.Tensor:
        """Positions [m] -> the diffusion box [-1, 1] (x over x_range, y over y_range)."""
        return 2.0 * (xy - self.box_lo) / (self.box_hi - self.box_lo) - 1.0

    def denormalise(self, u: torch.Tensor) -> torch.Tensor:
        return (u + 1.0) / 2.0 * (self.box_hi - self.box_lo) + self.box_lo

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 4, 3, H, W) normalised -> scene tokens (B, T, d), rounded to float16 and back, as the token
        cache stores them (so cached and freshly encoded scenes give the denoiser the same numbers)."""
        return self.encoder(images).half().float()

    def denoise(self, scene: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor, points: torch.Tensor,
                t: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Every layer's (trajectories (B, K, 8, 3), logits (B, K)) for noisy positions `points` (B, K, 8, 2) [m] at
        timesteps t (B,). The first layer's positions are its predicted offsets plus the noisy positions
        (`offset_from` "noisy", DiffusionDrive's) or plus its mode's anchor ("anchor"); each later layer's are its
        offsets plus the previous layer's positions, from which it starts (detached)."""
        b, k = points.shape[:2]
        status = torch.cat([ego_status / self.status_scale, command_one_hot(command, ego_status.dtype)], dim=-1)
        ctx = self.context(status)  # (B, d)
        memory = torch.cat([scene, ctx[:, None]], dim=1)  # (B, T + 1, d)
        temb = self.time(timestep_embedding(t, ctx.shape[-1]))  # (B, d)
        x = ctx[:, None].expand(b, k, -1)
        regs, logits = [], []
        base = points if self.dc.offset_from == "noisy" else self.anchors[None, :, :, :2].expand(b, -1, -1, -1)
        for layer in self.layers:
            x = x + self.points(fourier_features(self.normalise(points).reshape(b, k, -1), self.dc.point_freqs))
            x, out, logit = layer(x, memory, temb)
            out = out * self.traj_scale  # (x / 30 m, y / 10 m, heading / 1 rad) as every planner's head
            traj = torch.cat([base + out[..., :2], out[..., 2:]], dim=-1)
            regs.append(traj)
            logits.append(logit)
            points = base = traj[..., :2].detach()
        return regs, logits

    def noisy_anchors(self, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The anchors noised to timesteps t (B,) with noise (B, K, 8, 2), clipped to the box, in metres."""
        x0 = self.normalise(self.anchors[..., :2]).expand(noise.shape[0], -1, -1, -1)
        return self.denormalise(self.schedule.add_noise(x0, noise, t).clamp(-1.0, 1.0))

    def forward(self, scene: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor, t: torch.Tensor,
                noise: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Training: denoise the anchors noised to t (B,) with noise (B, K, 8, 2); every layer's outputs."""
        return self.denoise(scene, ego_status, command, self.noisy_anchors(noise, t), t)

    @torch.no_grad()
    def sample(self, scene: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor,
               noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inference: the anchors noised to infer_t_start with `noise` (B, K, 8, 2), then a DDIM step at each of
        infer_timesteps (t -> t - 1) on the last layer's positions. (every mode (B, K, 8, 3), scores (B, K) = the
        sigmoid of the last call's logits)."""
        dc = self.dc
        b = scene.shape[0]
        x0 = self.normalise(self.anchors[..., :2]).expand(b, -1, -1, -1)
        x = self.schedule.add_noise(x0, noise, torch.full((b,), dc.infer_t_start, dtype=torch.long))
        traj = logit = None
        for t in dc.infer_timesteps:
            points = self.denormalise(x.clamp(-1.0, 1.0))
            regs, logits = self.denoise(scene, ego_status, command, points,
                                        torch.full((b,), t, dtype=torch.long, device=scene.device))
            traj, logit = regs[-1], logits[-1]
            x = self.schedule.ddim_step(x, self.normalise(traj[..., :2]), t, self.schedule.previous(t))
        return traj, torch.sigmoid(logit)
