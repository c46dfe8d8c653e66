"""Wrap any NAVSIM-style agent so that its trajectory goes through the verifier (duck-typed, no navsim import).

Works with NAVSIM's own classes and with look-alikes: the agent needs `compute_trajectory(agent_input)` returning
an object with `poses` (8, 3); the agent input needs `ego_statuses` (list, last = current, each with
`ego_velocity`, `ego_acceleration`, `driving_command`) and `cameras` (list, last = current) whose entries give a
camera either as an attribute (`cam_f0`, NAVSIM) or by item (`cameras["CAM_F0"]`), each with `image` (RGB uint8)
or `camera_path` (read from `sensor_root`).
"""
from __future__ import annotations

import dataclasses
import os
import threading
from pathlib import Path

import numpy as np

from runtime.verifier import RefineResult, Verifier


def agent_input_images(agent_input, camera_order, sensor_root: str | os.PathLike | None = None) -> dict:
    """{camera: RGB array or path} of the current frame of a NAVSIM AgentInput."""
    try:
        cams = agent_input.cameras[-1]
    except (AttributeError, IndexError, TypeError):
        raise ValueError("agent_input has no cameras list (agent_input.cameras[-1]); "
                         "request the cameras in the agent's sensor config") from None
    out = {}
    for name in camera_order:
        cam = getattr(cams, name.lower(), None)
        if cam is None and hasattr(cams, "__getitem__"):
            try:
                cam = cams[name]
            except (KeyError, ValueError, TypeError):
                cam = None
        if cam is None:
            raise ValueError(f"agent_input's current cameras have no {name}")
        image = getattr(cam, "image", None)
        if image is not None:
            out[name] = image
        elif getattr(cam, "camera_path", None) is not None and sensor_root is not None:
            out[name] = Path(sensor_root) / cam.camera_path
        else:
            raise ValueError(f"camera {name} of the agent input has no image"
                             + ("" if sensor_root is not None else " (and no sensor_root to read camera_path from)")
                             + "; request it in the agent's sensor config")
    return out


def agent_input_status(agent_input) -> tuple[np.ndarray, np.ndarray]:
    """((vx, vy, ax, ay), one-hot command) of the current ego status of a NAVSIM AgentInput."""
    try:
        ego = agent_input.ego_statuses[-1]
        status = np.concatenate([np.asarray(ego.ego_velocity, dtype=np.float64).reshape(-1),
                                 np.asarray(ego.ego_acceleration, dtype=np.float64).reshape(-1)])
        command = np.asarray(ego.driving_command)
    except (AttributeError, IndexError, TypeError) as e:
        raise ValueError(f"agent_input.ego_statuses[-1] lacks ego_velocity / ego_acceleration / "
                         f"driving_command ({e})") from None
    return status, command


class VerifiedAgent:
    """`VerifiedAgent(agent, verifier).compute_trajectory(agent_input)`: the agent's plan, verified.

    Every other attribute (name, get_sensor_config, initialize, ...) is the wrapped agent's. `last_result`
    holds the RefineResult of the latest call of the calling thread.
    """

    def __init__(self, agent, verifier: Verifier, sensor_root: str | os.PathLike | None = None):
        if not callable(getattr(agent, "compute_trajectory", None)):
            raise ValueError(f"agent {type(agent).__name__} has no compute_trajectory(agent_input) method")
        if not isinstance(verifier, Verifier):
            raise ValueError(f"verifier must be a runtime.Verifier, got {type(verifier).__name__}")
        self.agent = agent
        self.verifier = verifier
        self.sensor_root = sensor_root
        self._local = threading.local()

    def __getattr__(self, name):
        if name in ("agent", "verifier", "sensor_root", "_local"):  # not set yet (e.g. during unpickling)
            raise AttributeError(name)
        return getattr(self.agent, name)

    @property
    def last_result(self) -> RefineResult | None:
        return getattr(self._local, "result", None)

    def compute_trajectory(self, agent_input):
        """Run the agent, verify its trajectory, return a trajectory of the agent's own type."""
        trajectory = self.agent.compute_trajectory(agent_input)
        poses = getattr(trajectory, "poses", None)
        if poses is None:
            raise ValueError(f"{type(self.agent).__name__}.compute_trajectory returned "
                             f"{type(trajectory).__name__} without `poses`")
        status, command = agent_input_status(agent_input)
        images = agent_input_images(agent_input, self.verifier.camera_order, self.sensor_root)
        result = self.verifier.refine(images, status, command, np.asarray(poses))
        self._local.result = result
        new_poses = result.trajectory.astype(np.asarray(poses).dtype, copy=False)
        if dataclasses.is_dataclass(trajectory):
            return dataclasses.replace(trajectory, poses=new_poses)
        sampling = getattr(trajectory, "trajectory_sampling", getattr(trajectory, "sampling", None))
        return type(trajectory)(new_poses, sampling) if sampling is not None else type(trajectory)(new_poses)
