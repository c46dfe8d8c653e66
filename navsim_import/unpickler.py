"""A restricted unpickler for NAVSIM v1.1 metric caches that never imports navsim, nuPlan or any pickled class.

A NAVSIM metric cache is ``lzma(pickle(MetricCache))`` (fixture README ``navsim-cache-v1.1``). Loading it with
``pickle`` would import navsim / nuPlan and could run any code the file names. Here ``find_class`` admits only the
globals such a cache needs (``ALLOWED_GLOBALS``) and maps each to an inert stand-in that records plain data:

- classes rebuilt with NEWOBJ + BUILD (``MetricCache``, ``EgoState``, ``StateSE2`` ...) become ``Record`` objects
  holding the class name and the attribute dict (slots merged in);
- globals called with REDUCE (``InterpolatedTrajectory(states)``, ``PDMOccupancyMap(tokens, geometries, n)``,
  ``SemanticMapLayer(17)`` ...) become ``Call`` objects holding the name and the positional arguments;
- ``shapely.io.from_wkb(bytes)`` becomes ``Wkb(bytes)`` (parsed later, all geometries of a file at once);
- numpy dtypes, ``_frombuffer`` arrays and ``scalar`` values are rebuilt as numeric numpy data only (no object
  dtype), ``_reconstruct`` object arrays as plain lists.

Any other global is refused with its module and name (``ForbiddenGlobalError``), before anything is called.
"""
from __future__ import annotations

import io
import lzma
import pickle
from pathlib import Path

import numpy as np

XZ_MAGIC = b"\xfd7zXZ\x00"

# Classes pickled as NEWOBJ (no arguments) + BUILD(state): rebuilt as Record.
_NEWOBJ_GLOBALS = (
    ("navsim.planning.metric_caching.metric_cache", "MetricCache"),
    ("nuplan.common.actor_state.ego_state", "EgoState"),
    ("nuplan.common.actor_state.car_footprint", "CarFootprint"),
    ("nuplan.common.actor_state.dynamic_car_state", "DynamicCarState"),
    ("nuplan.common.actor_state.state_representation", "StateSE2"),
    ("nuplan.common.actor_state.state_representation", "StateVector2D"),
    ("nuplan.common.actor_state.state_representation", "TimePoint"),
    ("navsim.planning.simulation.planner.pdm_planner.observation.pdm_observation", "PDMObservation"),
    ("nuplan.common.actor_state.agent", "Agent"),
    ("nuplan.common.actor_state.static_object", "StaticObject"),
    ("nuplan.common.actor_state.oriented_box", "OrientedBox"),
    ("nuplan.common.actor_state.scene_object", "SceneObjectMetadata"),
)
# Globals called with positional arguments (REDUCE): rebuilt as Call.
_CALL_GLOBALS = (
    ("pathlib", "PosixPath"),
    ("nuplan.planning.simulation.trajectory.interpolated_trajectory", "InterpolatedTrajectory"),
    ("nuplan.common.actor_state.vehicle_parameters", "VehicleParameters"),
    ("navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map", "PDMOccupancyMap"),
    ("navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map", "PDMDrivableMap"),
    ("navsim.planning.simulation.planner.pdm_planner.utils.pdm_path", "PDMPath"),
    ("nuplan.common.maps.maps_datatypes", "SemanticMapLayer"),
    ("nuplan.common.actor_state.tracked_objects_types", "TrackedObjectType"),
)
_NUMPY_CORE = ("numpy.core", "numpy._core")  # numpy 1.x writers / numpy 2.x writers
_NUMPY_GLOBALS = (
    {("numpy", "dtype"), ("numpy", "ndarray")}
    | {(f"{core}.numeric", "_frombuffer") for core in _NUMPY_CORE}
    | {(f"{core}.multiarray", name) for core in _NUMPY_CORE for name in ("scalar", "_reconstruct")}
)
ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    set(_NEWOBJ_GLOBALS) | set(_CALL_GLOBALS) | {("shapely.io", "from_wkb")} | _NUMPY_GLOBALS
)
# dtype codes a cache may use for numeric data ('O8' only inside _reconstruct object arrays).
_NUMERIC_KINDS = frozenset("biuf")


