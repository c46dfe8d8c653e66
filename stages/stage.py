"""A stage: a `drivever` subcommand, its frozen options dataclass (the only home of its defaults) and `run`.

`run(options)` is what a Python caller and the benchmark call; `main(options)` is the command (run, print what a
user needs, return the exit status). The parser and the recorded command line both come from the options
(stages/flags.py), so a recorded command runs as written.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from parallel.threads import reproducible
from stages.flags import add_arguments, from_args, to_argv


@dataclass(frozen=True)
class Stage:
    name: str  # the subcommand
    options: type  # its options dataclass
    run: Callable[[Any], Any]  # run(options) -> result
    main: Callable[[Any], int | None] | None = None  # main(options) -> exit status (default: run, then 0)
    help: str = ""  # one line for `drivever --help` (default: the first line of the options' docstring)

    @property
    def summary(self) -> str:
        return self.help or (self.options.__doc__ or "").strip().split("\n")[0]

    def add_arguments(self, parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
        parser.description = (self.options.__doc__ or self.summary).strip()
        return add_arguments(parser, self.options)

    def parse(self, args: argparse.Namespace) -> Any:
        return from_args(self.options, args)

    def __call__(self, args: argparse.Namespace) -> int:
        options = self.parse(args)
        if self.main is not None:
            return int(self.main(options) or 0)
        self.run(options)
        return 0

    def command_line(self, options: Any, relative_to: Path | None = None, results_only: bool = False) -> list[str]:
        """`drivever NAME ...` that runs this stage with `options` (paths under `relative_to` relative to it;
        `results_only`: without the flags that do not change what it writes, e.g. progress bars and workers)."""
        if type(options) is not self.options:
            raise TypeError(f"{self.name} takes {self.options.__name__}, got {type(options).__name__}")
        prefix = ["drivever", "--reproducible"] if reproducible() else ["drivever"]  # a pinned run's commands too
        return [*prefix, self.name, *to_argv(options, relative_to, results_only)]
