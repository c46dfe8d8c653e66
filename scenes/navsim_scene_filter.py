"""NAVSIM's scene-filter YAML files (navtrain, navtest, navmini, ...) read and applied as NAVSIM applies them.

NAVSIM defines its splits by Hydra configs of `navsim.common.dataclasses.SceneFilter`
(`navsim/planning/script/config/common/train_test_split/scene_filter/*.yaml`, navsim-reference.md 1.4 and 1.6).
Every key of such a file is either honoured or refused here with an error naming it:

- `num_history_frames` / `num_future_frames` must be 4 and 10: every DriveVer stage cuts scenes of 4 history
  frames (the current one included) and 10 future frames at 2 Hz (`scenes.dataclasses.SceneFilter`), so a
  filter cut differently (navhard's 4 / 8) would name windows the stages do not have;
- `frame_interval` (null: non-overlapping windows), `max_scenes`, `log_names` and `tokens` are honoured;
- `has_route: true` is honoured (a window whose current frame has no roadblock ids is dropped); `false` is
  refused, because the stages always drop such scenes (the PDM scorer needs a route);
- NAVSIM v2's synthetic-scene keys (`include_synthetic_scenes`, `synthetic_scene_tokens`, `all_mapping`,
  `reactive_synthetic_initial_tokens`, `non_reactive_synthetic_initial_tokens`) are accepted only when false or
  empty: DriveVer reads no synthetic scenes;
- Hydra's `_target_` (which must name NAVSIM's SceneFilter) and `_convert_` are accepted; any other key is
  refused by name.

`select_scenes` cuts the listed logs exactly as NAVSIM's `filter_scenes` (logs in sorted name order, where NAVSIM
takes the folder's order: only `max_scenes` can see the difference) and records, for every window it looked at,
whether it was kept and why not. Logs and tokens the file lists but the data lacks are counted, not hidden.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from scenes.dataclasses import SceneFilter
from scenes.loader import cut_scenes
from scenes.navsim_io import logs_dir, read_log

NAVSIM_TARGET = "navsim.common.dataclasses.SceneFilter"
CUT_HISTORY, CUT_FUTURE = SceneFilter.num_history_frames, SceneFilter.num_future_frames  # the stages' cut (4, 10)
HYDRA_KEYS = ("_target_", "_convert_")
SYNTHETIC_KEYS = ("include_synthetic_scenes", "synthetic_scene_tokens", "all_mapping",
                  "reactive_synthetic_initial_tokens", "non_reactive_synthetic_initial_tokens")
FILTER_KEYS = ("num_history_frames", "num_future_frames", "frame_interval", "has_route", "max_scenes", "log_names",
               "tokens")
KEPT, NO_ROUTE, NOT_LISTED = "kept", "no route", "not in the filter's tokens"  # why a window is (not) kept


@dataclass(frozen=True)
class NavsimFilterSpec:
    """The honoured content of one NAVSIM scene-filter YAML, with the file's name and sha256."""

    source: Path
    sha256: str
    frame_interval: int | None  # None: non-overlapping windows, as NAVSIM's null
    max_scenes: int | None
    log_names: tuple[str, ...] | None
    tokens: tuple[str, ...] | None

    def scene_filter(self) -> SceneFilter:
        """The same filter as DriveVer's SceneFilter (what scenes.loader.SceneLoader cuts with)."""
        return SceneFilter(frame_interval=self.frame_interval, has_route=True, max_scenes=self.max_scenes,
                           log_names=self.log_names, tokens=self.tokens)

    def rule(self) -> dict:
        """The filter's parameters as a scene-filter file records them (lists by their length)."""
        return {"name": "navsim", "file": self.source.name, "sha256": self.sha256,
                "num_history_frames": CUT_HISTORY, "num_future_frames": CUT_FUTURE,
                "frame_interval": self.frame_interval, "has_route": True, "max_scenes": self.max_scenes,
                "log_names": None if self.log_names is None else len(self.log_names),
                "tokens": None if self.tokens is None else len(self.tokens)}


