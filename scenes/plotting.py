"""matplotlib for files, never a screen: `pyplot()` with the Agg backend, `save_figure` atomic and closing."""
from __future__ import annotations

import os
from pathlib import Path

from scenes.atomic import atomic_savefig


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use: plotting is optional for most commands)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out: str | os.PathLike, dpi: int = 90) -> Path:
    """Write `fig` atomically as PNG and close it."""
    try:
        return atomic_savefig(fig, out, dpi=dpi)
    finally:
        pyplot().close(fig)
