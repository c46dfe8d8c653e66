"""Options dataclasses as command lines (stages/flags.py): every stage's parser and recorded command agree with
its options, so `drivever NAME *to_argv(o)` rebuilds exactly `o`."""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import pytest

from drivever.cli import STAGE_MODULES, build_parser, commands
from parallel import Parallel
from stages.flags import MISSING, flag, from_args, leaves, to_argv
from stages.parallel_flags import parallel_flags
from stages.stage import Stage


@dataclass(frozen=True)
class _Example:
    """An example stage."""

    out: Path = flag(help="where")
    n: int = flag(3, "how many")
    ratio: float = flag(0.5, "a fraction")
    name: str | None = flag(None, "optional")
    sizes: tuple[int, ...] = flag((1, 16), "several values")
    ids: tuple[int, ...] = flag((2,), "comma list", parse=lambda t: tuple(int(v) for v in t.split(",")))
    fast: bool = flag(False, "a switch")
    write: bool = flag(True, "a switch on by default")
    mode: str = flag("a", "one of two", choices=("a", "b"))
    parallel: Parallel = parallel_flags(workers=2)
    log: object = flag(print, cli=False)


EXAMPLE = Stage("example", _Example, lambda o: o)


def _parse(stage: Stage, argv: list[str]):
    p = stage.add_arguments(argparse.ArgumentParser())
    return stage.parse(p.parse_args(argv))


def test_defaults_and_flags_come_from_the_dataclass():
    o = _parse(EXAMPLE, ["--out", "x"])
    assert o == _Example(out=Path("x"))
    assert o.parallel == Parallel(workers=2)
    assert to_argv(o) == ["--out", "x"]  # only what differs from the defaults


def test_every_kind_of_field_round_trips():
    o = _Example(out=Path("/r/a"), n=4, ratio=0.25, name="z", sizes=(64, 256), ids=(1, 2), fast=True, write=False,
                 mode="b", parallel=Parallel(backend="ray", workers=3, ray_address="auto", max_retries=0))
    argv = to_argv(o)
    assert argv == ["--out", "/r/a", "--n", "4", "--ratio", "0.25", "--name", "z", "--sizes", "64", "256",
                    "--ids", "1,2", "--fast", "--no-write", "--mode", "b", "--backend", "ray", "--workers", "3",
                    "--ray-address", "auto", "--max-retries", "0"]
    assert _parse(EXAMPLE, argv) == o


def test_paths_under_a_run_folder_are_recorded_relative_to_it():
    assert to_argv(_Example(out=Path("/run/data/x")), relative_to=Path("/run")) == ["--out", "data/x"]
    assert to_argv(_Example(out=Path("/elsewhere")), relative_to=Path("/run")) == ["--out", "/elsewhere"]


def test_a_missing_required_flag_and_a_bad_choice_are_refused(capsys):
    with pytest.raises(SystemExit):
        _parse(EXAMPLE, [])
    assert "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parse(EXAMPLE, ["--out", "x", "--mode", "c"])


def test_help_names_the_defaults():
    text = EXAMPLE.add_arguments(argparse.ArgumentParser()).format_help()
    assert "how many (default 3)" in " ".join(text.split())
    assert "--no-write" in text and "--workers" in text and "--log" not in text


# stages whose options need one of several optional flags (their own check): the fields that complete them
ONE_OF = {"export": {"checkpoint": Path("V.pt")}, "profile": {"onnx": Path("o")}}


def _required_filled(stage: Stage):
    """The stage's options with its required fields filled by type (the rest at their defaults)."""
    values = {}
    for leaf in leaves(stage.options):
        if leaf.default is MISSING:
            v = leaf.flag.choices[0] if leaf.flag.choices else {Path: Path("p"), str: "s", int: 1, float: 1.0}[leaf.kind]
            values[leaf.path] = (v,) if leaf.is_tuple else v
    kwargs = {path[0]: v for path, v in values.items()}
    return stage.options(**kwargs, **ONE_OF.get(stage.name, {}))


@pytest.mark.parametrize("module", STAGE_MODULES)
def test_each_stage_recorded_command_rebuilds_its_options(module):
    stage = next(c for c in commands() if isinstance(c, Stage) and c.name == module.replace("_", "-"))
    o = _required_filled(stage)
    argv = stage.command_line(o)
    assert argv[:2] == ["drivever", stage.name]
    args = build_parser().parse_args(argv[1:])
    assert args.func.parse(args) == o
    assert dataclasses.is_dataclass(o) and type(o).__dataclass_params__.frozen
