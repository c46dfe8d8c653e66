"""`drivever parity`: score golden scenes of the official NAVSIM code (or a real NAVSIM metric cache) and compare
with the official results, case by case (scoring/parity.py)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class ParityOptions:
    """Score golden scenes from the official NAVSIM code and compare, case by case."""

    golden: tuple[Path, ...] = flag((), "golden folder(s), e.g. ../shared/golden/pdms-v1.1")
    golden_states: bool = flag(False, "with --golden: score the official simulated states instead of our "
                                      "simulator's (checks the metrics alone)")
    cache: Path | None = flag(None, "a NAVSIM v1.1 metric cache folder to score (read in place, nothing written)")
    plans: Path | None = flag(None, "with --cache: candidates .npz (`tokens`, `trajectories` (S, N, 8, 3), "
                                    "optional `names`)")
    official: tuple[str, ...] = flag((), "with --cache: official run_pdm_score CSVs, one per candidate: "
                                         "scores_<NAME>.csv or NAME=FILE")
    out: Path | None = flag(None, "write the Markdown parity report here")


def run(options: ParityOptions):
    """The ParityReport (`.ok`, `.to_text()`, `.to_markdown()`); also written to `options.out` when given, headed
    by the command line of these options."""
    from scenes.atomic import atomic_write_bytes
    from scoring.parity import ParityReport, run_cache_parity, run_parity

    o = options
    if not o.golden and not o.cache:
        raise ValueError("give --golden DIR..., or --cache DIR --plans FILE --official CSV...")
    if o.cache and not (o.plans and o.official):
        raise ValueError("--cache needs --plans (the candidates) and --official (the official score CSVs)")
    report = run_parity(*o.golden, use_golden_states=o.golden_states) if o.golden else ParityReport()
    if o.cache:
        report = run_cache_parity(o.cache, o.plans, list(o.official), report)
    if o.out:
        from evaluation.results_writer import code_revision

        text = report.to_markdown(command=" ".join(STAGE.command_line(o)), revision=code_revision(ignore=(o.out,)))
        atomic_write_bytes(o.out, text.encode())
    return report


def main(options: ParityOptions) -> int:
    """Exit status 1 on any disagreement."""
    report = run(options)
    print(report.to_text())
    if options.out:
        print(f"wrote {options.out}")
    return 0 if report.ok else 1


STAGE = Stage("parity", ParityOptions, run, main)
