"""Base planners for DriveVer to verify: constant-velocity, ego-mlp, mini-drivor (DrivoR-style, cameras) and
mini-diffusion (DiffusionDrive-style, on mini-drivor's frozen encoder; its modules are models/planners/diffusion_*).

The names below are imported on first use, so the torch-free modules here (config) load without torch."""
import importlib

_EXPORTS = {
    "PlannerTrainOptions": "models.options",
    "encoder_checksum": "models.planners.checkpoint", "is_builtin": "models.planners.checkpoint",
    "load_encoder": "models.planners.checkpoint", "load_planner": "models.planners.checkpoint",
    "save_encoder": "models.planners.checkpoint", "save_planner": "models.planners.checkpoint",
    "PLANNER_KINDS": "models.planners.config", "REFERENCE_AGENTS": "models.planners.config",
    "TRAINABLE_KINDS": "models.planners.config",
    "PlannerConfig": "models.planners.config", "planner_config": "models.planners.config",
    "PlannerData": "models.planners.data", "load_planner_data": "models.planners.data",
    "normalise": "models.planners.data", "preprocessing": "models.planners.data", "split_by_log": "models.planners.data",
    "EgoMLP": "models.planners.nets", "MiniDrivor": "models.planners.nets", "build_planner": "models.planners.nets",
    "constant_velocity": "models.planners.nets", "imitation_loss": "models.planners.nets",
    "SplitPlans": "models.planners.plan", "plan_candidates": "models.planners.plan", "plan_split": "models.planners.plan",
    "evaluate_planner": "models.planners.train", "fit_planner": "models.planners.train",
    "train_planner": "models.planners.train",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'models.planners' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
