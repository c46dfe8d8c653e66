"""The export profiles (`--profile`): which architecture preset a checkpoint must follow and the encoder's input
size, plus the real-time budget written to the manifest. Torch-free, so the `drivever export` parser loads fast."""
from __future__ import annotations

from dataclasses import dataclass

# Edge image size (H, W) of the preset: the largest size whose INT8 end-to-end p50 (four 1920x1080 JPEGs, gate open,
# one candidate, 2 threads) meets the 80 ms budget on the reference machine class, a 2-core AMD EPYC Zen 5 (AVX-512
# VNNI, measured INT8 matmul peak 950-980 GMAC/s), with the core install's engine, ONNX Runtime: 9 x 16 patches per
# camera (aspect 1.78; the paper's 672x1148 is 1.71). Measured idle there: 126x224 51.6 ms, 140x238 89.9 ms (issue
# 36). Another machine (or OpenVINO, `pip install ".[openvino]"`) gets its own size: `drivever profile --edge-sizes
# ...` measures and names the largest that fits there, and `drivever export --profile edge --image-size HxW` exports
# at it; docs/perf/<CPU class>.md holds the measured classes.
EDGE_IMAGE_SIZE = (126, 224)
DEFAULT_REALTIME_BUDGET_MS = 80.0  # end-to-end latency target per scene (one candidate, 2 CPU cores), in the manifest


@dataclass(frozen=True)
class Profile:
    """An export profile: the architecture preset the checkpoint must follow, plus an image-size override."""

    preset: str  # key of models.config.PRESETS
    image_size: tuple[int, int] | None  # (H, W) [px]; None keeps the checkpoint's (edge: `--image-size` overrides it)


PROFILES = {
    "paper": Profile("paper", None),
    "edge": Profile("paper", EDGE_IMAGE_SIZE),
    "tiny": Profile("tiny", None),
}
