"""`drivever quickstart`: the benchmark at the quickstart scale (stages/benchmark.py)."""
from stages.benchmark import QUICKSTART as STAGE, QuickstartOptions

__all__ = ["STAGE", "QuickstartOptions"]
