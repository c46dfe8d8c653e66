"""The importer is safe and robust: nothing in a pickle runs, unknown globals are refused by name, broken files
are named and never half-written, a second run resumes, and navsim / nuPlan / torch are never imported."""
from __future__ import annotations

import lzma
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from navsim_import.importer import import_navsim_cache
from navsim_import.unpickler import ALLOWED_GLOBALS, loads_cache_pickle, read_cache_file
from scenes.metric_cache import cache_path
from scenes.navsim_io import pickle_globals

from _cache_fixture import copy_tree, fixture_dir

LOG, TOKEN = "synth_navtest_s123_00002", "11023861ca85e965"


def _cache_file(root: Path, log: str = LOG, token: str = TOKEN) -> Path:
    return root / log / "unknown" / token / "metric_cache.pkl"


def _write_cache(root: Path, payload: bytes, log: str = "evil_log", token: str = "0123456789abcdef") -> Path:
    path = _cache_file(root, log, token)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(lzma.compress(payload, preset=0))
    return path


class _RunsShell:
    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


def test_fixture_references_only_admitted_globals(fixture):
    """The README's list, read from the files with pickletools, is what the unpickler admits (and no more
    than the listed extras: StaticObject, _reconstruct / ndarray, numpy._core spellings)."""
    found = set()
    for path in (fixture / "metric_cache").glob("*/*/*/metric_cache.pkl"):
        found |= pickle_globals(lzma.decompress(path.read_bytes()))
    admitted = {f"{m}.{n}" for m, n in ALLOWED_GLOBALS}
    assert len(found) == 23 and found <= admitted
    extras = admitted - found
    assert all(e.startswith("numpy") or e.endswith("StaticObject") for e in extras), extras


def test_malicious_reduce_executes_nothing(tmp_path):
    marker = tmp_path / "pwned"
    cache = tmp_path / "cache"
    evil = _write_cache(cache, pickle.dumps(_RunsShell(f"touch {marker}"), protocol=5))
    with pytest.raises(ValueError, match=r"refusing to load .*metric_cache\.pkl: global '(posix|os)\.system'"):
        read_cache_file(evil)
    results = import_navsim_cache(cache, tmp_path / "out", progress=False)
    assert [r.status for r in results] == ["failed"]
    assert "system" in results[0].reason and "not allowed" in results[0].reason
    assert not marker.exists()
    assert not (tmp_path / "out" / "metric_cache").exists()


def test_unknown_global_is_refused_by_name(tmp_path):
    # GLOBAL opcode, then NEWOBJ: a class no real cache holds
    data = b"\x80\x02cnuplan.common.actor_state.unknown_thing\nGadget\n)\x81."
    with pytest.raises(pickle.UnpicklingError, match="'nuplan.common.actor_state.unknown_thing.Gadget'"):
        loads_cache_pickle(data)
    # a real cache file whose TimePoint class was renamed (same length, so the pickle stays well-formed)
    raw = lzma.decompress(_cache_file(fixture_dir() / "metric_cache").read_bytes())
    assert raw.count(b"TimePoint") == 1
    path = _write_cache(tmp_path, raw.replace(b"TimePoint", b"TimeBlock"))
    with pytest.raises(ValueError, match="'nuplan.common.actor_state.state_representation.TimeBlock' is not allowed"):
        read_cache_file(path)


def test_object_arrays_cannot_smuggle_objects():
    """numpy stand-ins build numeric data only: a `scalar` of object dtype is refused."""
    import numpy as np

    data = pickle.dumps(np.array([None], dtype=object)[0:1], protocol=5)  # pickles via _reconstruct + a list
    assert loads_cache_pickle(data).value == [None]
    payload = pickle.dumps(np.float64(1.0), protocol=5).replace(b"f8", b"O8")
    with pytest.raises(pickle.UnpicklingError, match="not numeric"):
        loads_cache_pickle(payload)


