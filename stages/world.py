"""`drivever world`: a synthetic split in the NAVSIM format, its metric caches finished with the scorer's
PDM-Closed reference, and its challenging scene filter (both need the scorer, so the world layer cannot)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from parallel import Parallel
from scenes.world.generate import DEFAULT_IMAGE_SIZE
from stages.argtypes import image_size_wh, positive_int
from stages.flags import flag
from stages.parallel_flags import parallel_flags
from stages.stage import Stage


def _wxh(size: tuple[int, int]) -> str:
    return f"{size[0]}x{size[1]}"


@dataclass(frozen=True)
class WorldOptions:
    """Write a synthetic split in the NAVSIM format: logs, camera JPEGs, metric caches and its scene filter."""

    out: Path = flag(help="data root; gets navsim_logs/, sensor_blobs/, metric_cache/, maps/, scene_filters/")
    split: str = flag(help="split name, e.g. navtrain or navtest")
    logs: int = flag(help="number of logs (episodes) to simulate", parse=positive_int)
    seed: int = flag(0, "random seed; the same seed writes the same bytes")
    image_size: tuple[int, int] = flag(DEFAULT_IMAGE_SIZE, "camera image WxH", parse=image_size_wh, show=_wxh)
    tiny: bool = flag(False, "15-16 frames per log instead of a full episode (tests, the small benchmark)")
    scene_filter: bool = flag(True, "write the split's challenging scene filter "
                                    "(DATA/scene_filters/SPLIT/challenging.json)")
    parallel: Parallel = parallel_flags()
    quiet: bool = flag(False, "no progress bar", result=False)


def run(options: WorldOptions) -> dict:
    """Generate the split (resumable per log), write its summary and its challenging filter; returns the summary."""
    from scenes.atomic import write_json
    from scenes.world.generate import WorldConfig, generate_split
    from scoring.challenging_rule import ChallengingRule
    from scoring.pdm_closed import add_pdm_closed_reference
    from stages.scene_filter import write_filter

    o = options
    summary = generate_split(o.out, o.split, num_logs=o.logs, seed=o.seed, image_size=o.image_size,
                             progress=not o.quiet, finalize_cache=add_pdm_closed_reference, parallel=o.parallel,
                             config=WorldConfig.tiny() if o.tiny else WorldConfig())
    write_json(Path(o.out) / f"world_summary_{o.split}.json",
               json.loads(json.dumps(summary, sort_keys=True, default=str)))
    if o.scene_filter:
        out, _ = write_filter(Path(o.out), o.split, ChallengingRule(), o.parallel, not o.quiet)
        summary["scene_filter"] = str(out)
    return summary


def main(options: WorldOptions) -> int:
    summary = run(options)
    for k, v in summary.items():
        if k not in ("logs", "scene_filter"):
            print(f"{k}: {v}")
    print(f"wrote {Path(options.out) / f'world_summary_{options.split}.json'} (per-log details)")
    if "scene_filter" in summary:
        print(f"wrote {summary['scene_filter']}")
    return 0


STAGE = Stage("world", WorldOptions, run, main)
