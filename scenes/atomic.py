"""Atomic, pickle-free, byte-reproducible files: the project's one writer.

Every writer goes to a temp file in the target folder and renames it into place, so an interrupted run never
leaves half a file. `.npz` members get a fixed zip time stamp, so equal arrays give equal bytes (and equal sha256
in manifests) whichever machine or run wrote them.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

import numpy as np


_CREATE = os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)  # mkstemp's


def _temp_name(path: Path) -> str:
    """A new temp file's name beside `path`, chosen before the file is made (64 random bits), so that a signal
    arriving right after its creation (a stopped worker's SystemExit) still knows what to remove."""
    return str(path.parent / f"{path.name}.{secrets.token_hex(8)}.tmp")


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", **kwargs) -> Iterator[IO]:
    """Open a temp file beside `path`; on a clean exit it replaces `path`, on an error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        with os.fdopen(os.open(tmp, _CREATE, 0o600), mode, **kwargs) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temp path beside `path` for writers that take a file name (ONNX, onnxruntime); on a clean exit it
    replaces `path`, on an error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        os.close(os.open(tmp, _CREATE, 0o600))
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


_ZIP_TIME = (1980, 1, 1, 0, 0, 0)




def atomic_savefig(fig, path: str | os.PathLike, dpi: int = 90, fmt: str = "png") -> Path:
    """Save a matplotlib figure atomically (the figure stays open: the caller closes it)."""
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format=fmt, dpi=dpi)
    return Path(path)


def str_array(values) -> np.ndarray:
    """Fixed-width unicode array (never object dtype, so it loads with allow_pickle=False)."""
    values = [str(v) for v in values]
    return np.array(values, dtype=f"<U{max([1] + [len(v) for v in values])}")


def write_npz(path: str | os.PathLike, arrays: dict, meta: dict | None = None) -> Path:
    """Write arrays (and a JSON `meta_json` header) as a compressed `.npz`, atomically and reproducibly."""
    items = dict(arrays)
    if meta is not None:
        items["meta_json"] = np.array(json.dumps(meta, sort_keys=True))
    for k, v in items.items():
        if np.asarray(v).dtype == object:
            raise ValueError(f"array {k!r} has object dtype, which would need pickle")

    def write(f):
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as z:
            for name in sorted(items):
                info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_TIME)
                info.compress_type = zipfile.ZIP_DEFLATED
                with z.open(info, "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asarray(items[name]), allow_pickle=False)

    with atomic_open(path, "wb") as f:
        write(f)
    return Path(path)


def read_npz_if_valid(path: str | os.PathLike) -> tuple[dict, dict] | None:
    """(arrays, meta) of a readable `write_npz` file; None when it is missing or corrupt (to be rebuilt)."""
    if not Path(path).is_file():
        return None
    try:
        return read_npz(path)
    except ValueError:
        return None


def read_npz(path: str | os.PathLike) -> tuple[dict, dict]:
    """(arrays, meta) of a file written by `write_npz`; a missing or corrupt file raises naming it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta_json"))) if "meta_json" in arrays else {}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as e:
        raise ValueError(f"corrupt file {path}: {type(e).__name__}: {e}") from e
    return arrays, meta


def write_json(path: str | os.PathLike, obj) -> Path:
    data = (json.dumps(obj, indent=2, sort_keys=True, allow_nan=True) + "\n").encode()
    return atomic_write_bytes(path, data)


def copy_file(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy `src` to `dst` atomically (its folder made if needed), so an interrupted copy never leaves half a file."""
    with open(src, "rb") as fin, atomic_open(dst, "wb") as fout:
        shutil.copyfileobj(fin, fout)
    return Path(dst)


def read_json(path: str | os.PathLike) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"file not found: {path}")
    try:
        return json.loads(path.read_text())
    except (ValueError, OSError) as e:
        raise ValueError(f"corrupt JSON file {path}: {e}") from e
