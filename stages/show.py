"""`drivever show`: look at one scene of a split (its four cameras beside a bird's-eye view, as a PNG)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class ShowOptions:
    """Draw the four cameras and a bird's-eye view of one scene into a PNG."""

    data: Path = flag(help="data root written by `drivever world`")
    split: str = flag(help="split name")
    out: Path = flag(help="output PNG file")
    token: str | None = flag(None, "scene token (default: the split's first scene)")


def run(options: ShowOptions) -> Path:
    """Draw the scene; returns the PNG written."""
    from scenes.visualize import show_scene

    return show_scene(options.data, options.split, options.token, options.out)


def main(options: ShowOptions) -> int:
    print(f"wrote {run(options)}")
    return 0


STAGE = Stage("show", ShowOptions, run, main)
