"""Scene-filter files: which scenes of a split a benchmark keeps, and why (NAVSIM's idea of filtered splits).

A filter is one JSON file per split and rule, `DATA/scene_filters/SPLIT/RULE.json`, written by
`drivever scene-filter` (and by `drivever world` for the split it generates). It records the rule and its
parameters, the kept tokens, and for every scene the numbers the rule used, so a filter can be audited and
re-derived. This module only reads, writes and resolves the files; the rules themselves live in
`scoring.challenging_rule` (they need the scorer, and scenes/ does not import scoring/).

Every command that reads a split takes `--scene-filter SPEC`:
- `auto` (the default): the split's `challenging` filter when its file exists, every scene otherwise;
- `all`: every scene;
- a rule name (`challenging`): that rule's file, which must exist;
- a path to a filter file (`*.json`), which must be for the same split;
- a path to a NAVSIM scene-filter YAML (`*.yaml`, `*.yml`: navtrain, navtest, ... from
  `navsim/planning/script/config/common/train_test_split/scene_filter/`), applied to the split's logs exactly as
  NAVSIM applies it (`scenes.navsim_scene_filter`: every key honoured or refused by name). Its result is written
  once as a filter file, `DATA/scene_filters/SPLIT/navsim-NAME-SHA8.json` (SHA8: the YAML's sha256), which is what
  the stages record and re-read. Logs and tokens the YAML lists but the data lacks (a partial download) are
  counted in a warning and in the file (`missing`); `require_complete=True` (`drivever scene-filter
  --from-navsim FILE.yaml --require-all`) makes them an error.
"""
from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

from scenes.atomic import atomic_open

FILTER_FORMAT = "drivever-scene-filter-1"
RULE_NAMES = ("challenging",)
AUTO, ALL = "auto", "all"
DEFAULT_SPEC = AUTO
SPEC_HELP = ("which scenes of the split to use: auto (the split's challenging filter if `drivever scene-filter` or "
             "`drivever world` wrote one, else every scene; the default), all, challenging, a filter FILE.json, or "
             "a NAVSIM scene-filter FILE.yaml (navtrain.yaml, navtest.yaml, ...)")
NAVSIM_SUFFIXES = (".yaml", ".yml")


def filter_path(data_root: str | os.PathLike, split: str, rule: str) -> Path:
    """Where the filter of `rule` for `split` lives under a data root."""
    return Path(data_root) / "scene_filters" / split / f"{rule}.json"


def write_scene_filter(path: str | os.PathLike, document: dict) -> Path:
    """Validate and write a filter document atomically (NaN scores are written as null)."""
    check_document(document, Path(path))
    text = json.dumps(_nan_to_none(document), indent=1, sort_keys=True, allow_nan=False)
    with atomic_open(path, "w") as f:
        f.write(text + "\n")
    return Path(path)


def filter_by_logs(base: dict, logs: set[str], keep_logs: bool, rule: dict, reason: str,
                   only_base_kept: bool = True) -> dict:
    """A copy of filter document `base` keeping the scenes of `logs` (keep_logs) or of every other log (not
    keep_logs): only those `base` kept, or all of them when not only_base_kept. Scenes dropped for their log get
    `reason`; `rule` (with the base rule and the logs added) becomes the new rule. For held-out-log experiments."""
    doc = json.loads(json.dumps(base))
    for s in doc["scenes"].values():
        log_ok = (s["log"] in logs) == keep_logs
        kept = log_ok and (s["kept"] or not only_base_kept)
        if not log_ok:
            s["reason"] = reason
        elif kept and not s["kept"]:
            s["reason"] = "kept"
        s["kept"] = kept
    doc["tokens"] = sorted(t for t, s in doc["scenes"].items() if s["kept"])
    doc["rule"] = {**rule, "base": base["rule"], "held_out_logs": sorted(logs)}
    return doc


