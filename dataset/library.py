"""The library of human driving primitives, and condition-driven retrieval from it.

Build: group the split's scenes by navigation command; within each command, k-means on the standardised
ego state (speed, longitudinal acceleration); each state cluster keeps its scenes' human future
trajectories as its primitives (optionally reduced to `primitives_per_cluster` medoids of a second k-means
on the flattened trajectories). Retrieve: a scene's state cluster is the nearest centre of its command;
when that cluster holds fewer than `n` usable primitives, the nearest clusters (distance between
standardised centres) of the same command are added, then those of the other commands. The scene's own
human trajectory (same token) is never returned.

The library is one `.npz` file; its `version` is a hash of its content, recorded in every shard.
"""
from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dataset.config import LIBRARY_FORMAT, DatasetConfig
from scenes.atomic import read_npz, str_array, write_npz
from runtime.contract import N_COMMANDS, N_POSES, POSE_DIM

STATE_NAMES = ("speed", "acceleration")  # [m/s] |(vx, vy)|, [m/s^2] longitudinal ax (signed: braking < 0)


def ego_state_features(velocity, acceleration) -> np.ndarray:
    """(..., 2) clustering features (speed, longitudinal acceleration) from body-frame (vx, vy), (ax, ay)."""
    v = np.asarray(velocity, dtype=np.float64)
    a = np.asarray(acceleration, dtype=np.float64)
    return np.stack([np.hypot(v[..., 0], v[..., 1]), a[..., 0]], axis=-1)


@dataclass(frozen=True)
class Retrieval:
    indices: np.ndarray  # (n',) library entry indices, n' <= n (fewer only if the whole library is too small)
    cluster: int  # the scene's own state cluster
    clusters_used: int  # clusters the candidates came from (1 = no widening)
    crossed_command: bool  # widening reached clusters of another command


