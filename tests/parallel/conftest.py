"""Ray's single-machine mode for the Ray instances these tests start in their own process (test_ray_backend.py):
Ray reads it once, when imported, and the test modules import Ray when collected (parallel/ray_backend.py)."""
import os

from parallel.ray_backend import LOCAL_ONLY_ENV

os.environ[LOCAL_ONLY_ENV] = "0"
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
