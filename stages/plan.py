"""`drivever plan`: one planner's plans on every (filtered) scene of a split -> PLANS.npz, the file `drivever score
--trajectories` and `drivever evaluate` read (the planners: models/planners/plan.py)."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from models.planners.config import REFERENCE_AGENTS
from parallel.threads import check_threads
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from stages.argtypes import positive_int
from stages.flags import flag
from stages.stage import Stage
from stages.torch_flags import DEVICES, threads_flag


@dataclass(frozen=True)
class PlanOptions:
    """Run a base planner on every scene of a split -> PLANS.npz."""

    planner: str = flag(help="a planner checkpoint (train-planner's P.pt), the built-in constant-velocity, or a "
                             f"reference agent of the metric cache ({', '.join(REFERENCE_AGENTS)}: the logged human "
                             "future, the privileged PDM-Closed)")
    data: Path = flag(help="data root")
    split: str = flag(help="split to plan, e.g. navtest")
    out: Path = flag(help="PLANS.npz: tokens (S,), trajectories (S, 1, 8, 3)")
    batch_size: int = flag(16, "scenes per forward pass", parse=positive_int)
    frame_interval: int = flag(1, "a scene every K frames", parse=positive_int)
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP)
    blank_cameras: bool = flag(False, "feed the camera planner mean-grey images instead of its cameras (the same ego "
                                      "status and command): does it see?")
    device: str = flag("cpu", "torch device", choices=DEVICES)
    threads: int = threads_flag(training=False)
    quiet: bool = flag(False, "no progress bar", result=False)

    def __post_init__(self) -> None:
        if self.device not in DEVICES:
            raise ValueError(f"device {self.device!r} is not one of {DEVICES}")
        check_threads(self.threads)


def run(options: PlanOptions) -> Path:
    """Plan the split's (filtered) scenes; write and return PLANS.npz."""
    import torch

    from models.planners import plan_split
    from parallel.threads import fixed_threads
    from scenes.plans import write_plans
    from scenes.scene_filters import resolve_scene_filter

    o = options
    torch.set_num_threads(fixed_threads(o.threads))
    scenes = resolve_scene_filter(o.data, o.split, o.scene_filter)
    if not o.quiet:
        print(scenes.describe())
    tokens, traj = plan_split(o.planner, o.data, o.split, batch_size=o.batch_size, frame_interval=o.frame_interval,
                              device=o.device, scene_tokens=scenes.tokens, blank_cameras=o.blank_cameras,
                              progress=not o.quiet)
    return write_plans(o.out, tokens, traj)


def main(options: PlanOptions) -> int:
    from scenes.plans import read_plans

    t0 = time.time()
    out = run(options)
    blank = " with blank cameras" if options.blank_cameras else ""
    print(f"wrote {out}: {len(read_plans(out).tokens)} scenes of {options.split} planned by {options.planner}{blank} "
          f"in {time.time() - t0:.1f} s")
    return 0


STAGE = Stage("plan", PlanOptions, run, main)
