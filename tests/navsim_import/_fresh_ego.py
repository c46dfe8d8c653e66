"""Write NAVSIM v1.1 metric caches as navsim's ``dump()`` would for an ego state built fresh, without nuPlan.

Real navsim builds a metric cache's ego state from the scenario's initial ego state and dumps it at once, so
nuPlan's lazily cached properties (``CarFootprint.rear_axle``, ``OrientedBox.geometry``) are not in the pickle.
The shared fixture's ego state had been read (it is also knot 0 of the PDM-Closed trajectory). Here each
fixture file is unpickled into the importer's Record / Call tree and pickled again through inert stand-in
classes registered under the module names that the fixture README lists, with those attributes left out:

- ``fresh="ego"``: only the metric cache's ``ego_state`` is fresh (a copy of its own, no longer shared with
  knot 0), as in a real cache;
- ``fresh="all"``: no EgoState or OrientedBox carries a lazily cached attribute;
- ``fresh="none"``: the tree as read (checks that the round trip itself changes nothing).

The stand-ins reproduce the fixture's construction patterns: NEWOBJ + BUILD with a dict (or ``(None, slots)``
for the ``__slots__`` classes), REDUCE with positional arguments for the called globals.
"""
from __future__ import annotations

import contextlib
import copyreg
import lzma
import pickle
import sys
import types
from pathlib import Path, PosixPath

import numpy as np
import shapely.io

from navsim_import.unpickler import _CALL_GLOBALS, _NEWOBJ_GLOBALS, Call, Record, Wkb, read_cache_file, unwrap

LAZY_ATTRIBUTES = {"CarFootprint": ("rear_axle",), "OrientedBox": ("geometry",)}
SLOT_CLASSES = frozenset({"StateSE2", "StateVector2D", "TimePoint"})
FRESH_MODES = ("none", "ego", "all")


class _NewObj:
    """Base of the NEWOBJ stand-ins: pickled as ``cls.__new__(cls)`` then BUILD(state)."""

    def __init__(self, fields: dict):
        self.fields = fields

    def __reduce_ex__(self, protocol):
        state = (None, self.fields) if type(self).__name__ in SLOT_CLASSES else self.fields
        return copyreg.__newobj__, (type(self),), state


class _Called:
    """Base of the REDUCE stand-ins: pickled as ``cls(*args)``."""

    def __init__(self, *args):
        self.args = args

    def __reduce__(self):
        return type(self), self.args


class _WkbGeometry:
    def __init__(self, data: bytes):
        self.data = data

    def __reduce__(self):
        return shapely.io.from_wkb, (self.data,)


def _standin_classes() -> dict[str, type]:
    classes = {}
    for base, globals_ in ((_NewObj, _NEWOBJ_GLOBALS), (_Called, _CALL_GLOBALS)):
        for module, name in globals_:
            if module == "pathlib":
                continue  # the real PosixPath pickles exactly as navsim's does
            classes[name] = type(name, (base,), {"__module__": module, "__qualname__": name})
    return classes


@contextlib.contextmanager
def _registered(classes: dict[str, type]):
    """Make the stand-ins importable under their navsim / nuPlan module names while pickling."""
    added = {}
    for cls in classes.values():
        parts = cls.__module__.split(".")
        for i in range(1, len(parts) + 1):
            name = ".".join(parts[:i])
            if name not in sys.modules:
                added[name] = sys.modules[name] = types.ModuleType(name)
        setattr(sys.modules[cls.__module__], cls.__qualname__, cls)
    try:
        yield
    finally:
        for name in added:
            del sys.modules[name]


class _Rebuilder:
    def __init__(self, classes: dict[str, type], fresh: str):
        self.classes, self.fresh, self.memo = classes, fresh, {}

    def tree(self, root: Record):
        if self.fresh != "ego":
            return self.value(root)
        fields = {k: self.value(v) for k, v in root.fields.items() if k != "ego_state"}
        fields["ego_state"] = self.value(root.fields["ego_state"], strip=True, share=False)
        return self.classes["MetricCache"](fields)

    def value(self, v, strip: bool = False, share: bool = True):
        # objects of the tree are shared as in the source pickle (memoised); containers are rebuilt each time
        share = share and isinstance(v, (Record, Call, Wkb))
        if share and id(v) in self.memo:
            return self.memo[id(v)][1]
        out = self._convert(v, strip or self.fresh == "all", share)
        if share:
            self.memo[id(v)] = (v, out)  # holding v keeps its id from being reused
        return out

    def _convert(self, v, strip: bool, share: bool):
        if isinstance(v, Record):
            drop = LAZY_ATTRIBUTES.get(v.class_name, ()) if strip else ()
            return self.classes[v.class_name]({k: self.value(x, strip, share) for k, x in v.fields.items()
                                               if k not in drop})
        if isinstance(v, Call):
            args = tuple(self.value(unwrap(a), strip, share) for a in v.args)
            return PosixPath(*args) if v.name == "PosixPath" else self.classes[v.name](*args)
        if isinstance(v, Wkb):
            return _WkbGeometry(bytes(v))
        if isinstance(v, list):
            return [self.value(x, strip, share) for x in v]
        if isinstance(v, tuple):
            return tuple(self.value(x, strip, share) for x in v)
        if isinstance(v, dict):
            return {k: self.value(x, strip, share) for k, x in v.items()}
        if v is None or isinstance(v, (bool, int, float, str, bytes, np.ndarray, np.generic)):
            return v
        raise TypeError(f"cannot re-pickle a {type(v).__name__}")


def repickle(root: Record, fresh: str = "ego") -> bytes:
    """The pickle bytes of an unpickled metric cache tree, written through the stand-ins."""
    if fresh not in FRESH_MODES:
        raise ValueError(f"fresh is {fresh!r}, expected one of {FRESH_MODES}")
    classes = _standin_classes()
    graph = _Rebuilder(classes, fresh).tree(root)
    with _registered(classes):
        return pickle.dumps(graph, protocol=5)


def write_fresh_cache(src: Path, dst: Path, fresh: str = "ego") -> list[Path]:
    """Copy a metric cache folder (metadata included), every ``metric_cache.pkl`` re-pickled by `repickle`."""
    written = []
    for p in sorted(src.rglob("*")):
        if not p.is_file():
            continue
        target = dst / p.relative_to(src)
        target.parent.mkdir(parents=True, exist_ok=True)
        if p.name == "metric_cache.pkl":
            target.write_bytes(lzma.compress(repickle(read_cache_file(p), fresh)))
            written.append(target)
        else:
            target.write_bytes(p.read_bytes())
    return written
