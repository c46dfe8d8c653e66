"""A stage's options dataclass is its command line: one declaration gives the parser and the recorded command.

Each field of a stage's frozen options dataclass is declared with `flag(default, help)` (or `nested(...)` for a
dataclass of a library layer, e.g. `DatasetConfig` or `Parallel`, whose own defaults stay the only ones). From
that:

- `add_arguments(parser, Options)` declares `--field-name` for every field (type, choices, `required` when the
  field has no default, `(default: X)` in the help);
- `from_args(Options, namespace)` builds the options back from the parsed arguments;
- `to_argv(options)` is the inverse: the flags of every field that differs from its default (and every
  required one), so that `drivever NAME *to_argv(o)` runs the same stage (`command_line`).

Types come from the annotations: bool (a switch: `--x` when the default is False, `--no-x` when True), int,
float, str, Path, `X | None`, and `tuple[X, ...]` (several values after the flag, or one comma-separated value
when the flag has a `parse` function that returns the tuple).
"""
from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import Any, Callable

_KEY = "drivever.flag"


@dataclass(frozen=True)
class Flag:
    """How one options field appears on the command line."""

    help: str = ""
    parse: Callable[[str], Any] | None = None  # argparse type (for a tuple field: parses the whole value)
    show: Callable[[Any], str] | None = None  # the inverse of parse, for to_argv (default str)
    name: str | None = None  # the flag (default --field-name; for a switch defaulting to True, --no-field-name)
    metavar: str | None = None
    choices: tuple | None = None
    positional: bool = False  # a positional argument instead of a flag
    cli: bool = True  # False: a Python-only field (e.g. a log callable), absent from the command line
    result: bool = True  # False: the field does not change what the stage writes (progress bars, workers)


def flag(default: Any = MISSING, help: str = "", *, factory: Callable[[], Any] | None = None, **kw) -> Any:
    """A dataclass field with its command-line form (see `Flag`); no default makes a required flag."""
    meta = {_KEY: Flag(help=help, **kw)}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class _Nested:
    flags: dict  # field name of the nested dataclass -> Flag
    skip: tuple[str, ...]  # its fields that are not options (derived values)


def nested(cls: type, default: Any = None, skip: tuple[str, ...] = (), **flags: Flag) -> Any:
    """A field holding a library dataclass `cls` (default `cls()`), whose fields become flags of their own names;
    `flags` gives each its Flag (help, parse...), `skip` names fields that stay at their default."""
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in flags and f.name not in skip]
    unknown = [k for k in flags if k not in {f.name for f in dataclasses.fields(cls)}]
    if missing or unknown:
        raise TypeError(f"nested {cls.__name__}: fields without a Flag {missing}, unknown {unknown}")
    return dataclasses.field(default_factory=(lambda: default) if default is not None else cls,
                             metadata={_KEY: _Nested(flags, tuple(skip))})


def _default(f: dataclasses.Field) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def _spec(f: dataclasses.Field) -> Flag | _Nested:
    spec = f.metadata.get(_KEY)
    if spec is None:
        raise TypeError(f"options field {f.name!r} is not declared with flag() or nested()")
    return spec


@dataclass(frozen=True)
class _Leaf:
    """One command-line option: where it lives (path of field names) and how it parses."""

    path: tuple[str, ...]
    flag: Flag
    kind: type  # bool, int, float, str, Path, or the tuple's item type
    is_tuple: bool
    optional: bool
    default: Any

    @property
    def dest(self) -> str:
        return "__".join(self.path)

    @property
    def option(self) -> str:
        if self.flag.name:
            return self.flag.name
        stem = self.path[-1].replace("_", "-")
        return f"--no-{stem}" if self.kind is bool and self.default is True else f"--{stem}"


def _unwrap(annotation) -> tuple[type, bool, bool]:
    """(item type, is a tuple, may be None) of an annotation."""
    optional = False
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        optional = len(args) < len(typing.get_args(annotation))
        if len(args) != 1:
            raise TypeError(f"unsupported option type {annotation!r}")
        annotation = args[0]
        origin = typing.get_origin(annotation)
    if origin is tuple:
        args = typing.get_args(annotation)
        item = args[0] if args else str
        return item, True, optional
    return annotation, False, optional