@dataclass(frozen=True, eq=False)
class PrimitiveLibrary:
    """Primitives (E entries) and state clusters (K) of one split; build with `build_library`."""

    tokens: np.ndarray  # (E,) source scene token of each primitive
    log_names: np.ndarray  # (E,)
    commands: np.ndarray  # (E,) int 0..3
    states: np.ndarray  # (E, 2) raw (speed, acceleration) of the source scene
    trajectories: np.ndarray  # (E, 8, 3) float32 local human future of the source scene
    cluster: np.ndarray  # (E,) state cluster id of each primitive
    centres: np.ndarray  # (K, 2) standardised cluster centres
    cluster_command: np.ndarray  # (K,) command of each cluster
    cluster_scenes: np.ndarray  # (K,) scenes assigned to each cluster (before any reduction)
    mean: np.ndarray  # (2,) standardisation
    std: np.ndarray  # (2,)
    config: dict  # DatasetConfig.library_dict() and the split it came from
    version: str

    def __post_init__(self) -> None:
        members = [np.flatnonzero(self.cluster == k) for k in range(len(self.centres))]
        object.__setattr__(self, "_members", members)

    def __len__(self) -> int:
        return len(self.tokens)

    @property
    def num_clusters(self) -> int:
        return len(self.centres)

    def members(self, k: int) -> np.ndarray:
        return self._members[k]

    def standardise(self, states) -> np.ndarray:
        return (np.asarray(states, dtype=np.float64) - self.mean) / self.std

    def assign(self, command: int, speed: float, accel: float) -> int:
        """The state cluster of (command, speed, accel): nearest centre of that command (any command if none)."""
        if int(command) not in range(N_COMMANDS):
            raise ValueError(f"command {command!r} is not an int in 0..3")
        z = self.standardise([speed, accel])
        d = np.linalg.norm(self.centres - z, axis=1)
        same = self.cluster_command == int(command)
        if same.any():
            d = np.where(same, d, np.inf)
        return int(np.argmin(d))

    def widening_order(self, cluster: int) -> np.ndarray:
        """Clusters in the order retrieval uses them: `cluster`, then its command's clusters by centre distance,
        then the other commands' clusters by centre distance (ties broken by cluster id)."""
        d = np.linalg.norm(self.centres - self.centres[cluster], axis=1)
        other = (self.cluster_command != self.cluster_command[cluster]).astype(np.int64)
        ids = np.arange(self.num_clusters)
        order = np.lexsort((ids, d, other))  # last key is primary: same command first, then distance, then id
        order = order[order != cluster]
        return np.concatenate([[cluster], order]).astype(np.int64)

    def retrieve(self, command: int, speed: float, accel: float, n: int, exclude_token: str | None,
                 rng: np.random.Generator, exclude_log: str | None = None) -> Retrieval:
        """`n` primitives for a scene: its cluster first, widened to the nearest clusters when too few.

        Clusters before the last one used are taken whole; the last one is sampled without replacement.
        Primitives of `exclude_token` (and of every scene of `exclude_log`, if given) are never returned.
        """
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        k0 = self.assign(command, speed, accel)
        picked: list[np.ndarray] = []
        total = 0
        used = 0
        crossed = False
        for k in self.widening_order(k0):
            m = self._members[k]
            if exclude_token is not None:
                m = m[self.tokens[m] != exclude_token]
            if exclude_log is not None:
                m = m[self.log_names[m] != exclude_log]
            if len(m) == 0:
                continue
            used += 1
            crossed |= bool(self.cluster_command[k] != self.cluster_command[k0])
            need = n - total
            if len(m) > need:
                m = np.sort(rng.choice(m, size=need, replace=False))
            picked.append(m)
            total += len(m)
            if total >= n:
                break
        idx = np.concatenate(picked) if picked else np.zeros(0, dtype=np.int64)
        return Retrieval(idx.astype(np.int64), k0, used, crossed)

    # ------------------------------------------------------------------------------------------- file

    def save(self, path: str | os.PathLike) -> Path:
        arrays = {
            "tokens": str_array(self.tokens), "log_names": str_array(self.log_names),
            "commands": self.commands, "states": self.states, "trajectories": self.trajectories,
            "cluster": self.cluster, "centres": self.centres, "cluster_command": self.cluster_command,
            "cluster_scenes": self.cluster_scenes, "mean": self.mean, "std": self.std,
        }
        return write_npz(path, arrays, {"format": LIBRARY_FORMAT, "version": self.version, "config": self.config})

    @staticmethod
    def load(path: str | os.PathLike) -> "PrimitiveLibrary":
        a, meta = read_npz(path)
        if meta.get("format") != LIBRARY_FORMAT:
            raise ValueError(f"{path} has format {meta.get('format')!r}, expected {LIBRARY_FORMAT!r}")
        try:
            lib = _make(a["tokens"], a["log_names"], a["commands"], a["states"], a["trajectories"], a["cluster"],
                        a["centres"], a["cluster_command"], a["cluster_scenes"], a["mean"], a["std"], meta["config"])
        except KeyError as e:
            raise ValueError(f"primitive library {path} lacks field {e}") from e
        if lib.version != meta.get("version"):
            raise ValueError(f"primitive library {path} is corrupt: content hash {lib.version} != recorded "
                             f"{meta.get('version')}")
        return lib


def _version(arrays: list[np.ndarray], config: dict) -> str:
    h = hashlib.sha256(repr(sorted(config.items())).encode())
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return "primlib-" + h.hexdigest()[:16]


def _make(tokens, log_names, commands, states, trajectories, cluster, centres, cluster_command, cluster_scenes,
          mean, std, config) -> PrimitiveLibrary:
    arrays = [str_array(tokens), str_array(log_names), np.asarray(commands, np.int64),
              np.asarray(states, np.float64), np.asarray(trajectories, np.float32), np.asarray(cluster, np.int64),
              np.asarray(centres, np.float64), np.asarray(cluster_command, np.int64),
              np.asarray(cluster_scenes, np.int64), np.asarray(mean, np.float64), np.asarray(std, np.float64)]
    return PrimitiveLibrary(*arrays, config=dict(config), version=_version(arrays, config))


