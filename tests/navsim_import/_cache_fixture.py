"""Where the real-format NAVSIM cache fixture lies, and a writable copy of it (a module, not conftest, so that
test files can import it whatever other folders' conftest modules are loaded)."""
from __future__ import annotations

from pathlib import Path

from scoring.golden import default_golden_root


def fixture_dir() -> Path:
    """The fixture folder; missing is an error, so these tests can never pass without it."""
    path = default_golden_root() / "navsim-cache-v1.1"
    if not (path / "metric_cache").is_dir():
        raise FileNotFoundError(f"NAVSIM cache fixture not found at {path} (set $DRIVEVER_GOLDEN_DIR)")
    return path


def copy_tree(src: Path, dst: Path) -> Path:
    """Copy files (not the read-only permissions of the fixture)."""
    for p in src.rglob("*"):
        if p.is_file():
            target = dst / p.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(p.read_bytes())
    return dst
