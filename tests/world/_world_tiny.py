"""Settings of the tiny test split (shared by conftest.py and the tests)."""
from __future__ import annotations

from dataclasses import replace

from scenes.world.generate import WorldConfig

TINY_SIZE = (160, 90)
# every log gets 1-3 frames without a route, so the has_route filter always has something to drop
TINY_CONFIG = replace(WorldConfig.tiny(), route_dropout_fraction=1.0, no_route_fraction=0.0)
