"""VerifiedAgent with our NAVSIM mirror dataclasses (scenes.dataclasses) and with NAVSIM-style attribute cameras."""
from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from runtime import VerifiedAgent, Verifier
from scenes.dataclasses import AgentInput, Camera, Cameras, EgoStatus, Trajectory, TrajectorySampling


class StraightAgent:
    """A planner with NAVSIM's interface: drives straight at the current speed."""

    name = "straight"

    def __init__(self):
        self.calls = 0

    def get_sensor_config(self):
        return "all cameras"

    def compute_trajectory(self, agent_input):
        self.calls += 1
        v = float(agent_input.ego_statuses[-1].ego_velocity[0])
        t = 0.5 * np.arange(1, 9)
        return Trajectory(np.stack([v * t, 0 * t, 0 * t], axis=1), TrajectorySampling())


def agent_input(images, paths=None) -> AgentInput:
    cams = Cameras({c: Camera(image=None if paths else images[c], camera_path=paths[c] if paths else None)
                    for c in images})
    ego = EgoStatus(np.zeros(3), np.array([7.0, 0.2]), np.array([0.5, 0.0]), np.array([0, 0, 1, 0]))
    return AgentInput(ego_statuses=(ego,) * 4, cameras=(Cameras({}),) * 3 + (cams,))


@pytest.fixture(scope="module")
def v(tiny_dir):
    return Verifier(tiny_dir, threads=2, threshold=0.0)


def test_wraps_a_mirror_agent(v, images):
    base = StraightAgent()
    agent = VerifiedAgent(base, v)
    ai = agent_input(images)
    out = agent.compute_trajectory(ai)
    assert isinstance(out, Trajectory) and out.sampling == TrajectorySampling() and out.poses.shape == (8, 3)
    plan = base.compute_trajectory(ai).poses
    want = v.refine(images, np.array([7.0, 0.2, 0.5, 0.0]), 2, plan)
    np.testing.assert_array_equal(out.poses, want.trajectory)
    assert bool(want.refined) and not np.array_equal(out.poses, plan)
    assert agent.last_result.status == want.status
    assert agent.name == "straight" and agent.get_sensor_config() == "all cameras"  # the rest is the agent's


def test_reads_camera_paths_from_a_sensor_root(v, images, tmp_path):
    paths = {}
    for c, img in images.items():
        paths[c] = f"log/{c}/frame.jpg"
        (tmp_path / "log" / c).mkdir(parents=True)
        cv2.imwrite(str(tmp_path / paths[c]), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    ai = agent_input(images, paths)
    with pytest.raises(ValueError, match="camera CAM_F0 of the agent input has no image.*sensor_root"):
        VerifiedAgent(StraightAgent(), v).compute_trajectory(ai)
    out = VerifiedAgent(StraightAgent(), v, sensor_root=tmp_path).compute_trajectory(ai)
    want = v.refine({c: tmp_path / p for c, p in paths.items()}, np.array([7.0, 0.2, 0.5, 0.0]), 2,
                    StraightAgent().compute_trajectory(ai).poses)
    np.testing.assert_array_equal(out.poses, want.trajectory)


def test_navsim_style_attribute_cameras(v, images):
    """Real NAVSIM: Cameras has cam_f0, ... attributes; Trajectory(poses, trajectory_sampling)."""

    class NavsimTrajectory:  # not a dataclass: rebuilt through its constructor
        def __init__(self, poses, trajectory_sampling=None):
            self.poses, self.trajectory_sampling = np.asarray(poses), trajectory_sampling

    class Agent:
        def compute_trajectory(self, agent_input):
            return NavsimTrajectory(np.tile([[1.0, 0.0, 0.0]], (8, 1)).cumsum(0), "8x0.5s")

    cams = SimpleNamespace(**{c.lower(): SimpleNamespace(image=images[c]) for c in images},
                           cam_l1=SimpleNamespace(image=None))
    ego = SimpleNamespace(ego_velocity=[3.0, 0.0], ego_acceleration=[0.0, 0.0], driving_command=[0, 1, 0, 0])
    ai = SimpleNamespace(ego_statuses=[ego], cameras=[cams])
    out = VerifiedAgent(Agent(), v).compute_trajectory(ai)
    assert isinstance(out, NavsimTrajectory) and out.trajectory_sampling == "8x0.5s"
    want = v.refine(images, np.array([3.0, 0, 0, 0]), 1, np.tile([[1.0, 0.0, 0.0]], (8, 1)).cumsum(0))
    np.testing.assert_allclose(out.poses, want.trajectory)


def test_rejects_what_it_cannot_use(v, images):
    with pytest.raises(ValueError, match="no compute_trajectory"):
        VerifiedAgent(object(), v)
    with pytest.raises(ValueError, match="runtime.Verifier"):
        VerifiedAgent(StraightAgent(), "not a verifier")
    no_back = agent_input({c: im for c, im in images.items()})
    no_back = AgentInput(no_back.ego_statuses, no_back.cameras[:-1] + (Cameras(
        {c: Camera(image=images[c]) for c in ("CAM_F0", "CAM_L0", "CAM_R0")}),))
    with pytest.raises(ValueError, match="camera CAM_B0 of the agent input has no image"):
        VerifiedAgent(StraightAgent(), v).compute_trajectory(no_back)
    fixed = SimpleNamespace(compute_trajectory=lambda ai: Trajectory(np.zeros((8, 3))))
    with pytest.raises(ValueError, match="ego_statuses"):
        VerifiedAgent(fixed, v).compute_trajectory(SimpleNamespace(ego_statuses=[], cameras=no_back.cameras))
    with pytest.raises(ValueError, match="no cameras list"):
        VerifiedAgent(fixed, v).compute_trajectory(SimpleNamespace(ego_statuses=no_back.ego_statuses, cameras=[]))
    bad = SimpleNamespace(compute_trajectory=lambda ai: np.zeros((8, 3)))
    with pytest.raises(ValueError, match="without `poses`"):
        VerifiedAgent(bad, v).compute_trajectory(no_back)
