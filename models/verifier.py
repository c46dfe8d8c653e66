"""DriveVer: frozen scene encoder + shared trajectory encoder + confidence and refinement branches."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from models.branches import ConfidenceBranch, RefinementBranch, unit_direction
from models.config import ModelConfig
from models.const import N_POSES, POSE_DIM, STATUS_DIM
from models.encoder import SceneEncoder
from models.trajectory_encoder import TrajectoryEncoder, command_one_hot


@dataclass
class VerifierOutput:
    """Training-time outputs for B scenes x K candidates."""

    logit: torch.Tensor  # (B, K) confidence logit
    p: torch.Tensor  # (B, K) = sigmoid(logit), confidence that the candidate needs correcting
    u: torch.Tensor  # (B, K, 8, 3): unit direction ("direction") or residual [m, m, rad] ("residual")


class DriveVer(nn.Module):
    """The verifier; `encoder` is frozen (scene tokens are cached), the rest trains."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = SceneEncoder(cfg)
        self.encoder.requires_grad_(False)
        self.trajectory_encoder = TrajectoryEncoder(cfg)
        self.confidence_branch = ConfidenceBranch(cfg)
        self.refinement_branch = RefinementBranch(cfg)

    def forward(self, scene_tokens: torch.Tensor, candidates: torch.Tensor, ego_status: torch.Tensor,
                command: torch.Tensor) -> VerifierOutput:
        """scene_tokens (B, S, d), candidates (B, K, 8, 3), ego_status (B, 4), command (B,) int or (B, 4)."""
        self._check(scene_tokens, candidates, ego_status)
        tokens = self.trajectory_encoder(candidates, ego_status, command_one_hot(command, ego_status.dtype))  # (B, K, 9, d)
        logit = self.confidence_branch(tokens, scene_tokens)  # (B, K)
        u = self._refinement_output(self.refinement_branch(tokens, scene_tokens))  # (B, K, 8, 3)
        return VerifierOutput(logit=logit, p=torch.sigmoid(logit), u=u)

    def confidence_head(self, scene_tokens: torch.Tensor, trajectory: torch.Tensor, ego_status: torch.Tensor,
                        command: torch.Tensor) -> torch.Tensor:
        """ONNX form: scene_tokens (1, S, d), trajectory (N, 8, 3), ego_status (1, 4), command (1, 4) -> p (N,)."""
        tokens = self.trajectory_encoder(trajectory[None], ego_status, command)  # (1, N, 9, d)
        return torch.sigmoid(self.confidence_branch(tokens, scene_tokens))[0]  # (N,)

    def refinement_head(self, scene_tokens: torch.Tensor, trajectory: torch.Tensor, ego_status: torch.Tensor,
                        command: torch.Tensor) -> torch.Tensor:
        """ONNX form, same inputs as confidence_head -> (N, 8, 3), unit norm per candidate ("direction")."""
        tokens = self.trajectory_encoder(trajectory[None], ego_status, command)  # (1, N, 9, d)
        return self._refinement_output(self.refinement_branch(tokens, scene_tokens))[0]  # (N, 8, 3)

    def _refinement_output(self, raw: torch.Tensor) -> torch.Tensor:
        if self.cfg.refine_target == "direction":
            return unit_direction(raw)
        return raw * self.trajectory_encoder.traj_scale  # residual, back to metres / radians

    def _check(self, scene_tokens: torch.Tensor, candidates: torch.Tensor, ego_status: torch.Tensor) -> None:
        b = scene_tokens.shape[0]
        if scene_tokens.shape[1:] != (self.cfg.n_scene_tokens, self.cfg.d_model):
            raise ValueError(f"scene_tokens must be (B, {self.cfg.n_scene_tokens}, {self.cfg.d_model}), "
                             f"got {tuple(scene_tokens.shape)}")
        if candidates.dim() != 4 or candidates.shape[0] != b or candidates.shape[2:] != (N_POSES, POSE_DIM):
            raise ValueError(f"candidates must be ({b}, K, {N_POSES}, {POSE_DIM}), got {tuple(candidates.shape)}")
        if ego_status.shape != (b, STATUS_DIM):
            raise ValueError(f"ego_status must be ({b}, {STATUS_DIM}), got {tuple(ego_status.shape)}")


class EncoderGraph(nn.Module):
    """encoder.onnx: images (B, 4, 3, H, W) -> scene_tokens (B, 64, d)."""

    def __init__(self, model: DriveVer):
        super().__init__()
        self.encoder = model.encoder

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(images)


class ConfidenceGraph(nn.Module):
    """confidence.onnx: (scene_tokens, trajectory, ego_status, command) -> confidence (N,)."""

    def __init__(self, model: DriveVer):
        super().__init__()
        self.model = model

    def forward(self, scene_tokens, trajectory, ego_status, command):
        return self.model.confidence_head(scene_tokens, trajectory, ego_status, command)


class RefinementGraph(nn.Module):
    """refinement.onnx: (scene_tokens, trajectory, ego_status, command) -> direction (N, 8, 3)."""

    def __init__(self, model: DriveVer):
        super().__init__()
        self.model = model

    def forward(self, scene_tokens, trajectory, ego_status, command):
        return self.model.refinement_head(scene_tokens, trajectory, ego_status, command)


def parameter_breakdown(model: DriveVer) -> dict[str, int]:
    """Parameter counts per part (works on a model built on the meta device)."""
    def count(module: nn.Module, keep=lambda name: True) -> int:
        return sum(p.numel() for n, p in module.named_parameters() if keep(n))

    enc = model.encoder
    parts = {
        "encoder.vit (DINOv2, frozen)": count(enc.vit, lambda n: ".lora_" not in n),
        "  of which pos_embed": enc.vit.pos_embed.numel(),
        "encoder.lora (q, v)": count(enc.vit, lambda n: ".lora_" in n),
        "encoder.scene_embeds": enc.scene_embeds.numel(),
        "encoder.neck": count(enc.neck),
        "trajectory_encoder": count(model.trajectory_encoder),
        "confidence.decoder": count(model.confidence_branch.decoder),
        "confidence.head": count(model.confidence_branch.head),
        "refinement.decoder": count(model.refinement_branch.decoder),
        "refinement.head": count(model.refinement_branch.head),
    }
    parts["encoder total"] = count(enc)
    parts["heads total (trainable in DriveVer)"] = count(model) - parts["encoder total"]
    parts["total"] = count(model)
    return parts


def liven_random_weights(model: DriveVer, std: float = 0.05) -> DriveVer:
    """Random weights whose scene tokens depend on the images, for benchmarks and parity tests of untrained models.

    At their init values (LayerScale 1e-5, zero LoRA-B, tiny scene registers) the encoder is almost constant,
    so INT8 and export checks on it would prove little: LayerScale goes to 1, LoRA-B and registers to N(0, std).
    """
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith(("ls1.gamma", "ls2.gamma")):
                p.fill_(1.0)
            elif name.endswith("scene_embeds") or ".lora_b_" in name:
                p.normal_(0.0, std)
    return model

