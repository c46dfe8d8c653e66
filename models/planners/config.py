"""What a base planner is: its kind and sizes. Stored in every planner checkpoint."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from models.config import PRESETS, ModelConfig

PLANNER_KINDS = ("constant-velocity", "ego-mlp", "mini-drivor")
TRAINABLE_KINDS = ("ego-mlp", "mini-drivor")
# what `drivever plan` plans besides those: the metric cache's reference agents, the logged human future and the
# privileged PDM-Closed (scoring.split_scoring.agent_trajectory)
REFERENCE_AGENTS = ("human", "pdm-closed")
# mini-drivor's direct ego-status path: "mlp", one hidden layer trained with the rest; "ego-mlp", a trained
# ego-mlp's network, frozen, so that the image decoder learns only the correction on top of that planner
PRIOR_KINDS = ("mlp", "ego-mlp")
# the imitation loss over the 24 traj_scale-normalised numbers: "l1" (DrivoR's) or "l2" (squared error)
IMITATION_LOSSES = ("l1", "l2")

# BEV auxiliary target of mini-drivor: a local grid ahead of the ego rear axle, x forward, y left.
BEV_X_RANGE = (-8.0, 40.0)  # [m]
BEV_Y_RANGE = (-16.0, 16.0)  # [m]
BEV_CELL = 4.0  # [m] per target cell (rasterised at 1 m, then averaged: soft occupancy in [0, 1])
BEV_CHANNELS = ("drivable", "route", "objects")
MINI_DRIVOR_LAYERSCALE = 0.1  # LayerScale init of an encoder trained from scratch (1e-5 suits pretrained ViTs)


@dataclass(frozen=True)
class PlannerConfig:
    """A base planner. `model` gives the scales (both kinds) and, for mini-drivor, the encoder and decoder sizes:
    its encoder is exactly DriveVer's SceneEncoder of that config, so it can become DriveVer's frozen encoder."""

    kind: str  # one of TRAINABLE_KINDS
    model: ModelConfig
    mlp_hidden: int = 256  # ego-mlp hidden width
    mlp_layers: int = 3  # ego-mlp hidden layers
    bev_weight: float = 0.5  # mini-drivor: weight of the auxiliary BEV loss (0 disables the BEV head)
    bev_width: int = 32  # mini-drivor: per-token width before the BEV head's linear map
    prior: str = "mlp"  # mini-drivor: its direct ego-status path, one of PRIOR_KINDS
    # mini-drivor on an ego-mlp prior: std of the truncated-normal init of the decoder head's last layer (0: zeros, so
    # the untrained planner is exactly its prior; the recipe of docs/results.md). The decoder's gradient is
    # proportional to those weights: README, "mini-drivor's start", for what a non-zero start did and did not change.
    head_init_std: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in TRAINABLE_KINDS:
            raise ValueError(f"planner kind {self.kind!r} is not one of {TRAINABLE_KINDS}")
        for name in ("mlp_hidden", "mlp_layers", "bev_width"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not self.bev_weight >= 0:
            raise ValueError(f"bev_weight must be >= 0, got {self.bev_weight!r}")
        if self.prior not in PRIOR_KINDS:
            raise ValueError(f"prior must be one of {PRIOR_KINDS}, got {self.prior!r}")
        if not self.head_init_std >= 0:
            raise ValueError(f"head_init_std must be >= 0, got {self.head_init_std!r}")
        if self.prior != "mlp" and self.kind != "mini-drivor":
            raise ValueError(f"prior {self.prior!r} is a mini-drivor option; {self.kind} has no prior")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PlannerConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown or "kind" not in d or "model" not in d:
            raise ValueError(f"planner config: unknown keys {unknown}; needs 'kind' and 'model'")
        return cls(**{**d, "model": ModelConfig.from_dict(d["model"])})


def planner_config(kind: str, preset: str = "tiny", **overrides) -> PlannerConfig:
    """A planner of `kind` on a model preset ("tiny" or "paper"); mini-drivor's encoder, trained from scratch, starts
    with LayerScale MINI_DRIVOR_LAYERSCALE."""
    if preset not in PRESETS:
        raise ValueError(f"unknown config {preset!r}, expected one of {sorted(PRESETS)}")
    model = PRESETS[preset]()
    if kind == "mini-drivor":
        model = replace(model, layerscale_init=MINI_DRIVOR_LAYERSCALE)
    return replace(PlannerConfig(kind=kind, model=model), **overrides)


def bev_grid() -> tuple[int, int]:
    """(cells along x, cells along y) of the BEV target."""
    return (round((BEV_X_RANGE[1] - BEV_X_RANGE[0]) / BEV_CELL), round((BEV_Y_RANGE[1] - BEV_Y_RANGE[0]) / BEV_CELL))
