"""The base planners: constant-velocity (no weights), ego-mlp (ego status + command) and mini-drivor (cameras).

Every planner maps a batch {ego_status (B, 4), command (B,) int, images (B, 4, 3, H, W) normalised (mini-drivor
only)} to trajectories (B, 8, 3) in the current rear-axle frame (x forward [m], y left [m], heading [rad]).
"""
from __future__ import annotations

import torch
from torch import nn

from models.const import N_CAMERAS, N_COMMANDS, N_POSES, POSE_DIM, STATUS_DIM, wrap_heading_tensor
from models.decoder import Decoder
from models.encoder import SceneEncoder
from models.planners.config import BEV_CHANNELS, IMITATION_LOSSES, PlannerConfig, bev_grid
from models.trajectory_encoder import command_one_hot, mlp

POSE_DT = 0.5  # [s] between poses


def constant_velocity(ego_status: torch.Tensor) -> torch.Tensor:
    """NAVSIM's constant-velocity agent: straight ahead at the current speed. ego_status (B, 4) -> (B, 8, 3)."""
    speed = torch.hypot(ego_status[:, 0], ego_status[:, 1])  # (B,)
    t = POSE_DT * torch.arange(1, N_POSES + 1, dtype=ego_status.dtype, device=ego_status.device)  # (8,)
    out = torch.zeros(ego_status.shape[0], N_POSES, POSE_DIM, dtype=ego_status.dtype, device=ego_status.device)
    out[..., 0] = speed[:, None] * t
    return out


def _context(ego_status: torch.Tensor, command: torch.Tensor, status_scale: torch.Tensor) -> torch.Tensor:
    return torch.cat([ego_status / status_scale, command_one_hot(command, ego_status.dtype)], dim=-1)  # (B, 8)


def ego_network(pc: PlannerConfig) -> nn.Sequential:
    """ego-mlp's network: (ego status / status_scale, one-hot command) (B, 8) -> 24 numbers (before traj_scale)."""
    layers, width = [], STATUS_DIM + N_COMMANDS
    for _ in range(pc.mlp_layers):
        layers += [nn.Linear(width, pc.mlp_hidden), nn.GELU()]
        width = pc.mlp_hidden
    layers.append(nn.Linear(width, N_POSES * POSE_DIM))
    return nn.Sequential(*layers)


class EgoMLP(nn.Module):
    """MLP on (ego status / status_scale, one-hot command) -> 24 numbers x traj_scale."""

    uses_images = False

    def __init__(self, pc: PlannerConfig):
        super().__init__()
        self.pc = pc
        cfg = pc.model
        self.register_buffer("traj_scale", torch.tensor(cfg.traj_scale, dtype=torch.float32), persistent=False)
        self.register_buffer("status_scale", torch.tensor(cfg.status_scale, dtype=torch.float32), persistent=False)
        self.net = ego_network(pc)

    def forward(self, ego_status: torch.Tensor, command: torch.Tensor, images: torch.Tensor | None = None):
        out = self.net(_context(ego_status, command, self.status_scale)).reshape(-1, N_POSES, POSE_DIM)
        return out * self.traj_scale, None


class BEVHead(nn.Module):
    """scene tokens (B, 64, d) -> BEV logits (B, C, X, Y): a per-token projection, flattened, one linear map."""

    def __init__(self, n_tokens: int, d: int, width: int):
        super().__init__()
        self.grid = bev_grid()
        self.proj = nn.Linear(d, width)
        self.out = nn.Linear(n_tokens * width, len(BEV_CHANNELS) * self.grid[0] * self.grid[1])

    def forward(self, scene: torch.Tensor) -> torch.Tensor:
        x = torch.nn.functional.gelu(self.proj(scene)).flatten(1)  # (B, 64 * width)
        return self.out(x).reshape(-1, len(BEV_CHANNELS), *self.grid)


