"""The contract between the model, its export and the runtime, as plain constants (no torch, no onnxruntime).

Everything that must agree on both sides of the ONNX boundary lives here once: the tensor names of the three
graphs, the trajectory/status/command layout, the camera order, the image normalisation, the gate defaults, the
refinement targets, the heading convention and the latency stages a refine call times. Sizes that depend on the
model (image size, scene-token count and width) are not constants: they come from the model config (training side)
or the manifest (runtime side).
"""
from __future__ import annotations

import numpy as np

# trajectory, ego status and command layout (NAVSIM)
N_POSES = 8  # poses per trajectory, at 0.5 s .. 4.0 s
POSE_DIM = 3  # (x [m], y [m], heading [rad]) of the rear axle in the current rear-axle frame
DIRECTION_DIM = N_POSES * POSE_DIM  # u is the flattened 24-vector, unit L2 norm
STATUS_DIM = 4  # (vx, vy [m/s], ax, ay [m/s^2]) in the ego body frame
N_COMMANDS = 4  # 0..3 = left, straight, right, unknown (NAVSIM one-hot order)

# cameras and image normalisation
CAMERA_ORDER = ("CAM_F0", "CAM_L0", "CAM_R0", "CAM_B0")  # DriveVer's order: rows of the encoder's image input
N_CAMERAS = len(CAMERA_ORDER)
IMAGE_MEAN = (0.485, 0.456, 0.406)  # ImageNet, applied after /255
IMAGE_STD = (0.229, 0.224, 0.225)
BLANK_RGB = tuple(int(round(255 * m)) for m in IMAGE_MEAN)  # (124, 116, 104): a blank camera, ~0 after normalising

# gate
DEFAULT_THRESHOLD = 0.75  # p_th: refine when p > p_th
DEFAULT_ALPHA = 0.5  # tau_refined = tau + alpha * u
REFINE_TARGETS = ("direction", "residual")  # "direction": tau + alpha * u; "residual": tau + r (no alpha)

# graphs and their tensors
GRAPH_NAMES = ("encoder", "confidence", "refinement")
HEAD_GRAPHS = ("confidence", "refinement")
IMAGES = "images"  # encoder input (B, N_CAMERAS, 3, H, W) float32, normalised
SCENE_TOKENS = "scene_tokens"  # encoder output (B, S, D); head input (1, S, D)
TRAJECTORY = "trajectory"  # head input (N, N_POSES, POSE_DIM)
EGO_STATUS = "ego_status"  # head input (1, STATUS_DIM)
COMMAND = "command"  # head input (1, N_COMMANDS) one-hot
CONFIDENCE = "confidence"  # confidence output (N,) in [0, 1]
DIRECTION = "direction"  # refinement output (N, N_POSES, POSE_DIM)
HEAD_INPUTS = (SCENE_TOKENS, TRAJECTORY, EGO_STATUS, COMMAND)  # in graph input order

# the Verifier's latency stages: the keys of `RefineResult.timings` [ms], in the order they run
STAGES = ("preprocess", "encoder", "confidence", "refinement", "total")

# optional shared scene K/V (manifest key "scene_kv"; absent in older onnx_dirs, whose heads take SCENE_TOKENS):
# a fourth graph projects the scene tokens into every decoder layer's cross-attention keys and values of both
# heads once per scene, and both heads take that one tensor in place of SCENE_TOKENS.
SCENE_KV_GRAPH = "scene_kv"  # graph: SCENE_TOKENS (1, S, D) -> SCENE_KV
SCENE_KV = "scene_kv"  # (len(HEAD_GRAPHS), n_layers, 2 = key/value, n_heads, S, D / n_heads) float32


def wrap_heading(angle):
    """Wrap angles to [-pi, pi) (nuPlan's `principal_value`, the convention of trajectories and the golden data)."""
    return np.remainder(np.asarray(angle) + np.pi, 2.0 * np.pi) - np.pi
