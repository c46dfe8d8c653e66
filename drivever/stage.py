"""How a stage becomes a `drivever` subcommand: one `Command` per stage, registered the same way for all.

A stage is an importable function taking one frozen options dataclass (`run(options)`); its command only parses
arguments into that dataclass. Parser defaults are read from the dataclass (`default=Options.field`), so a Python
caller and the command line get the same stage. Fields are filled from the parsed arguments by name; a field
named `parallel` is filled from the shared `--workers/--backend/--ray-address/--max-retries` options.
"""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from parallel import parallel_from_args


def options_from_args(cls: type, args: argparse.Namespace) -> Any:
    """An instance of the options dataclass `cls` whose fields are the parsed arguments of the same name."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    values = {}
    for f in dataclasses.fields(cls):
        if f.name == "parallel" and hasattr(args, "workers"):
            values[f.name] = parallel_from_args(args)
        elif hasattr(args, f.name):
            values[f.name] = getattr(args, f.name)
    return cls(**values)


@dataclass(frozen=True)
class Command:
    """One subcommand: `add_arguments(parser)` declares it, `options` is its dataclass, `run(options)` is the stage.

    `to_options(args)` replaces `options_from_args` where a field is not a plain copy of one argument; `run` returns
    the exit status (None = 0). The modules defining commands import their stage lazily inside `run`, so building
    the parser stays fast.
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], Any]
    options: type
    run: Callable[[Any], int | None]
    to_options: Callable[[argparse.Namespace], Any] | None = None

    def parse(self, args: argparse.Namespace) -> Any:
        return self.to_options(args) if self.to_options is not None else options_from_args(self.options, args)

    def __call__(self, args: argparse.Namespace) -> int:
        return int(self.run(self.parse(args)) or 0)