def first_logs_document(data_root: str | os.PathLike, split: str, n_logs: int) -> dict:
    """A filter keeping every scene of the split's first `n_logs` logs (by name): a fixed subset of logs, e.g. for
    a comparison on unfiltered scenes that need not cover a large split."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader

    if not isinstance(n_logs, int) or n_logs < 1:
        raise ValueError(f"n_logs must be an integer >= 1, got {n_logs!r}")
    loader = SceneLoader(data_root, split, SceneFilter(frame_interval=1))
    logs = sorted({loader.log_name(t) for t in loader.tokens})
    if len(logs) < n_logs:
        raise ValueError(f"split {split!r} of {data_root} has {len(logs)} logs with scenes, fewer than {n_logs}")
    chosen = set(logs[:n_logs])
    scenes = {t: {"log": loader.log_name(t), "scenario": loader.scene_name(t) or "unknown",
                  "kept": loader.log_name(t) in chosen,
                  "reason": "kept" if loader.log_name(t) in chosen else f"not among the first {n_logs} logs"}
              for t in loader.tokens}
    return {"format": FILTER_FORMAT, "split": split, "rule": {"name": "first-logs", "logs": n_logs},
            "tokens": [t for t in loader.tokens if scenes[t]["kept"]], "scenes": scenes}


def read_scene_filter(path: str | os.PathLike) -> dict:
    """A filter document, checked for format and consistency (kept tokens = scenes marked kept)."""
    path = Path(path)
    if path.suffix in NAVSIM_SUFFIXES:
        raise ValueError(f"{path} is a NAVSIM scene-filter YAML, not a filter file: pass it as --scene-filter (it is "
                         f"applied to the data and written as a filter file) or convert it with `drivever "
                         f"scene-filter --data DATA --split SPLIT --from-navsim {path}`")
    if not path.is_file():
        raise FileNotFoundError(f"scene filter file not found: {path}")
    try:
        document = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"scene filter {path} is not valid JSON ({e}); rewrite it with `drivever scene-filter`") from e
    check_document(document, path)
    return document


def check_document(document: dict, path: Path) -> None:
    if not isinstance(document, dict) or document.get("format") != FILTER_FORMAT:
        got = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise ValueError(f"{path} is not a scene filter: format {got!r}, expected {FILTER_FORMAT!r}")
    missing = [k for k in ("split", "rule", "tokens", "scenes") if k not in document]
    if missing:
        raise ValueError(f"scene filter {path} lacks {missing}")
    if not isinstance(document["rule"], dict) or "name" not in document["rule"]:
        raise ValueError(f"scene filter {path}: `rule` must be an object with a `name`")
    kept = [t for t, s in document["scenes"].items() if s.get("kept")]
    if sorted(kept) != sorted(document["tokens"]) or len(set(document["tokens"])) != len(document["tokens"]):
        raise ValueError(f"scene filter {path} is inconsistent: {len(document['tokens'])} kept tokens listed, "
                         f"{len(kept)} scenes marked kept")


@dataclass(frozen=True)
class ResolvedFilter:
    """The outcome of a `--scene-filter` spec: a name for reports, the kept tokens (None = every scene)."""

    name: str
    tokens: tuple[str, ...] | None
    path: Path | None = None
    note: str = ""  # e.g. what a NAVSIM YAML lists that the data lacks

    def describe(self) -> str:
        if self.tokens is None:
            return f"scene filter: {self.name} (every scene)"
        note = f"; {self.note}" if self.note else ""
        return f"scene filter: {self.name} ({len(self.tokens)} scenes kept, {self.path}{note})"


def resolve_scene_filter(data_root: str | os.PathLike, split: str, spec: str | None = DEFAULT_SPEC, *,
                         require_complete: bool = False) -> ResolvedFilter:
    """Turn a `--scene-filter` spec into the tokens to keep (see the module docstring).

    require_complete: for a NAVSIM YAML, refuse one whose logs or tokens are not all in the data (else a warning)."""
    spec = DEFAULT_SPEC if spec is None else str(spec)
    if Path(spec).suffix in NAVSIM_SUFFIXES:
        return _from_navsim(data_root, split, Path(spec), require_complete)
    if spec == ALL:
        return ResolvedFilter(ALL, None)
    if spec == AUTO:
        path = filter_path(data_root, split, RULE_NAMES[0])
        if not path.is_file():
            return ResolvedFilter(f"{ALL} (auto: no {path})", None)
        return _from_file(path, split, f"{RULE_NAMES[0]} (auto)")
    if spec in RULE_NAMES:
        path = filter_path(data_root, split, spec)
        if not path.is_file():
            raise FileNotFoundError(f"no {spec!r} scene filter for split {split!r}: {path} is missing; write it with "
                                    f"`drivever scene-filter --data {data_root} --split {split} --rule {spec}`")
        return _from_file(path, split, spec)
    if spec.endswith(".json") or os.sep in spec:
        return _from_file(Path(spec), split, spec)
    raise ValueError(f"--scene-filter {spec!r} is not one of {(AUTO, ALL) + RULE_NAMES}, a filter .json file nor a "
                     f"NAVSIM scene-filter .yaml")


def _from_file(path: Path, split: str, name: str) -> ResolvedFilter:
    document = read_scene_filter(path)
    if document["split"] != split:
        raise ValueError(f"scene filter {path} is for split {document['split']!r}, not {split!r}")
    return ResolvedFilter(name, tuple(document["tokens"]), path)


def navsim_filter_path(data_root: str | os.PathLike, split: str, rule: dict) -> Path:
    """Where the filter file of a NAVSIM YAML lives, from its document's `rule` (file name, sha256):
    scene_filters/SPLIT/navsim-NAME-SHA8.json (SHA8: the YAML's, so another YAML of that name gets its own)."""
    return filter_path(data_root, split, f"navsim-{Path(rule['file']).stem}-{rule['sha256'][:8]}")


def navsim_filter_document(data_root: str | os.PathLike, split: str, yaml_path: str | os.PathLike, *,
                           require_complete: bool) -> dict:
    """A filter document of the scenes a NAVSIM scene-filter YAML keeps of the split (scenes.navsim_scene_filter).

    Its `rule` records the YAML (name, sha256, honoured keys), `scenes` every window looked at with why it was
    dropped, `missing` the listed logs and tokens the data lacks (`summary` says it in words). A gap is an error
    when require_complete, else a warning: a partial download still runs, on the scenes it has."""
    from scenes.navsim_scene_filter import read_navsim_filter

    document = _navsim_document(data_root, split, read_navsim_filter(yaml_path))
    _report_gaps(document, require_complete)
    return document


def _report_gaps(document: dict, require_complete: bool) -> None:
    """Listed logs or tokens missing from the data: an error when require_complete, else a warning."""
    missing = document["missing"]
    if missing["logs"] or missing["tokens"]:
        if require_complete:
            raise ValueError(f"{document['summary']} (every listed log and token is required)")
        warnings.warn(document["summary"], stacklevel=3)


def _navsim_document(data_root, split: str, spec) -> dict:
    from scenes.navsim_scene_filter import KEPT, select_scenes

    sel = select_scenes(data_root, split, spec)
    counts: dict[str, int] = {"scenes": len(sel.scenes)}
    for s in sel.scenes.values():
        key = KEPT if s["kept"] else s["reason"]
        counts[key] = counts.get(key, 0) + 1
    return {"format": FILTER_FORMAT, "split": split, "rule": spec.rule(), "tokens": list(sel.tokens),
            "scenes": sel.scenes, "counts": {"total": counts}, "summary": sel.summary(),
            "missing": {"logs_dir": str(sel.logs_dir), "logs": list(sel.missing_logs),
                        "tokens": None if sel.missing_tokens is None else list(sel.missing_tokens),
                        "stopped_at_max_scenes": sel.stopped_at_max},
            "log_sizes": sel.log_sizes}


def _from_navsim(data_root, split: str, yaml_path: Path, require_complete: bool) -> ResolvedFilter:
    """Apply a NAVSIM YAML and write its filter file (or reuse the one written from it); see the module docstring."""
    from scenes.navsim_scene_filter import listed_logs, log_sizes, read_navsim_filter

    spec = read_navsim_filter(yaml_path)
    path = navsim_filter_path(data_root, split, spec.rule())
    # the same YAML on the same logs (sizes): its stored cut, without reading the logs again
    stored = _stored_selection(path, split, spec, log_sizes(listed_logs(data_root, split, spec)[1]))
    document = stored if stored is not None else _navsim_document(data_root, split, spec)
    _report_gaps(document, require_complete)
    if stored is None:
        try:
            write_scene_filter(path, document)
        except OSError as e:
            raise type(e)(f"cannot write the filter file of {yaml_path} to {path} ({e}); convert it where you can "
                          f"write, `drivever scene-filter --data {data_root} --split {split} --from-navsim {yaml_path} "
                          f"--out FILE.json`, and pass --scene-filter FILE.json") from None
    missing = document["missing"]
    note = document["summary"] if missing["logs"] or missing["tokens"] else ""
    return ResolvedFilter(f"navsim {yaml_path.name}", tuple(document["tokens"]), path, note)


def _stored_selection(path: Path, split: str, spec, sizes: dict) -> dict | None:
    """The filter file at `path` when it was written from this YAML (sha256) on logs of these sizes, else None."""
    if not path.is_file():
        return None
    try:
        document = read_scene_filter(path)
    except ValueError:
        return None
    same = (document["split"] == split and document["rule"].get("sha256") == spec.sha256
            and document.get("log_sizes") == sizes and "missing" in document and "summary" in document)
    return document if same else None


def _nan_to_none(x):
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    return x
