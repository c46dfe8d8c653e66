"""DriveVer's torch model: encoder, trajectory encoder, confidence and refinement branches, losses, checkpoints.

The names below are imported on first use, so `drivever --help` and the argument parsers do not load torch."""
import importlib

_EXPORTS = {
    "Checkpoint": "models.checkpoint", "load_checkpoint": "models.checkpoint", "save_checkpoint": "models.checkpoint",
    "ModelConfig": "models.config", "paper": "models.config", "tiny": "models.config",
    "LossTerms": "models.losses", "verifier_loss": "models.losses",
    "EncoderWeights": "models.pretrained", "load_dinov2": "models.pretrained",
    "load_drivor_encoder": "models.pretrained", "load_encoder_weights": "models.pretrained",
    "RefineOptions": "models.refine", "refine": "models.refine",
    "DriveVer": "models.verifier", "VerifierOutput": "models.verifier", "parameter_breakdown": "models.verifier",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'models' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
