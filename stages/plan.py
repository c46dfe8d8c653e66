"""`drivever plan`: one planner's plans on every (filtered) scene of a split -> PLANS.npz, the file `drivever score
--trajectories` and `drivever evaluate` read (the planners: models/planners/plan.py); with --modes a multi-mode
planner's (mini-diffusion's) every mode with its classification score, the plans file's per-scene candidates."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from models.planners.config import REFERENCE_AGENTS
from parallel.threads import check_threads
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from stages.argtypes import positive_int
from stages.flags import flag, given_flags
from stages.stage import Stage
from stages.torch_flags import DEVICES, threads_flag

DIFFUSION_ONLY = ("modes", "seed")  # the options of a mini-diffusion checkpoint alone


@dataclass(frozen=True)
class PlanOptions:
    """Run a base planner on every scene of a split -> PLANS.npz."""

    planner: str = flag(help="a planner checkpoint (train-planner's P.pt), the built-in constant-velocity, or a "
                             f"reference agent of the metric cache ({', '.join(REFERENCE_AGENTS)}: the logged human "
                             "future, the privileged PDM-Closed)")
    data: Path = flag(help="data root")
    split: str = flag(help="split to plan, e.g. navtest")
    out: Path = flag(help="PLANS.npz: tokens (S,), trajectories (S, 1, 8, 3)")
    modes: bool = flag(False, "mini-diffusion: every mode instead of the top one, ranked by its classification "
                              "score (trajectories (S, K, 8, 3), candidate 0 = the top mode; `scores` (S, K), and "
                              "`names` (S, K) the anchor each mode came from)")
    seed: int = flag(0, "mini-diffusion: seed of the diffusion noise (each scene's own generator: the same seed "
                        "gives the same plans)")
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

    from models.planners import plan_candidates
    from models.planners.diffusion_checkpoint import is_diffusion_checkpoint
    from parallel.threads import fixed_threads
    from scenes.plans import write_plans
    from scenes.scene_filters import resolve_scene_filter

    o = options
    torch.set_num_threads(fixed_threads(o.threads))
    scenes = resolve_scene_filter(o.data, o.split, o.scene_filter)
    if not o.quiet:
        print(scenes.describe())
    if not is_diffusion_checkpoint(o.planner) and given_flags(o, DIFFUSION_ONLY):
        raise ValueError(f"{', '.join(given_flags(o, DIFFUSION_ONLY))} apply to a mini-diffusion checkpoint; "
                         f"{o.planner} plans one trajectory per scene without noise")
    p = plan_candidates(o.planner, o.data, o.split, batch_size=o.batch_size, frame_interval=o.frame_interval,
                        device=o.device, scene_tokens=scenes.tokens, blank_cameras=o.blank_cameras, seed=o.seed,
                        modes=o.modes, progress=not o.quiet)
    return write_plans(o.out, p.tokens, p.trajectories, p.names, p.scores)


def main(options: PlanOptions) -> int:
    from scenes.plans import read_plans

    t0 = time.time()
    out = run(options)
    blank = " with blank cameras" if options.blank_cameras else ""
    plans = read_plans(out)
    modes = f" ({plans.trajectories.shape[1]} modes each)" if options.modes else ""
    print(f"wrote {out}: {len(plans.tokens)} scenes{modes} of {options.split} planned by {options.planner}{blank} "
          f"in {time.time() - t0:.1f} s")
    return 0


STAGE = Stage("plan", PlanOptions, run, main)