def leaves(cls: type, prefix: tuple[str, ...] = (), default: Any = None) -> list[_Leaf]:
    """Every command-line option of an options dataclass, nested ones flattened, in field order."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        spec = _spec(f)
        value = _default(f) if default is None else getattr(default, f.name)
        if isinstance(spec, _Nested):
            sub = hints[f.name]
            for g in dataclasses.fields(sub):
                if g.name in spec.skip:
                    continue
                kind, is_tuple, optional = _unwrap(typing.get_type_hints(sub)[g.name])
                out.append(_Leaf((*prefix, f.name, g.name), spec.flags[g.name], kind, is_tuple, optional,
                                 getattr(value, g.name)))
            continue
        if not spec.cli:
            continue
        kind, is_tuple, optional = _unwrap(hints[f.name])
        out.append(_Leaf((*prefix, f.name), spec, kind, is_tuple, optional, value))
    names = [leaf.option for leaf in out if not leaf.flag.positional]
    if len(set(names)) != len(names):
        raise TypeError(f"{cls.__name__}: duplicate flags {sorted(n for n in names if names.count(n) > 1)}")
    return out


def _show_default(leaf: _Leaf) -> str:
    v = leaf.default
    if leaf.flag.show is not None:
        return leaf.flag.show(v)
    if leaf.is_tuple:
        return ",".join(map(str, v)) if leaf.flag.parse is not None else " ".join(map(str, v))
    return str(v)


def add_arguments(parser: argparse.ArgumentParser, cls: type) -> argparse.ArgumentParser:
    """Declare every option of `cls` on `parser`."""
    for leaf in leaves(cls):
        f = leaf.flag
        text = f.help
        required = leaf.default is MISSING
        shown = not required and leaf.default is not None and leaf.kind is not bool and (
            not leaf.is_tuple or leaf.default)
        if shown and "default" not in text:
            text = f"{text} (default {_show_default(leaf)})".strip()
        kw: dict[str, Any] = {"help": text}
        if leaf.kind is bool and not leaf.is_tuple:
            if leaf.default not in (True, False):
                raise TypeError(f"switch {leaf.dest} needs a default of True or False")
            kw["action"] = "store_false" if leaf.default else "store_true"
        else:
            kw["type"] = f.parse or leaf.kind
            if leaf.is_tuple and f.parse is None:
                kw["nargs"] = "+"
            if f.choices is not None:
                kw["choices"] = f.choices
            if f.metavar is not None:
                kw["metavar"] = f.metavar
            elif f.choices is None and len(leaf.path) > 1:  # a nested field: WORKERS, not PARALLEL__WORKERS
                kw["metavar"] = leaf.path[-1].upper()
        if f.positional:
            parser.add_argument(leaf.dest, **kw)
            continue
        kw["dest"] = leaf.dest
        if required:
            kw["required"] = True
        else:
            kw["default"] = leaf.default
        parser.add_argument(leaf.option, **kw)
    return parser


def _build(cls: type, values: dict[tuple[str, ...], Any], prefix: tuple[str, ...] = ()) -> Any:
    kwargs = {}
    for f in dataclasses.fields(cls):
        path = (*prefix, f.name)
        spec = _spec(f)
        if isinstance(spec, _Nested):
            sub = typing.get_type_hints(cls)[f.name]
            base = _default(f)
            parts = {g.name: values[(*path, g.name)] for g in dataclasses.fields(sub) if (*path, g.name) in values}
            kwargs[f.name] = dataclasses.replace(base, **parts)
        elif path in values:
            kwargs[f.name] = values[path]
    return cls(**kwargs)


def from_args(cls: type, args: argparse.Namespace) -> Any:
    """The options `cls` of parsed arguments (ValueError from the dataclass's own checks)."""
    values = {}
    for leaf in leaves(cls):
        v = getattr(args, leaf.dest)
        values[leaf.path] = tuple(v) if leaf.is_tuple and isinstance(v, list) else v
    return _build(cls, values)


def _value_text(leaf: _Leaf, v: Any) -> list[str]:
    f = leaf.flag
    if f.show is not None:
        return [f.show(v)]
    if leaf.is_tuple:
        items = [str(x) for x in v]
        return [",".join(items)] if f.parse is not None else items
    return [str(v)]


def to_argv(options: Any, relative_to: Path | None = None, results_only: bool = False) -> list[str]:
    """The arguments that rebuild `options`: positionals, then every flag whose value is not its default.

    relative_to: paths under this folder are written relative to it (a run folder's commands run inside it).
    results_only: leave out the flags that do not change what the stage writes (`Flag.result` False)."""
    cls = type(options)
    positional, flags = [], []
    for leaf in leaves(cls):
        if results_only and not leaf.flag.result:
            continue
        v = options
        for name in leaf.path:
            v = getattr(v, name)
        if leaf.default is not MISSING and v == leaf.default:
            continue
        if relative_to is not None:
            v = _relative(v, Path(relative_to))
        if leaf.kind is bool and not leaf.is_tuple:
            flags.append(leaf.option)
            continue
        if v is None:
            raise ValueError(f"{cls.__name__}.{leaf.dest} is None, which {leaf.option} cannot express "
                             f"(its default is {leaf.default!r})")
        text = _value_text(leaf, v)
        if leaf.flag.positional:
            positional += text
        else:
            flags += [leaf.option, *text]
    return positional + flags


def _relative(v: Any, root: Path) -> Any:
    """Paths under `root` relative to it (a str field holding such a path too, e.g. a planner checkpoint)."""
    if isinstance(v, tuple):
        return tuple(_relative(x, root) for x in v)
    if isinstance(v, str) and v.startswith(f"{root}/"):
        return str(_relative(Path(v), root))
    if isinstance(v, Path):
        try:
            return Path(v).relative_to(root) if v.is_absolute() == root.is_absolute() else v
        except ValueError:
            return v
    return v


def given_flags(options: Any, names: tuple[str, ...]) -> list[str]:
    """The flags of the fields `names` (a nested dataclass's fields by their own names) whose value in `options`
    differs from its default: for refusing options that do not apply, e.g. to a planner kind."""
    out = []
    for leaf in leaves(type(options)):
        if leaf.path[-1] not in names:
            continue
        v = options
        for name in leaf.path:
            v = getattr(v, name)
        if leaf.default is MISSING or v != leaf.default:
            out.append(leaf.option)
    return out