class MiniDrivor(nn.Module):
    """DrivoR's shape, small: SceneEncoder (ViT + per-camera scene registers) -> 64 scene tokens; a trajectory
    decoder (one context token from ego status + command, 8 learned pose queries) cross-attends to them; a head
    per pose token gives (x, y, heading), added to a direct path from the ego status + command (`pc.prior`: a small
    MLP trained with the rest, or a trained ego-mlp's network, frozen, with the head's last layer starting at zero
    (or at a small std, `pc.head_init_std`) so that the untrained planner is that ego-mlp; `load_ego_prior`). The
    encoder is trained here (no pretrained weights exist for the synthetic world) with an optional auxiliary BEV
    head, then frozen and reused as DriveVer's encoder."""

    uses_images = True

    def __init__(self, pc: PlannerConfig):
        super().__init__()
        self.pc = pc
        cfg = pc.model
        d = cfg.d_model
        self.register_buffer("traj_scale", torch.tensor(cfg.traj_scale, dtype=torch.float32), persistent=False)
        self.register_buffer("status_scale", torch.tensor(cfg.status_scale, dtype=torch.float32), persistent=False)
        self.encoder = SceneEncoder(cfg)
        self.context = mlp(STATUS_DIM + N_COMMANDS, cfg.embed_hidden, d)
        self.queries = nn.Parameter(torch.zeros(N_POSES, d))
        nn.init.trunc_normal_(self.queries, std=0.02)
        self.decoder = Decoder(d, cfg.n_heads, cfg.ffn_dim, cfg.n_layers, cfg.dropout)
        self.head = mlp(2 * d, cfg.head_hidden, POSE_DIM)
        # a direct ego-status path (as ego-mlp): the image decoder learns the correction on top of it
        if pc.prior == "ego-mlp":
            self.prior = ego_network(pc)
            if pc.head_init_std > 0:
                nn.init.trunc_normal_(self.head[-1].weight, std=pc.head_init_std)
            else:
                nn.init.zeros_(self.head[-1].weight)
            nn.init.zeros_(self.head[-1].bias)
        else:
            self.prior = mlp(STATUS_DIM + N_COMMANDS, cfg.embed_hidden, N_POSES * POSE_DIM)
        self.bev = BEVHead(cfg.n_scene_tokens, d, pc.bev_width) if pc.bev_weight > 0 else None

    def decode(self, scene: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        """scene tokens (B, 64, d) -> trajectories (B, 8, 3)."""
        b = scene.shape[0]
        status = _context(ego_status, command, self.status_scale)  # (B, 8)
        ctx = self.context(status)[:, None]  # (B, 1, d)
        x = torch.cat([ctx, self.queries.expand(b, -1, -1) + ctx], dim=1)[:, None]  # (B, 1, 9, d)
        x = self.decoder(x, scene)[:, 0]  # (B, 9, d)
        out = self.head(torch.cat([x[:, 1:], x[:, :1].expand(-1, N_POSES, -1)], dim=-1))  # (B, 8, 3)
        return (out + self.prior(status).reshape(b, N_POSES, POSE_DIM)) * self.traj_scale

    def forward(self, ego_status: torch.Tensor, command: torch.Tensor, images: torch.Tensor):
        if images is None or images.dim() != 5 or images.shape[1] != N_CAMERAS:
            raise ValueError("mini-drivor needs images (B, 4, 3, H, W)")
        scene = self.encoder(images)  # (B, 64, d)
        bev = self.bev(scene) if self.bev is not None else None
        return self.decode(scene, ego_status, command), bev

    def load_ego_prior(self, ego: EgoMLP) -> None:
        """Copy a trained ego-mlp into the prior and freeze it (pc.prior "ego-mlp"; same sizes and scales)."""
        if self.pc.prior != "ego-mlp":
            raise ValueError(f"this mini-drivor's prior is {self.pc.prior!r}; an ego-mlp prior needs prior='ego-mlp'")
        if not isinstance(ego, EgoMLP):
            raise ValueError(f"the prior must be an ego-mlp planner, got {type(ego).__name__}")
        mine = (self.pc.mlp_hidden, self.pc.mlp_layers, self.pc.model.status_scale, self.pc.model.traj_scale)
        theirs = (ego.pc.mlp_hidden, ego.pc.mlp_layers, ego.pc.model.status_scale, ego.pc.model.traj_scale)
        if mine != theirs:
            raise ValueError(f"ego-mlp prior (mlp_hidden, mlp_layers, status_scale, traj_scale) {theirs} does not "
                             f"match this mini-drivor's {mine}")
        self.prior.load_state_dict(ego.net.state_dict())
        self.prior.requires_grad_(False)


NETS = {"ego-mlp": EgoMLP, "mini-drivor": MiniDrivor}


def build_planner(pc: PlannerConfig) -> nn.Module:
    return NETS[pc.kind](pc)


def imitation_loss(pred: torch.Tensor, target: torch.Tensor, traj_scale: torch.Tensor,
                   kind: str = "l1") -> torch.Tensor:
    """Mean L1 ("l1") or squared error ("l2") over the 24 numbers, each divided by traj_scale (x / 30 m, y / 10 m,
    heading / 1 rad). Headings are compared wrapped to [-pi, pi)."""
    if kind not in IMITATION_LOSSES:
        raise ValueError(f"imitation loss {kind!r} is not one of {IMITATION_LOSSES}")
    diff = pred - target
    diff = torch.cat([diff[..., :2], wrap_heading_tensor(diff[..., 2:])], dim=-1) / traj_scale
    return diff.abs().mean() if kind == "l1" else diff.square().mean()
