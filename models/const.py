"""The model's data contract: re-exported from `runtime.contract` (its one home), plus training-only constants."""
from __future__ import annotations

import math

from runtime.contract import (  # noqa: F401  (re-exported for the training side)
    CAMERA_ORDER, DEFAULT_ALPHA, DEFAULT_THRESHOLD, DIRECTION_DIM, IMAGE_MEAN, IMAGE_STD, N_CAMERAS, N_COMMANDS,
    N_POSES, POSE_DIM, REFINE_TARGETS, STATUS_DIM)

DRIVOR_CAMERA_ORDER = ("CAM_F0", "CAM_B0", "CAM_L0", "CAM_R0")  # the order of DrivoR's scene_embeds rows
DEFAULT_LOSS_LAMBDA = 0.5  # L = lambda L_dir + (1 - lambda) L_conf


def wrap_heading_tensor(angle):
    """`runtime.contract.wrap_heading` for torch tensors (differentiable, stays on its device): to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
