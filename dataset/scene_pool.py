"""The scene pool of a dataset build: a split's logs and per-scene inputs, the primitive library built from their
human futures, and each scene's retrieved candidates from it.

Retrieval of a scene draws from a stream seeded by (seed, token), so it is the same whichever worker, shard or
export asks for it.
"""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from dataset.config import DatasetConfig
from dataset.io import token_seed
from dataset.library import PrimitiveLibrary, Retrieval, build_library, ego_state_features
from parallel import Parallel, map_logs
from runtime.contract import N_POSES, POSE_DIM, STATUS_DIM


def split_logs(data_root: str | os.PathLike, split: str) -> list[str]:
    """Sorted log names of a split (`navsim_logs/<split>/*.pkl`; navtest also `navsim_logs/test`)."""
    from scenes.navsim_io import logs_dir

    d = logs_dir(data_root, split)
    if not d.is_dir():
        raise FileNotFoundError(f"no NAVSIM logs folder for split {split!r}: {d}")
    logs = sorted(p.stem for p in d.glob("*.pkl"))
    if not logs:
        raise ValueError(f"split {split!r} has no logs in {d}")
    return logs


def read_log_scenes(data_root: str | os.PathLike, split: str, log_name: str,
                    config: DatasetConfig) -> dict[str, np.ndarray]:
    """Per-scene inputs of one log: tokens, command, ego_status (vx, vy, ax, ay), state features, human."""
    from scenes.loader import SceneLoader

    loader = SceneLoader(data_root, split, config.scene_filter((log_name,)))
    tokens, cmd, ego, human = [], [], [], []
    for t in loader.tokens:
        scene = loader.get_scene(t)
        es = scene.current_frame.ego_status
        tokens.append(t)
        cmd.append(es.command)
        ego.append(es.as_vector())
        human.append(scene.get_future_trajectory().poses)
    ego_a = np.asarray(ego, dtype=np.float32).reshape(-1, STATUS_DIM)
    return {
        "tokens": np.asarray(tokens, dtype=str), "command": np.asarray(cmd, dtype=np.int64),
        "ego_status": ego_a, "state": ego_state_features(ego_a[:, :2], ego_a[:, 2:]),
        "human": np.asarray(human, dtype=np.float32).reshape(-1, N_POSES, POSE_DIM),
    }


def retrieve_scene(lib: PrimitiveLibrary, scenes: dict, s: int, log_name: str, config: DatasetConfig) -> Retrieval:
    """The N_c candidates of scene `s` of `scenes` (read_log_scenes of `log_name`) from the library."""
    token = str(scenes["tokens"][s])
    speed, accel = scenes["state"][s]
    return lib.retrieve(int(scenes["command"][s]), speed, accel, config.n_candidates, token,
                        token_seed(config.seed, token, "retrieve"), log_name if config.exclude_same_log else None)


def _log_features(args: tuple) -> tuple[str, dict]:
    data_root, split, log, config = args
    return log, read_log_scenes(data_root, split, log, DatasetConfig.from_dict(config))


def library_from_split(data_root, split: str, config: DatasetConfig, workers: int = 1,
                       progress: bool = True, parallel: Parallel | None = None) -> PrimitiveLibrary:
    """Build the primitive library from the human futures of every scene of `split`.

    Every scene, whatever the build's scene filter: the filter picks the scenes that are labelled, while the
    library is the split's trajectory vocabulary (a challenging-only library would lose the easy manoeuvres the
    candidates must also cover, and a small filtered split would leave too few primitives to retrieve)."""
    logs = split_logs(data_root, split)
    every = replace(config, scene_filter_file="").to_dict()
    feats = dict(map_logs(_log_features, [(str(data_root), split, lg, every) for lg in logs], logs,
                          parallel or Parallel(workers=workers), desc=f"library {split}", progress=progress))
    parts = [feats[lg] for lg in logs]
    tokens = np.concatenate([p["tokens"] for p in parts])
    log_names = np.concatenate([np.full(len(p["tokens"]), lg) for lg, p in zip(logs, parts)])
    return build_library(tokens, log_names, np.concatenate([p["command"] for p in parts]),
                         np.concatenate([p["state"] for p in parts]), np.concatenate([p["human"] for p in parts]),
                         config, split=split)


def build_library_once(out: Path, library, data_root, split: str, config: DatasetConfig, parallel: Parallel,
                       progress: bool) -> tuple[PrimitiveLibrary, Path]:
    """(library, its file): the given one, or out/library.npz (built from `split` unless a matching one is there)."""
    if library is not None:
        path = Path(library)
        return PrimitiveLibrary.load(path), path
    path = out / "library.npz"
    if path.is_file():
        lib = PrimitiveLibrary.load(path)
        want = dict(config.library_dict(), split=split)
        have = {k: lib.config.get(k) for k in want}
        if have != want:
            raise ValueError(f"{path} was built with {have}, this build asks for {want}; use a new --out "
                             f"or pass the library explicitly")
        return lib, path
    lib = library_from_split(data_root, split, config, progress=progress, parallel=parallel)
    lib.save(path)
    return lib, path
