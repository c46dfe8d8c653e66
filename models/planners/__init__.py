"""Base planners for DriveVer to verify: constant-velocity, ego-mlp and mini-drivor (DrivoR-style, cameras)."""
from models.planners.checkpoint import (encoder_checksum, is_builtin, load_encoder, load_planner, save_encoder,
                                        save_planner)
from models.planners.config import PLANNER_KINDS, TRAINABLE_KINDS, PlannerConfig, planner_config
from models.planners.data import PlannerData, load_planner_data, normalise, preprocessing, split_by_log
from models.planners.nets import EgoMLP, MiniDrivor, build_planner, constant_velocity, imitation_loss
from models.planners.plan import plan_split
from models.planners.train import PlannerTrainOptions, evaluate_planner, train_planner

__all__ = [
    "EgoMLP", "MiniDrivor", "PLANNER_KINDS", "PlannerConfig", "PlannerData", "PlannerTrainOptions",
    "TRAINABLE_KINDS", "build_planner", "constant_velocity", "encoder_checksum", "evaluate_planner",
    "imitation_loss", "is_builtin", "load_encoder", "load_planner", "load_planner_data", "normalise",
    "plan_split", "planner_config", "preprocessing", "save_encoder", "save_planner", "split_by_log",
    "train_planner",
]
