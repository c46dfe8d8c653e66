"""The one configuration record of a verification-dataset build; it is stored in every shard and the manifest."""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields
from functools import lru_cache

from scoring.config import METRICS

DATASET_FORMAT = "drivever-verification-dataset/1"
LIBRARY_FORMAT = "drivever-primitive-library/1"
TOKEN_CACHE_FORMAT = "drivever-token-cache/1"


@dataclass(frozen=True)
class DatasetConfig:
    """What a build does; two builds with equal configs (and library and score source) write equal files.

    The defaults are the paper's (DriveVer on navtrain: 64 retrieved, 8 + 8 sampled plus the human).
    """

    n_candidates: int = 64  # N_c: candidates retrieved (and scored) per scene
    n_half: int = 8  # N_half: sampled from each side of the split; N_d = 2 N_half + 1 rows per scene
    split_threshold: float = 0.5  # PDMS at or above this is "high", below is "low" (PDMS scale 0..1)
    state_clusters: int = 8  # k of the per-command k-means on the standardised (speed, acceleration)
    primitives_per_cluster: int = 0  # k of the optional second k-means on trajectories; 0 keeps every trajectory
    kmeans_n_init: int = 4  # k-means restarts (scikit-learn n_init)
    seed: int = 0  # k-means seed and the root of every per-scene random stream
    metric: str = "pdms-v1.1"  # scorer metric (scoring.config.METRICS)
    direction_eps: float = 1e-6  # ||tau_gt - tau|| below this leaves u_gt undefined (masked out)
    frame_interval: int = 1  # scenes start every this many frames (NAVSIM navtrain: 1); 0 = non-overlapping
    exclude_same_log: bool = True  # also never retrieve primitives of the scene's own log (near-copies at interval 1)
    scene_filter_file: str = ""  # scene-filter JSON whose kept scenes are built ("" = every scene; scenes.scene_filters)
    n_perturbed: int = 0  # perturbed copies of the human (dataset.perturb) added to the retrieved candidates; 0 = the
    # paper's retrieval only

    def __post_init__(self) -> None:
        for name in ("n_candidates", "n_half", "state_clusters", "kmeans_n_init"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.n_perturbed, int) or isinstance(self.n_perturbed, bool) or self.n_perturbed < 0:
            raise ValueError(f"n_perturbed must be an integer >= 0 (0 = retrieval only), got {self.n_perturbed!r}")
        if not isinstance(self.primitives_per_cluster, int) or self.primitives_per_cluster < 0:
            raise ValueError(f"primitives_per_cluster must be an integer >= 0 (0 = keep all), got "
                             f"{self.primitives_per_cluster!r}")
        if self.n_candidates < 2 * self.n_half:
            raise ValueError(f"n_candidates ({self.n_candidates}) must be at least 2 * n_half ({2 * self.n_half}) "
                             f"so that both sides can be sampled")
        if not 0.0 < float(self.split_threshold) < 1.0:
            raise ValueError(f"split_threshold must lie in (0, 1) on the 0..1 PDMS scale, got {self.split_threshold!r}")
        if self.metric not in METRICS:
            raise ValueError(f"metric {self.metric!r} is not one of {METRICS}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.frame_interval, int) or self.frame_interval < 0:
            raise ValueError(f"frame_interval must be an integer >= 0 (0 = non-overlapping), got {self.frame_interval!r}")
        if not isinstance(self.exclude_same_log, bool):
            raise ValueError(f"exclude_same_log must be a bool, got {self.exclude_same_log!r}")
        if not isinstance(self.scene_filter_file, str):
            raise ValueError(f"scene_filter_file must be a path string ('' = every scene), got {self.scene_filter_file!r}")
        if not self.direction_eps > 0:
            raise ValueError(f"direction_eps must be > 0, got {self.direction_eps!r}")

    @property
    def n_rows(self) -> int:
        """N_d = 2 N_half + 1: rows per scene (row 0 is the human trajectory)."""
        return 2 * self.n_half + 1

    def scene_filter(self, log_names=None):
        """The NAVSIM scene filter of this build (4 history, 10 future frames, `frame_interval`)."""
        from scenes.dataclasses import SceneFilter

        return SceneFilter(frame_interval=self.frame_interval or None,
                           log_names=tuple(log_names) if log_names is not None else None,
                           tokens=_filter_tokens(self.scene_filter_file) if self.scene_filter_file else None)

    def to_dict(self) -> dict:
        """The fields; n_perturbed only when set, so that retrieval-only builds keep their fingerprints."""
        d = asdict(self)
        if not self.n_perturbed:
            del d["n_perturbed"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "DatasetConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown DatasetConfig keys {unknown}; known keys are {sorted(known)}")
        return cls(**d)

    def library_dict(self) -> dict:
        """The fields the primitive library depends on."""
        return {k: getattr(self, k) for k in ("state_clusters", "primitives_per_cluster", "kmeans_n_init", "seed",
                                              "frame_interval")}


@lru_cache(maxsize=4)
def _filter_tokens(path: str) -> tuple[str, ...]:
    from scenes.scene_filters import read_scene_filter

    return tuple(read_scene_filter(path)["tokens"])


def fingerprint(obj) -> str:
    """Short sha256 of a JSON-able object (sorted keys): equal objects, equal fingerprints."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]