class ForbiddenGlobalError(pickle.UnpicklingError):
    """The pickle names a global outside ALLOWED_GLOBALS."""


class Record:
    """An object of an admitted class, rebuilt as its class name and attributes (plain data)."""

    __slots__ = ("fields",)
    class_name = "?"

    def __setstate__(self, state) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict or None, slots dict or None)
            dict_state, slot_state = state
            merged = {**(dict_state or {}), **(slot_state or {})}
        elif isinstance(state, dict):
            merged = dict(state)
        else:
            raise pickle.UnpicklingError(f"{self.class_name}: state is a {type(state).__name__}, expected a dict")
        if not all(isinstance(k, str) for k in merged):
            raise pickle.UnpicklingError(f"{self.class_name}: attribute names must be strings")
        self.fields = merged

    def get(self, name: str):
        """An attribute; a missing one is a ValueError naming the class and the attribute."""
        fields = getattr(self, "fields", None)
        if fields is None or name not in fields:
            raise ValueError(f"{self.class_name} lacks attribute {name!r}")
        return fields[name]

    def find(self, name: str, default=None):
        """An attribute that may be absent (e.g. a lazily cached property nobody read before the dump)."""
        return (getattr(self, "fields", None) or {}).get(name, default)

    def __repr__(self) -> str:
        return f"Record({self.class_name})"


class Call:
    """A call of an admitted global with positional arguments, kept as its name and the arguments."""

    __slots__ = ("name", "args")

    def __init__(self, name: str, args: tuple):
        self.name, self.args = name, args

    def __setstate__(self, state) -> None:
        raise pickle.UnpicklingError(f"{self.name}(...) cannot take a BUILD state")

    def __repr__(self) -> str:
        return f"Call({self.name}, {len(self.args)} args)"


class Wkb(bytes):
    """WKB bytes of one shapely geometry (``shapely.io.from_wkb``), parsed by the converter."""


def _record_class(name: str) -> type:
    return type(name, (Record,), {"__slots__": (), "class_name": name})


def _caller(name: str):
    def call(*args):
        return Call(name, args)

    call.__qualname__ = call.__name__ = name
    return call


def _from_wkb(data, *rest):
    if rest or not isinstance(data, (bytes, bytearray)):
        raise pickle.UnpicklingError("shapely.io.from_wkb: expected one bytes argument")
    return Wkb(data)


def _dtype(code, align=False, copy=True):
    if not isinstance(code, str):
        raise pickle.UnpicklingError(f"numpy.dtype: code must be a string, got {type(code).__name__}")
    try:
        dt = np.dtype(code)
    except TypeError as e:
        raise pickle.UnpicklingError(f"numpy.dtype: unknown code {code!r}") from e
    if dt.kind not in _NUMERIC_KINDS and dt.kind != "O":
        raise pickle.UnpicklingError(f"numpy.dtype: {code!r} is not a numeric dtype")
    return np.dtype(code, bool(align), bool(copy))  # BUILD then sets its byte order through numpy


def _numeric(dtype, what: str) -> np.dtype:
    if not isinstance(dtype, np.dtype) or dtype.kind not in _NUMERIC_KINDS:
        raise pickle.UnpicklingError(f"{what}: dtype {dtype!r} is not numeric")
    return dtype


def _frombuffer(buf, dtype, shape, order):
    dtype = _numeric(dtype, "numpy _frombuffer")
    if not isinstance(buf, (bytes, bytearray)) or order not in ("C", "F"):
        raise pickle.UnpicklingError("numpy _frombuffer: expected (bytes, dtype, shape, 'C' or 'F')")
    return np.frombuffer(bytes(buf), dtype=dtype).reshape(tuple(int(s) for s in shape), order=order).copy()


def _scalar(dtype, data=None):
    dtype = _numeric(dtype, "numpy scalar")
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise pickle.UnpicklingError(f"numpy scalar: expected {dtype.itemsize} raw bytes")
    return np.frombuffer(data, dtype=dtype)[0]


