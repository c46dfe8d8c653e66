"""A copy of an onnx_dir that appears at its destination whole or not at all (`drivever calibrate --out`).

The copy is made in a hidden temp folder beside the destination and renamed into place when the work on it
succeeded; on an error it is removed and the destination is as it was. An existing destination is replaced only
when it is an onnx_dir itself (it has a manifest.json) or an empty folder.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from runtime.manifest import MANIFEST_NAME


def check_destination(src: Path, out: Path) -> None:
    """ValueError when `out` cannot take a copy of the onnx_dir `src` (see the module docstring)."""
    src, out = Path(src), Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, expected a folder for the calibrated onnx_dir")
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST_NAME).is_file():
        raise ValueError(f"--out {out} exists and is not an onnx_dir (no {MANIFEST_NAME}); choose another --out "
                         "or remove it")
    a, b = src.resolve(), out.resolve()
    if a != b and (a in b.parents or b in a.parents):
        raise ValueError(f"--out {out} and --onnx {src} are inside one another; choose a folder beside --onnx")


@contextmanager
def staged_copy(src: str | os.PathLike, out: str | os.PathLike) -> Iterator[Path]:
    """Yield a fresh copy of the folder `src` (a temp folder beside `out`); on a clean exit it replaces `out`."""
    src, out = Path(src), Path(out)
    check_destination(src, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        shutil.copytree(src, tmp, dirs_exist_ok=True, ignore=shutil.ignore_patterns(".calib.*"))
        yield tmp
        _replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _replace_dir(tmp: Path, out: Path) -> None:
    """Rename `tmp` to `out`; an existing `out` is moved aside first and removed after."""
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
