"""The small world both backends write in these tests: 2 short logs (or `logs`), 64x36 cameras, PDM-Closed in the
cache."""
from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

from scenes.world.generate import WorldConfig, log_name_of

SPLIT, SEED, LOGS, SIZE = "navtrain", 3, 2, (64, 36)
CONFIG = replace(WorldConfig.tiny(), max_frames=17)
LOG_NAMES = [log_name_of(SPLIT, SEED, i) for i in range(LOGS)]


def make_world(root, parallel=None, progress: bool = False, logs: int = LOGS) -> dict:
    from scenes.world.generate import generate_split
    from scoring.pdm_closed import add_pdm_closed_reference

    return generate_split(root, SPLIT, logs, SEED, image_size=SIZE, progress=progress,
                          finalize_cache=add_pdm_closed_reference, config=CONFIG, parallel=parallel)


def dataset_config():
    from dataset.config import DatasetConfig

    return DatasetConfig(n_candidates=8, n_half=2, state_clusters=2, seed=0)


def digests(root: Path, exclude: tuple[str, ...] = ()) -> dict[str, str]:
    """sha256 of every file under root (relative path -> digest), leaving out the top-level names in `exclude`."""
    root = Path(root)
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.relative_to(root).parts[0] not in exclude}