def read_navsim_filter(path: str | os.PathLike) -> NavsimFilterSpec:
    """Read a NAVSIM scene-filter YAML (yaml safe loader) and check every key (see the module docstring)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"NAVSIM scene-filter file not found: {path}")
    raw = path.read_bytes()
    try:
        doc = yaml.load(raw, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # = yaml.safe_load, in C
    except yaml.YAMLError as e:
        raise ValueError(f"{path} is not valid YAML ({e})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path} is not a NAVSIM scene filter: it holds a {type(doc).__name__}, expected a mapping "
                         f"of SceneFilter keys {FILTER_KEYS}")
    if "defaults" in doc or "data_split" in doc:
        raise ValueError(f"{path} is a NAVSIM train_test_split file (data_split {doc.get('data_split')!r}, defaults "
                         f"{doc.get('defaults')!r}), not a scene filter: pass the file it names under "
                         f"train_test_split/scene_filter/, with --split the data split's folder")
    unknown = [k for k in doc if k not in FILTER_KEYS + HYDRA_KEYS + SYNTHETIC_KEYS]
    if unknown:
        raise ValueError(f"{path}: unsupported key(s) {unknown}; a NAVSIM scene filter has {FILTER_KEYS}, the "
                         f"synthetic-scene keys {SYNTHETIC_KEYS} (false or empty only) and Hydra's {HYDRA_KEYS}")
    target = doc.get("_target_", NAVSIM_TARGET)
    if target != NAVSIM_TARGET:
        raise ValueError(f"{path}: _target_ is {target!r}, expected {NAVSIM_TARGET!r}")
    for key in SYNTHETIC_KEYS:
        if doc.get(key):
            raise ValueError(f"{path}: {key} is {_short(doc[key])}; DriveVer reads no synthetic scenes (NAVSIM v2's "
                             f"two-stage splits): use a filter with {key} false or empty")
    for key, want in (("num_history_frames", CUT_HISTORY), ("num_future_frames", CUT_FUTURE)):
        got = doc.get(key, want)
        if got != want or isinstance(got, bool):
            raise ValueError(f"{path}: {key} is {got!r}; DriveVer's stages cut every scene with {CUT_HISTORY} "
                             f"history frames (the current one included) and {CUT_FUTURE} future frames, so only "
                             f"{key}: {want} names scenes they can use")
    has_route = doc.get("has_route", True)
    if has_route is not True:
        raise ValueError(f"{path}: has_route is {has_route!r}; only true is supported: DriveVer's stages drop every "
                         f"scene whose current frame has no route (the PDM scorer needs one)")
    return NavsimFilterSpec(source=path, sha256=hashlib.sha256(raw).hexdigest(),
                            frame_interval=_positive_or_none(path, doc, "frame_interval"),
                            max_scenes=_positive_or_none(path, doc, "max_scenes"),
                            log_names=_strings_or_none(path, doc, "log_names"),
                            tokens=_strings_or_none(path, doc, "tokens"))


@dataclass(frozen=True)
class NavsimSelection:
    """What a NAVSIM filter keeps of one split's data, and what it lists that the data lacks."""

    spec: NavsimFilterSpec
    logs_dir: Path
    tokens: tuple[str, ...]  # kept scenes, in cut order (sorted logs, then window order)
    scenes: dict  # token -> {"log", "kept", "reason"} for every window looked at
    missing_logs: tuple[str, ...]  # listed in log_names, no log file
    missing_tokens: tuple[str, ...] | None  # listed in tokens, no window of the logs read; None: not checked
    stopped_at_max: bool  # the cut stopped at max_scenes (later logs not read)
    log_sizes: dict  # log name -> file size [bytes] of every listed log present: the data the selection is of

    @property
    def complete(self) -> bool:
        return not self.missing_logs and not self.missing_tokens

    def summary(self) -> str:
        """E.g. "navtest.yaml lists 136 logs and 12146 tokens; 3 logs and 210 tokens are not in DATA/...; 11936 scenes
        kept"."""
        s = self.spec
        listed = " and ".join(p for p in (
            None if s.log_names is None else f"{len(s.log_names)} logs",
            None if s.tokens is None else f"{len(s.tokens)} tokens") if p) or "no logs or tokens (every scene)"
        text = f"{s.source.name} lists {listed}"
        gaps = [f"{len(self.missing_logs)} logs"] if self.missing_logs else []
        if self.missing_tokens:
            gaps.append(f"{len(self.missing_tokens)} tokens")
        unchecked = " (tokens not checked: the cut stopped at max_scenes)" if (
            s.tokens is not None and self.missing_tokens is None) else ""
        if gaps:
            text += f"; {' and '.join(gaps)} are not in {self.logs_dir}{unchecked}"
        elif unchecked:
            text += f"; every listed log is in {self.logs_dir}{unchecked}"
        elif s.log_names is not None or s.tokens is not None:
            text += f"; all are in {self.logs_dir}"
        return text + f"; {len(self.tokens)} scenes kept"