class _ArrayClass:
    """Stand-in for ``numpy.ndarray``: only usable as the first argument of ``_reconstruct``."""


class _Array:
    """An array rebuilt by ``_reconstruct`` + BUILD: numeric data as ndarray, object data as a list."""

    __slots__ = ("value",)

    def __setstate__(self, state) -> None:
        try:
            _, shape, dtype, fortran, raw = state
        except (TypeError, ValueError):
            raise pickle.UnpicklingError("numpy array state must be (version, shape, dtype, fortran, data)") from None
        shape = tuple(int(s) for s in shape)
        if isinstance(dtype, np.dtype) and dtype.kind == "O":
            if not isinstance(raw, list) or len(raw) != int(np.prod(shape)):
                raise pickle.UnpicklingError("numpy object array: items must be a list of prod(shape) entries")
            self.value = list(raw)
            return
        dtype = _numeric(dtype, "numpy array")
        if not isinstance(raw, (bytes, bytearray)):
            raise pickle.UnpicklingError("numpy array: data must be bytes")
        self.value = np.frombuffer(bytes(raw), dtype=dtype).reshape(shape, order="F" if fortran else "C").copy()


def _reconstruct(cls, shape, typecode):
    if cls is not _ArrayClass:
        raise pickle.UnpicklingError("numpy _reconstruct: only numpy.ndarray can be reconstructed")
    return _Array()


_STANDINS: dict[tuple[str, str], object] = {
    **{g: _record_class(g[1]) for g in _NEWOBJ_GLOBALS},
    **{g: _caller(g[1]) for g in _CALL_GLOBALS},
    ("shapely.io", "from_wkb"): _from_wkb,
    ("numpy", "dtype"): _dtype,
    ("numpy", "ndarray"): _ArrayClass,
    **{(f"{c}.numeric", "_frombuffer"): _frombuffer for c in _NUMPY_CORE},
    **{(f"{c}.multiarray", "scalar"): _scalar for c in _NUMPY_CORE},
    **{(f"{c}.multiarray", "_reconstruct"): _reconstruct for c in _NUMPY_CORE},
}
assert set(_STANDINS) == ALLOWED_GLOBALS


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler whose ``find_class`` returns inert stand-ins for ALLOWED_GLOBALS and refuses everything else."""

    def find_class(self, module: str, name: str):
        standin = _STANDINS.get((module, name))
        if standin is None:
            raise ForbiddenGlobalError(f"global '{module}.{name}' is not allowed in a NAVSIM metric cache")
        return standin

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("persistent ids are not allowed in a NAVSIM metric cache")


def unwrap(value):
    """Replace ``_reconstruct`` array stand-ins by their value (lists / ndarrays), recursively in containers."""
    if isinstance(value, _Array):
        return unwrap(value.value)
    if isinstance(value, list):
        return [unwrap(v) for v in value]
    if isinstance(value, tuple):
        return tuple(unwrap(v) for v in value)
    return value


def loads_cache_pickle(data: bytes):
    """Unpickle the (decompressed) bytes of a metric cache into Record / Call / plain data."""
    return RestrictedUnpickler(io.BytesIO(data)).load()


def read_cache_file(path: str | Path):
    """Decompress and unpickle one ``metric_cache.pkl``; errors name the file and what was wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"NAVSIM metric cache file not found: {path}")
    raw = path.read_bytes()
    if not raw.startswith(XZ_MAGIC):
        raise ValueError(f"{path} is not a NAVSIM metric cache: expected an XZ stream (lzma-compressed pickle)")
    try:
        data = lzma.decompress(raw)
    except (lzma.LZMAError, EOFError) as e:
        raise ValueError(f"{path} is truncated or corrupt (XZ stream: {e})") from e
    try:
        return loads_cache_pickle(data)
    except ForbiddenGlobalError as e:
        raise ValueError(f"refusing to load {path}: {e}") from e
    except Exception as e:  # truncated or malformed pickles raise many types
        raise ValueError(f"{path} is truncated or corrupt (pickle: {type(e).__name__}: {e})") from e
