"""Trajectory encoder: one candidate + ego status + command -> 1 + 8 tokens (shared by both branches)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from models.config import ModelConfig
from models.const import DIRECTION_DIM, N_COMMANDS, N_POSES, POSE_DIM, STATUS_DIM


def mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    """Linear -> GELU -> Linear."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.GELU(), nn.Linear(hidden, n_out))


def command_one_hot(command: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(B,) int in 0..3 or (B, 4) one-hot -> (B, 4) of dtype."""
    if command.dim() == 1:
        if command.dtype.is_floating_point:
            raise ValueError(f"a (B,) command must be integer 0..{N_COMMANDS - 1}, got dtype {command.dtype}")
        return F.one_hot(command.long(), N_COMMANDS).to(dtype)
    if command.dim() != 2 or command.shape[1] != N_COMMANDS:
        raise ValueError(f"command must be (B,) int or (B, {N_COMMANDS}) one-hot, got shape {tuple(command.shape)}")
    return command.to(dtype)


class TrajectoryEncoder(nn.Module):
    """candidates (B, K, 8, 3), ego_status (B, 4), command (B, 4) one-hot -> tokens (B, K, 1 + 8, d).

    Token 0 is the candidate's context token (ego status + command); tokens 1..8 are its poses. Every token also
    gets an embedding of the whole trajectory (its 24 numbers) and a learned per-position embedding.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        d, h = cfg.d_model, cfg.embed_hidden
        self.register_buffer("traj_scale", torch.tensor(cfg.traj_scale, dtype=torch.float32), persistent=False)
        self.register_buffer("status_scale", torch.tensor(cfg.status_scale, dtype=torch.float32), persistent=False)
        self.pose = mlp(POSE_DIM, h, d)  # one pose -> its token
        self.shape = mlp(DIRECTION_DIM, h, d)  # the whole trajectory -> added to every token
        self.context = mlp(STATUS_DIM + N_COMMANDS, h, d)  # ego status + command -> context token
        self.position = nn.Parameter(torch.zeros(1 + N_POSES, d))
        nn.init.trunc_normal_(self.position, std=0.02)

    def forward(self, candidates: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        b, k = candidates.shape[:2]
        t = candidates / self.traj_scale  # (B, K, 8, 3), normalised
        poses = self.pose(t)  # (B, K, 8, d)
        ctx = self.context(torch.cat([ego_status / self.status_scale, command], dim=-1))  # (B, d)
        ctx = ctx[:, None, None, :].expand(b, k, 1, ctx.shape[-1])  # (B, K, 1, d)
        whole = self.shape(t.reshape(b, k, DIRECTION_DIM))[:, :, None, :]  # (B, K, 1, d)
        return torch.cat([ctx, poses], dim=2) + whole + self.position  # (B, K, 9, d)
