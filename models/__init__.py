"""DriveVer's torch model: encoder, trajectory encoder, confidence and refinement branches, losses, checkpoints."""
from models.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from models.config import ModelConfig, paper, tiny
from models.losses import LossTerms, verifier_loss
from models.pretrained import load_dinov2, load_drivor_encoder
from models.refine import RefineOptions, refine
from models.verifier import DriveVer, VerifierOutput, parameter_breakdown

__all__ = [
    "Checkpoint", "DriveVer", "LossTerms", "ModelConfig", "RefineOptions", "VerifierOutput", "load_checkpoint",
    "load_dinov2", "load_drivor_encoder", "paper", "parameter_breakdown", "refine", "save_checkpoint", "tiny",
    "verifier_loss",
]
