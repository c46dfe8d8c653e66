"""The world's NAVSIM logs must unpickle under NAVSIM's numpy 1.23: their globals name no `numpy._core`."""
from __future__ import annotations

import pickle

import numpy as np

from scenes.navsim_io import pickle_globals, portable_pickle_dumps, read_log

# What numpy 1.x and 2.x both resolve (builtins.bytearray: array bytes under pickle protocol 4).
PORTABLE = {"numpy.ndarray", "numpy.dtype", "builtins.bytearray"}


def test_world_logs_name_no_numpy_core(tiny_split):
    root, _ = tiny_split
    logs = sorted((root / "navsim_logs" / "mini").glob("*.pkl"))
    assert logs
    for path in logs:
        found = pickle_globals(path.read_bytes())
        assert not any(g.startswith("numpy._core") for g in found), (path.name, found)
        assert found <= PORTABLE, (path.name, found)
        frames = read_log(path)
        assert isinstance(frames[0]["ego2global_translation"], np.ndarray)


def test_portable_pickle_round_trips_arrays_and_scalars():
    value = {"empty": np.zeros((0, 7)), "names": np.array(["car", "pedestrian"]), "fortran": np.ones((3, 2)).T,
             "f": np.float64(0.1), "i": np.int64(-3), "b": np.bool_(True), "flags": np.array([True, False])}
    data = portable_pickle_dumps(value)
    assert not any(g.startswith("numpy._core") or g.startswith("numpy.core") for g in pickle_globals(data))
    back = pickle.loads(data)
    for k, v in value.items():
        assert type(back[k]) is (bool if k == "b" else type(v)), k
        np.testing.assert_array_equal(back[k], v)
        if isinstance(v, np.ndarray):
            assert back[k].dtype == v.dtype and back[k].shape == v.shape and back[k].flags.writeable


def test_default_pickle_would_name_numpy_core():
    """The check above can fail: numpy 2's own reduction names numpy._core."""
    found = pickle_globals(pickle.dumps(np.zeros(3), protocol=4))
    assert any(g.startswith("numpy._core") for g in found) or np.__version__.startswith("1.")