def test_truncated_file_is_named_and_nothing_is_written(tmp_path):
    cache = copy_tree(fixture_dir() / "metric_cache", tmp_path / "cache")
    broken = _cache_file(cache)
    broken.write_bytes(broken.read_bytes()[: broken.stat().st_size // 2])
    with pytest.raises(ValueError, match=f"{broken}.* truncated or corrupt"):
        read_cache_file(broken)
    out = tmp_path / "out"
    results = import_navsim_cache(cache, out, progress=False)
    failed = [r for r in results if r.status == "failed"]
    assert [r.source for r in failed] == [str(broken.relative_to(cache))]
    assert "truncated or corrupt" in failed[0].reason
    assert sum(r.status == "imported" for r in results) == 23
    assert not cache_path(out, LOG, TOKEN).exists()
    assert not list(out.rglob("*.tmp"))  # no half-written temp file left behind


def test_truncated_pickle_inside_a_valid_xz_stream(tmp_path):
    raw = lzma.decompress(_cache_file(fixture_dir() / "metric_cache").read_bytes())
    path = _write_cache(tmp_path, raw[: len(raw) // 3])
    with pytest.raises(ValueError, match=f"{path} is truncated or corrupt \\(pickle"):
        read_cache_file(path)


def test_not_an_xz_file(tmp_path):
    path = _cache_file(tmp_path)
    path.parent.mkdir(parents=True)
    path.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(ValueError, match="expected an XZ stream"):
        read_cache_file(path)


def test_resume_skips_finished_scenes_and_redoes_changed_ones(tmp_path):
    cache = copy_tree(fixture_dir() / "metric_cache", tmp_path / "cache")
    out = tmp_path / "out"
    assert {r.status for r in import_navsim_cache(cache, out, progress=False)} == {"imported"}
    again = import_navsim_cache(cache, out, progress=False)
    assert [r.status for r in again] == ["skipped"] * 24
    cache_path(out, LOG, TOKEN).unlink()  # an interrupted run: one output missing
    other = "synth_navtest_s123_00003"
    (other_out,) = list((out / "metric_cache" / other).glob("*.npz"))
    other_out.write_bytes(b"garbage")  # a corrupt output is redone, not trusted
    third = {r.token: r.status for r in import_navsim_cache(cache, out, progress=False)}
    assert third[TOKEN] == "imported" and third[other_out.stem] == "imported"
    assert sum(s == "skipped" for s in third.values()) == 22


def test_listed_but_missing_file_fails_by_name(tmp_path):
    cache = copy_tree(fixture_dir() / "metric_cache", tmp_path / "cache")
    _cache_file(cache).unlink()
    results = import_navsim_cache(cache, tmp_path / "out", progress=False)
    failed = [r for r in results if r.status == "failed"]
    assert len(failed) == 1 and "listed in metric_cache_metadata_node_0.csv but not found" in failed[0].reason
    assert TOKEN in failed[0].source


def test_misplaced_file_fails(tmp_path):
    """A file whose own file_path names another log / token than its folder is not imported under either."""
    cache = tmp_path / "cache"
    src = _cache_file(fixture_dir() / "metric_cache")
    dst = _cache_file(cache, "some_log", "ffffffffffffffff")
    dst.parent.mkdir(parents=True)
    dst.write_bytes(src.read_bytes())
    (r,) = import_navsim_cache(cache, tmp_path / "out", progress=False)
    assert r.status == "failed" and "file_path names log" in r.reason


BLOCKER = textwrap.dedent("""
    import importlib.abc, sys
    BLOCKED = ("navsim", "nuplan", "torch")
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"blocked import of {name}")
            return None
    sys.meta_path.insert(0, Block())
    from navsim_import.importer import import_navsim_cache
    results = import_navsim_cache(sys.argv[1], sys.argv[2], progress=False)
    assert [r.status for r in results] == ["imported"] * 24, [r.reason for r in results if r.reason]
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    assert not loaded, loaded
    print("OK", len(results))
""")


def test_importer_runs_with_navsim_nuplan_and_torch_blocked(tmp_path):
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "-c", BLOCKER, str(fixture_dir() / "metric_cache"), str(tmp_path)],
                          cwd=root, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "OK 24"


def test_blocker_really_blocks(tmp_path):
    """The blocker itself works: importing torch under it fails."""
    code = BLOCKER.split("from navsim_import")[0] + "import torch\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "blocked import of torch" in proc.stderr
