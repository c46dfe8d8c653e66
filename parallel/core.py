"""Where per-log work runs (`Parallel`), what a map did (`Outcome`), its errors, and one attempt of one item.

Shared by the local and the Ray backend (parallel/local.py, parallel/ray_backend.py) and the map itself
(parallel/mapping.py).
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from typing import Any, Callable

BACKENDS = ("local", "ray")
FAULT_ENV = "DRIVEVER_FAULT_INJECT"
FAULT_EXIT_CODE = 17  # exit status of a process ended by an injected `exit` fault
CLUSTER_EXTRA = 'pip install -e ".[cluster]"'


@dataclass(frozen=True)
class Parallel:
    """Where the per-log work runs (the `--backend`, `--workers`, `--ray-address`, `--max-retries`,
    `--ray-dashboard` options)."""

    backend: str = "local"
    workers: int = 1  # local: processes; ray without an address: CPUs of the Ray instance started here
    ray_address: str | None = None  # ray: "auto", "HOST:PORT" or "ray://HOST:PORT"; None starts one here
    max_retries: int = 2  # extra attempts of an item after a failed one
    ray_dashboard: bool = False  # the Ray instance started here also serves its dashboard (on 127.0.0.1)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {self.workers!r}")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        if self.ray_address is not None and self.backend != "ray":
            raise ValueError(f"a Ray address ({self.ray_address!r}) needs backend 'ray', got {self.backend!r}")
        if self.ray_dashboard and (self.backend != "ray" or self.ray_address is not None):
            raise ValueError("ray_dashboard is for the Ray instance started here (backend 'ray', no ray_address; a "
                             f"cluster's dashboard is its head's `ray start --include-dashboard`), got backend "
                             f"{self.backend!r}, ray_address {self.ray_address!r}")


class InjectedFault(RuntimeError):
    """Raised by the first attempt of the item named in DRIVEVER_FAULT_INJECT (tests of the retries)."""


class BackendUnavailable(ValueError):
    """The asked-for backend cannot run here: Ray not installed, or its cluster not reachable."""


class TasksFailed(RuntimeError):
    """Some items failed every attempt; `outcome` holds the errors. The other items' outputs are written."""

    def __init__(self, outcome: "Outcome"):
        self.outcome = outcome
        super().__init__(outcome.summary_text())


@dataclass
class Outcome:
    """What a map did: results in input order (None where failed), retries and failures by key."""

    desc: str
    results: list
    attempts: dict[str, int] = field(default_factory=dict)
    errors: dict[str, list[str]] = field(default_factory=dict)  # every failed attempt's error, by key
    failed: dict[str, str] = field(default_factory=dict)  # key -> last error, items that never succeeded
    seconds: float = 0.0

    @property
    def retried(self) -> dict[str, int]:
        return {k: n - 1 for k, n in self.attempts.items() if n > 1}

    def summary_text(self) -> str:
        done = len(self.results) - len(self.failed)
        lines = [f"{self.desc}: {done} done, {len(self.retried)} retried, {len(self.failed)} failed "
                 f"({self.seconds:.1f} s)"]
        for k, n in sorted(self.retried.items()):
            if k not in self.failed:
                lines.append(f"  retried {k} ({n}x): {self.errors.get(k, ['?'])[-1]}")
        for k, e in sorted(self.failed.items()):
            lines.append(f"  FAILED {k}: {e}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- fault injection


def fault_from_env() -> tuple[str, str] | None:
    """(key, "raise"|"exit") from DRIVEVER_FAULT_INJECT, or None when it is unset."""
    spec = os.environ.get(FAULT_ENV, "").strip()
    if not spec:
        return None
    key, sep, kind = spec.rpartition(":")
    if not sep or not key or kind not in ("raise", "exit"):
        raise ValueError(f"{FAULT_ENV}={spec!r} is not '<log name>:raise' or '<log name>:exit'")
    return key, kind


@dataclass(frozen=True)
class InputError:
    """An attempt's ValueError / FileNotFoundError: bad input, the same on every attempt, so never retried; the
    driver raises it unchanged."""

    error: Exception


def run_attempt(fn: Callable, item: Any, key: str, attempt: int, fault: tuple[str, str] | None):
    """Run one attempt of one item (in whatever process the backend chose)."""
    if fault is not None and attempt == 0 and fault[0] == key:
        if fault[1] == "exit":
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(FAULT_EXIT_CODE)
        raise InjectedFault(f"injected fault in the first attempt of {key} ({FAULT_ENV})")
    try:
        return fn(item)
    except (ValueError, FileNotFoundError) as e:
        return InputError(e)


def error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"
