"""The export profiles (`--profile`): which architecture preset a checkpoint must follow and the encoder's input
size, plus the real-time budget written to the manifest. Torch-free, so the `drivever export` parser loads fast."""
from __future__ import annotations

from dataclasses import dataclass

# Edge image size (H, W), chosen by measurement (perf/edge_sweep.py, README "Edge profile"): the largest size whose
# INT8 end-to-end p50 for one candidate on 2 threads met the 80 ms budget on the project's 2-core VM: 7 x 12 patches
# per camera (aspect 1.71, as the paper's 672x1148). 112x196 measured ~99 ms, 336x574 ~2 s.
EDGE_IMAGE_SIZE = (98, 168)
DEFAULT_REALTIME_BUDGET_MS = 80.0  # end-to-end latency target per scene (one candidate, 2 CPU cores), in the manifest


@dataclass(frozen=True)
class Profile:
    """An export profile: the architecture preset the checkpoint must follow, plus an image-size override."""

    preset: str  # key of models.config.PRESETS
    image_size: tuple[int, int] | None  # (H, W) [px]; None keeps the checkpoint's


PROFILES = {
    "paper": Profile("paper", None),
    "edge": Profile("paper", EDGE_IMAGE_SIZE),
    "tiny": Profile("tiny", None),
}