def _kmeans(x: np.ndarray, k: int, config: DatasetConfig) -> tuple[np.ndarray, np.ndarray]:
    """(labels, centres) with k capped at the number of distinct points; clusters relabelled in sorted
    centre order so that ids do not depend on k-means' internal order."""
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    k = min(k, len(np.unique(x, axis=0)))
    if k <= 1:
        return np.zeros(len(x), dtype=np.int64), x.mean(axis=0, keepdims=True)
    # One thread: k-means sums cluster members per thread and adds the partial sums in completion order, so the
    # centres (and the library's bytes) would depend on the thread count; at these sizes one thread is enough.
    with warnings.catch_warnings(), threadpool_limits(limits=1):
        warnings.simplefilter("ignore")  # ConvergenceWarning on near-duplicate points
        km = KMeans(n_clusters=k, n_init=config.kmeans_n_init, random_state=config.seed).fit(x)
    centres = km.cluster_centers_
    order = np.lexsort(centres.T[::-1])  # by first column, then second, ...
    relabel = np.empty(k, dtype=np.int64)
    relabel[order] = np.arange(k)
    return relabel[km.labels_], centres[order]


def build_library(tokens, log_names, commands, states, trajectories, config: DatasetConfig,
                  split: str = "") -> PrimitiveLibrary:
    """Cluster scenes by command and standardised state; keep their human trajectories as primitives.

    Args:
        tokens, log_names, commands: (S,) per scene of the library split.
        states: (S, 2) (speed, acceleration), see `ego_state_features`.
        trajectories: (S, 8, 3) the scenes' local human futures.
    """
    tokens = np.asarray([str(t) for t in tokens])
    log_names = np.asarray([str(t) for t in log_names])
    commands = np.asarray(commands, dtype=np.int64)
    states = np.asarray(states, dtype=np.float64)
    traj = np.asarray(trajectories, dtype=np.float32)
    S = len(tokens)
    if S == 0:
        raise ValueError("cannot build a primitive library from zero scenes")
    if len(set(tokens.tolist())) != S:
        raise ValueError("library scene tokens are not unique")
    if commands.shape != (S,) or states.shape != (S, 2) or traj.shape != (S, N_POSES, POSE_DIM) or len(log_names) != S:
        raise ValueError(f"library inputs disagree: {S} tokens, commands {commands.shape}, states {states.shape}, "
                         f"trajectories {traj.shape}, {len(log_names)} log names")
    bad = sorted(set(commands.tolist()) - set(range(N_COMMANDS)))
    if bad:
        raise ValueError(f"commands {bad} are not in 0..3")
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(traj))):
        raise ValueError("library states or trajectories contain non-finite values")
    mean = states.mean(axis=0)
    std = np.maximum(states.std(axis=0), 1e-6)
    z = (states - mean) / std

    keep: list[np.ndarray] = []
    entry_cluster: list[np.ndarray] = []
    centres, cluster_command, cluster_scenes = [], [], []
    for c in range(N_COMMANDS):
        rows = np.flatnonzero(commands == c)
        if len(rows) == 0:
            continue
        labels, cen = _kmeans(z[rows], config.state_clusters, config)
        for j in range(len(cen)):
            k = len(centres)
            members = rows[labels == j]
            centres.append(cen[j])
            cluster_command.append(c)
            cluster_scenes.append(len(members))
            if config.primitives_per_cluster and len(members) > config.primitives_per_cluster:
                flat = traj[members].reshape(len(members), -1).astype(np.float64)
                tl, tc = _kmeans(flat, config.primitives_per_cluster, config)
                medoids = []
                for q in range(len(tc)):
                    in_q = np.flatnonzero(tl == q)
                    medoids.append(in_q[np.argmin(np.linalg.norm(flat[in_q] - tc[q], axis=1))])
                members = members[np.unique(medoids)]
            keep.append(members)
            entry_cluster.append(np.full(len(members), k, dtype=np.int64))
    idx = np.concatenate(keep)
    cfg = dict(config.library_dict(), split=split, state_names=list(STATE_NAMES))
    return _make(tokens[idx], log_names[idx], commands[idx], states[idx], traj[idx], np.concatenate(entry_cluster),
                 np.asarray(centres), np.asarray(cluster_command), np.asarray(cluster_scenes), mean, std, cfg)
