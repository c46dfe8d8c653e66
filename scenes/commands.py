"""`drivever show`: look at one scene of a split (cameras and bird's-eye view)."""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from drivever.stage import Command


@dataclass(frozen=True)
class ShowOptions:
    """One scene's four cameras beside its bird's-eye view, as a PNG."""

    data: Path
    split: str
    out: Path
    token: str | None = None  # default: the split's first scene


def show(options: ShowOptions) -> Path:
    from scenes.visualize import show_scene

    return show_scene(options.data, options.split, options.token, options.out)


def _show(options: ShowOptions) -> int:
    print(f"wrote {show(options)}")
    return 0


def _show_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, type=Path, help="data root written by `drivever world`")
    p.add_argument("--split", required=True, help="split name")
    p.add_argument("--token", default=ShowOptions.token, help="scene token (default: the split's first scene)")
    p.add_argument("--out", required=True, type=Path, help="output PNG file")


COMMANDS = (
    Command("show", "draw the four cameras and a bird's-eye view of one scene into a PNG", _show_arguments,
            ShowOptions, _show),
)
