"""The model's data contract as plain constants (no torch), shared by the model, the export and the runtime."""
from __future__ import annotations

N_POSES = 8  # poses per trajectory, at 0.5 s .. 4.0 s
POSE_DIM = 3  # (x [m], y [m], heading [rad]) of the rear axle in the current rear-axle frame
DIRECTION_DIM = N_POSES * POSE_DIM  # u is the flattened 24-vector, unit L2 norm
STATUS_DIM = 4  # (vx, vy [m/s], ax, ay [m/s^2]) in the ego body frame
N_COMMANDS = 4  # 0..3 = left, straight, right, unknown (NAVSIM one-hot order)
N_CAMERAS = 4

CAMERA_ORDER = ("CAM_F0", "CAM_L0", "CAM_R0", "CAM_B0")  # DriveVer's order (scenes.dataclasses.RENDERED_CAMERAS)
DRIVOR_CAMERA_ORDER = ("CAM_F0", "CAM_B0", "CAM_L0", "CAM_R0")  # the order of DrivoR's scene_embeds rows

IMAGE_MEAN = (0.485, 0.456, 0.406)  # ImageNet, applied after /255
IMAGE_STD = (0.229, 0.224, 0.225)

DEFAULT_THRESHOLD = 0.75  # p_th: refine when p > p_th
DEFAULT_ALPHA = 0.5  # tau_refined = tau + alpha * u
DEFAULT_LOSS_LAMBDA = 0.5  # L = lambda L_dir + (1 - lambda) L_conf

REFINE_TARGETS = ("direction", "residual")  # what the refinement branch predicts (ablation switch)
