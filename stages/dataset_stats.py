"""`drivever dataset-stats`: the statistics of a verification dataset folder (dataset/stats.py)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class DatasetStatsOptions:
    """Class balance, score histograms, per-command counts, fill rate."""

    dataset: Path = flag(help="dataset folder written by `drivever dataset`", positional=True)
    json: Path | None = flag(None, "also write the statistics as JSON here")


def run(options: DatasetStatsOptions) -> dict:
    """The dataset's statistics (also written to `options.json` when given)."""
    from dataset.stats import dataset_stats
    from scenes.atomic import write_json

    st = dataset_stats(options.dataset)
    if options.json is not None:
        write_json(options.json, st)
    return st


def main(options: DatasetStatsOptions) -> int:
    from dataset.stats import format_stats

    print(format_stats(run(options)))
    if options.json is not None:
        print(f"wrote {options.json}")
    return 0


STAGE = Stage("dataset-stats", DatasetStatsOptions, run, main)