def listed_logs(data_root: str | os.PathLike, split: str, spec: NavsimFilterSpec) -> tuple[Path, dict, tuple]:
    """(logs folder, {name: path} of the listed logs present in sorted order, listed names with no file)."""
    d = logs_dir(data_root, split)
    if not d.is_dir():
        raise FileNotFoundError(f"no NAVSIM logs folder for split {split!r}: {d}")
    present = {p.stem: p for p in sorted(d.glob("*.pkl"))}
    if spec.log_names is None:
        return d, present, ()
    listed = set(spec.log_names)
    return d, {n: p for n, p in present.items() if n in listed}, tuple(sorted(listed - set(present)))


def log_sizes(logs: dict) -> dict:
    """{name: file size} of {name: path}: what a stored selection is checked against before it is reused."""
    return {n: p.stat().st_size for n, p in logs.items()}


def select_scenes(data_root: str | os.PathLike, split: str, spec: NavsimFilterSpec) -> NavsimSelection:
    """Cut the split's logs with the filter, as NAVSIM's `filter_scenes` (and `scenes.loader.SceneLoader`) do."""
    d, logs, missing_logs = listed_logs(data_root, split, spec)
    # every window of the listed logs (route and tokens checked below, to record why a window is dropped)
    every_window = SceneFilter(frame_interval=spec.frame_interval, has_route=False)
    wanted = set(spec.tokens) if spec.tokens is not None else None
    h = CUT_HISTORY
    scenes: dict[str, dict] = {}
    kept: list[str] = []
    stopped = False
    for name, path in logs.items():
        for _, window in cut_scenes(read_log(path), every_window):
            current = window[h - 1]
            token = str(current["token"])
            if len(current["roadblock_ids"]) == 0:
                reason = NO_ROUTE
            elif wanted is not None and token not in wanted:
                reason = NOT_LISTED
            else:
                reason = KEPT
            scenes[token] = {"log": name, "kept": reason == KEPT, "reason": reason}
            if reason == KEPT:
                kept.append(token)
                if spec.max_scenes is not None and len(kept) >= spec.max_scenes:
                    stopped = True
                    break
        if stopped:
            break
    missing_tokens = None
    if wanted is not None and not stopped:
        missing_tokens = tuple(t for t in spec.tokens if t not in scenes)
    return NavsimSelection(spec, d, tuple(kept), scenes, missing_logs, missing_tokens, stopped, log_sizes(logs))


def _positive_or_none(path: Path, doc: dict, key: str) -> int | None:
    v = doc.get(key)
    if v is None:
        return None
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise ValueError(f"{path}: {key} must be a positive integer or null, got {v!r}")
    return v


def _strings_or_none(path: Path, doc: dict, key: str) -> tuple[str, ...] | None:
    v = doc.get(key)
    if v is None:
        return None
    if not isinstance(v, list):
        raise ValueError(f"{path}: {key} must be a list of strings or null, got a {type(v).__name__}")
    bad = [x for x in v if not isinstance(x, str)]
    if bad:
        raise ValueError(f"{path}: {key} holds {len(bad)} non-string entries (e.g. {bad[0]!r}); quote them in the "
                         f"YAML (an unquoted token of digits reads as a number)")
    return tuple(v)


def _short(v) -> str:
    if isinstance(v, (list, tuple, dict)):
        return f"a {type(v).__name__} of {len(v)} entries"
    return repr(v)
