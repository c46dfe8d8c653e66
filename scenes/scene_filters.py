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
- a path to a filter file (`*.json`), which must be for the same split.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from scenes.atomic import atomic_open

FILTER_FORMAT = "drivever-scene-filter-1"
RULE_NAMES = ("challenging",)
AUTO, ALL = "auto", "all"
DEFAULT_SPEC = AUTO
SPEC_HELP = ("which scenes of the split to use: auto (the split's challenging filter if `drivever scene-filter` or "
             "`drivever world` wrote one, else every scene; the default), all, challenging, or a filter FILE.json")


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


def read_scene_filter(path: str | os.PathLike) -> dict:
    """A filter document, checked for format and consistency (kept tokens = scenes marked kept)."""
    path = Path(path)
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

    def describe(self) -> str:
        if self.tokens is None:
            return f"scene filter: {self.name} (every scene)"
        return f"scene filter: {self.name} ({len(self.tokens)} scenes kept, {self.path})"


def resolve_scene_filter(data_root: str | os.PathLike, split: str, spec: str | None = DEFAULT_SPEC) -> ResolvedFilter:
    """Turn a `--scene-filter` spec into the tokens to keep (see the module docstring)."""
    spec = DEFAULT_SPEC if spec is None else str(spec)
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
    raise ValueError(f"--scene-filter {spec!r} is not one of {(AUTO, ALL) + RULE_NAMES} nor a filter .json file")


def _from_file(path: Path, split: str, name: str) -> ResolvedFilter:
    document = read_scene_filter(path)
    if document["split"] != split:
        raise ValueError(f"scene filter {path} is for split {document['split']!r}, not {split!r}")
    return ResolvedFilter(name, tuple(document["tokens"]), path)


def _nan_to_none(x):
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    return x
