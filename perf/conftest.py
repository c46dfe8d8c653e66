"""Benchmarks live here, outside the default test run: `python -m pytest perf/ --benchmark-json=OUT.json`."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
