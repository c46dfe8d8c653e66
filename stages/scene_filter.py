"""`drivever scene-filter`: a split's challenging scenes, NAVSIM-style (the rule: scoring/challenging_rule.py; the
filter file and how every split-reading stage resolves `--scene-filter`: scenes/scene_filters.py), or, with
`--from-navsim FILE.yaml`, the scenes a NAVSIM scene-filter YAML keeps (scenes/navsim_scene_filter.py)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from parallel import Parallel
from scenes.scene_filters import RULE_NAMES
from scoring.challenging_rule import ChallengingRule
from stages.argtypes import positive_int
from stages.flags import flag
from stages.parallel_flags import parallel_flags
from stages.stage import Stage


@dataclass(frozen=True)
class SceneFilterOptions:
    """Keep a split's challenging scenes (a NAVSIM-style filtered split): writes DATA/scene_filters/SPLIT/RULE.json.

    With --from-navsim FILE.yaml: the scenes a NAVSIM scene-filter YAML (navtrain, navtest, ...) keeps of the split,
    with the logs and tokens it lists that the data lacks counted."""

    data: Path = flag(help="data root with navsim_logs/ and metric_cache/")
    split: str = flag(help="split name")
    rule: str = flag("challenging", "challenging: drop scenes constant velocity solves and scenes whose human fails",
                     choices=RULE_NAMES)
    cv_max: float = flag(ChallengingRule.cv_max, "drop scenes where constant velocity reaches this PDMS")
    human_min: float = flag(ChallengingRule.human_min, "drop scenes where the human scores below this PDMS")
    out: Path | None = flag(None, "filter file (default DATA/scene_filters/SPLIT/RULE.json, with --from-navsim "
                                  "DATA/scene_filters/SPLIT/navsim-NAME-SHA8.json)")
    from_navsim: Path | None = flag(None, "convert this NAVSIM scene-filter YAML (navtrain.yaml, navtest.yaml, ... of "
                                          "navsim/planning/script/config/common/train_test_split/scene_filter/) into a "
                                          "filter file of the split instead of computing --rule")
    require_all: bool = flag(False, "with --from-navsim: refuse a YAML whose logs or tokens are not all in the data "
                                    "(default: warn with their counts and keep the scenes there are)")
    first_logs: int | None = flag(None, "instead of a rule: every scene of the split's first N logs by name (a fixed "
                                        "subset of logs; default file DATA/scene_filters/SPLIT/first-N-logs.json)",
                                  parse=positive_int)
    parallel: Parallel = parallel_flags()
    quiet: bool = flag(False, "no progress bar", result=False)


def write_filter(data_root: Path, split: str, rule: ChallengingRule, parallel: Parallel, progress: bool,
                 out: Path | None = None) -> tuple[Path, int]:
    """Compute, write (default DATA/scene_filters/SPLIT/RULE.json) and print a split's scene filter; (path, kept)."""
    from scenes.scene_filters import filter_path, write_scene_filter
    from scoring.challenging_rule import compute_scene_filter, format_keep_table

    document = compute_scene_filter(data_root, split, rule, parallel=parallel, progress=progress)
    out = write_scene_filter(out or filter_path(data_root, split, rule.name), document)
    print(format_keep_table(document))
    return out, len(document["tokens"])


def write_navsim_filter(data_root: Path, split: str, yaml_path: Path, require_all: bool,
                        out: Path | None = None) -> tuple[Path, int]:
    """Apply a NAVSIM scene-filter YAML to the split, write (default: where --scene-filter FILE.yaml puts it) and
    print the filter; (path, kept)."""
    from scenes.scene_filters import navsim_filter_document, navsim_filter_path, write_scene_filter

    document = navsim_filter_document(data_root, split, yaml_path, require_complete=require_all)
    out = write_scene_filter(out or navsim_filter_path(data_root, split, document["rule"]), document)
    reasons = ", ".join(f"{k} {v}" for k, v in sorted(document["counts"]["total"].items()))
    print(f"{document['summary']} ({reasons})")
    return out, len(document["tokens"])


def run(options: SceneFilterOptions) -> tuple[Path, int]:
    """Compute (or convert from --from-navsim), write and print the filter; (file, kept scenes)."""
    from scoring.challenging_rule import make_rule

    o = options
    if o.from_navsim is not None and o.first_logs is not None:
        raise ValueError("give one of --from-navsim and --first-logs")
    if o.from_navsim is not None:
        return write_navsim_filter(o.data, o.split, o.from_navsim, o.require_all, o.out)
    if o.first_logs is not None:
        from scenes.scene_filters import first_logs_document, write_scene_filter

        document = first_logs_document(o.data, o.split, o.first_logs)
        out = write_scene_filter(o.out or Path(o.data) / "scene_filters" / o.split / f"first-{o.first_logs}-logs.json",
                                 document)
        print(f"{len(document['tokens'])} of {len(document['scenes'])} scenes of {o.split}: its first "
              f"{o.first_logs} logs")
        return out, len(document["tokens"])
    rule = make_rule(o.rule, cv_max=o.cv_max, human_min=o.human_min)
    return write_filter(o.data, o.split, rule, o.parallel, not o.quiet, o.out)


def main(options: SceneFilterOptions) -> int:
    out, kept = run(options)
    print(f"wrote {out}")
    return 0 if kept else 1


STAGE = Stage("scene-filter", SceneFilterOptions, run, main)
