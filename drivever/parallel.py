"""One parallel map over logs for every data stage: local processes (spawn) or tasks on a Ray cluster.

`map_logs(fn, items, keys, parallel)` runs `fn(item)` for every item (one item = one log's work) and returns
the results in input order. The stages write their outputs themselves, atomically, into a shared folder, so a
result here is only a small summary and the backend never changes what is written:

- `local`, workers = 1: in this process (no pickling; the default, as before).
- `local`, workers = K > 1: K spawned worker processes (never fork: the caller may hold torch / ONNX Runtime /
  OpenMP threads, which a forked child would deadlock on). The driver hands each worker one item at a time, so
  when a worker dies it knows which item to run again.
- `ray`: one Ray task per item (`max_retries`, exceptions retried too) on the cluster at `address`
  (`auto`: the running cluster; none: a Ray instance on this machine with `workers` CPUs). Ray is imported only
  here and only for this backend (the optional `cluster` extra).

A ValueError or FileNotFoundError (bad input) is raised as it is, without retries. Any other failed attempt
(exception or a dead worker) is retried up to `max_retries` times; the driver then prints a
summary (done, retried, failed with each error) and raises `TasksFailed` if an item never succeeded, after
every other item has finished, so a rerun resumes with only the failed logs left.

Fault injection (tests): DRIVEVER_FAULT_INJECT=<key>:raise|exit makes the first attempt of the item with that
key raise `InjectedFault` or end its process (`os._exit`). With local workers = 1 the process is the driver
itself, so `exit` simulates an interrupted run.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from typing import Any, Callable, Sequence

from drivever.argtypes import positive_int

BACKENDS = ("local", "ray")
FAULT_ENV = "DRIVEVER_FAULT_INJECT"
FAULT_EXIT_CODE = 17  # exit status of a process ended by an injected `exit` fault
CLUSTER_EXTRA = 'pip install -e ".[cluster]"'


@dataclass(frozen=True)
class Parallel:
    """Where the per-log work runs (the `--backend`, `--workers`, `--ray-address`, `--max-retries` options)."""

    backend: str = "local"
    workers: int = 1  # local: processes; ray without an address: CPUs of the Ray instance started here
    ray_address: str | None = None  # ray: "auto", "HOST:PORT" or "ray://HOST:PORT"; None starts one here
    max_retries: int = 2  # extra attempts of an item after a failed one

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {self.workers!r}")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        if self.ray_address is not None and self.backend != "ray":
            raise ValueError(f"a Ray address ({self.ray_address!r}) needs backend 'ray', got {self.backend!r}")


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
class _InputError:
    """An attempt's ValueError / FileNotFoundError: bad input, the same on every attempt, so never retried; the
    driver raises it unchanged."""

    error: Exception


def _attempt(fn: Callable, item: Any, key: str, attempt: int, fault: tuple[str, str] | None):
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
        return _InputError(e)


def _error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


# ---------------------------------------------------------------------------------------------- local backend


def _worker_loop(conn) -> None:
    """A spawned worker: run (fn, item, key, attempt, fault) messages until None arrives."""
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        try:
            conn.send(("ok", _attempt(*msg)))
        except BaseException as e:  # reported to the driver, which decides on a retry
            conn.send(("error", _error_text(e), traceback.format_exc()))


class _Worker:
    def __init__(self, ctx):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_loop, args=(child,), daemon=True)
        self.proc.start()
        child.close()

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join()
        self.conn.close()


def _local_pool(fn, items, keys, parallel: Parallel, fault, record) -> None:
    ctx = mp.get_context("spawn")
    queue = deque(range(len(items)))
    attempts = [0] * len(items)
    idle: list[_Worker] = []
    busy: dict[_Worker, int] = {}
    try:
        while queue or busy:
            while queue and len(busy) < min(parallel.workers, len(items)):
                w = idle.pop() if idle else _Worker(ctx)
                i = queue.popleft()
                w.conn.send((fn, items[i], keys[i], attempts[i], fault))
                busy[w] = i
            ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy]))
            for w in [w for w in busy if w.conn in ready or w.proc.sentinel in ready]:
                i = busy.pop(w)
                try:
                    status, *payload = w.conn.recv()
                except (EOFError, OSError):
                    w.proc.join(timeout=5)
                    status, payload = "died", [f"worker process exited with code {w.proc.exitcode}"]
                    w.conn.close()
                else:
                    idle.append(w)
                attempts[i] += 1
                if status == "ok":
                    record(i, attempts[i], result=payload[0])
                elif record(i, attempts[i], error=payload[0]):
                    queue.append(i)
    finally:
        for w in idle + list(busy):
            w.stop()


def _in_process(fn, items, keys, parallel: Parallel, fault, record) -> None:
    for i, (item, key) in enumerate(zip(items, keys)):
        attempt = 0
        while True:
            try:
                result = _attempt(fn, item, key, attempt, fault)
            except Exception as e:
                attempt += 1
                if record(i, attempt, error=_error_text(e)):
                    continue
                break
            record(i, attempt + 1, result=result)
            break


# ---------------------------------------------------------------------------------------------- ray backend


def import_ray():
    """The `ray` module, or BackendUnavailable naming the extra to install."""
    try:
        import ray
    except ImportError as e:
        raise BackendUnavailable(f"--backend ray needs Ray, which is not installed ({e}); install the cluster "
                                 f"extra: {CLUSTER_EXTRA}") from None
    return ray


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast, with the address in the message, when nothing listens at HOST:PORT (Ray itself waits long)."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise BackendUnavailable(f"Ray address {address!r} is not 'auto', 'HOST:PORT' or 'ray://HOST:PORT'")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise BackendUnavailable(f"cannot reach the Ray cluster at {address} ({e}); start one with "
                                 f"`ray start --head --port {port}` or pass the head node's address") from None


def _ray_connect(ray, parallel: Parallel) -> None:
    """Connect to the cluster, or start a Ray instance here, unless this process is connected already. The
    connection stays open for the next map of the same command (a dataset build maps twice) and is closed by
    Ray's own exit handler."""
    import logging

    if ray.is_initialized():
        return
    kwargs = dict(include_dashboard=False, logging_level=logging.WARNING, log_to_driver=True)
    if parallel.ray_address is None:
        ray.init(address="local", num_cpus=parallel.workers, **kwargs)
        return
    check_reachable(parallel.ray_address)
    try:
        ray.init(address=parallel.ray_address, **kwargs)
    except ConnectionError as e:
        raise BackendUnavailable(f"cannot connect to the Ray cluster at {parallel.ray_address}: {e}") from None


def _ray_attempt(fn, item, key, counter, fault):
    """Body of one Ray task: count the attempt on the driver's counter actor, then run it."""
    import ray

    attempt = ray.get(counter.begin.remote(key))
    try:
        return _attempt(fn, item, key, attempt, fault)
    except Exception as e:
        ray.get(counter.error.remote(key, _error_text(e)))
        raise


class _AttemptCounter:
    """Ray actor: attempts and errors per key (Ray retries tasks itself, so the driver cannot count them)."""

    def __init__(self):
        self.attempts: dict[str, int] = {}
        self.errors: dict[str, list[str]] = {}

    def begin(self, key: str) -> int:
        n = self.attempts.get(key, 0)
        self.attempts[key] = n + 1
        return n

    def error(self, key: str, text: str) -> None:
        self.errors.setdefault(key, []).append(text)

    def of(self, key: str) -> tuple[int, list[str]]:
        return max(1, self.attempts.get(key, 0)), self.errors.get(key, [])


def _ray_map(fn, items, keys, parallel: Parallel, fault, record) -> None:
    ray = import_ray()
    _ray_connect(ray, parallel)
    counter = ray.remote(num_cpus=0)(_AttemptCounter).remote()
    try:
        pending: list = []
        task = ray.remote(_ray_attempt).options(num_cpus=1, max_retries=parallel.max_retries, retry_exceptions=True)
        fn_ref = ray.put(fn)
        refs = {task.remote(fn_ref, item, key, counter, fault): i for i, (item, key) in enumerate(zip(items, keys))}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                i = refs[ref]
                try:
                    status, payload = "ok", ray.get(ref)
                except Exception as e:  # RayTaskError (the cause inside) or a lost worker / node
                    cause = getattr(e, "cause", None)
                    status, payload = "error", (_error_text(cause) if isinstance(cause, BaseException)
                                                else f"{type(e).__name__}: {str(e).splitlines()[0]}")
                n, raised = ray.get(counter.of.remote(keys[i]))
                failed_attempts = n - (status == "ok")  # the rest died without raising (worker or node lost)
                errs = raised + ["worker process died"] * max(0, failed_attempts - len(raised))
                for k, text in enumerate(errs[: n - 1]):
                    record(i, k + 1, error=text, final=False)
                if status == "ok":
                    record(i, n, result=payload)
                else:
                    record(i, n, error=payload, final=True)
    finally:
        for ref in pending:  # only left when the driver stops early (bad input, interrupt)
            ray.cancel(ref)
        ray.kill(counter)


# ---------------------------------------------------------------------------------------------- the map


def map_logs(fn: Callable[[Any], Any], items: Sequence, keys: Sequence[str], parallel: Parallel = Parallel(), *,
             desc: str = "logs", unit: str = "log", weights: Sequence[int] | None = None, progress: bool = True,
             on_result: Callable[[int, Any], None] | None = None) -> list:
    """[fn(item) for item in items] on the chosen backend, in input order, with retries and a progress bar.

    Args:
        fn: a module-level function (it is pickled by reference to other processes).
        keys: one name per item (its log name): fault injection, the summary and the errors use it.
        weights: progress-bar units per item (e.g. its scene count); 1 each by default.
        on_result: called in the driver as (index, result) when an item finishes, in completion order.
    Raises:
        TasksFailed: some items failed every attempt (the others completed; the summary names the errors).
    """
    from tqdm import tqdm

    items, keys = list(items), [str(k) for k in keys]
    if len(keys) != len(items):
        raise ValueError(f"map_logs needs one key per item, got {len(keys)} keys for {len(items)} items")
    if len(set(keys)) != len(keys):
        raise ValueError("map_logs needs distinct keys (one per log)")
    weights = [1] * len(items) if weights is None else [int(w) for w in weights]
    fault = fault_from_env()
    outcome = Outcome(desc=desc, results=[None] * len(items))
    bar = tqdm(total=sum(weights), desc=desc, unit=unit, disable=not progress)

    def record(i: int, attempt: int, result=None, error: str | None = None, final: bool | None = None) -> bool:
        """Note one attempt's end; True when a failed item is to be tried again."""
        key = keys[i]
        outcome.attempts[key] = max(outcome.attempts.get(key, 0), attempt)
        if isinstance(result, _InputError):
            raise result.error
        if error is None:
            outcome.results[i] = result
            bar.update(weights[i])
            if on_result is not None:
                on_result(i, result)
            return False
        outcome.errors.setdefault(key, []).append(error)
        retry = attempt <= parallel.max_retries if final is None else not final
        if not retry:
            outcome.failed[key] = error
            bar.update(weights[i])
        return retry

    t0 = time.perf_counter()
    try:
        if not items:
            pass
        elif parallel.backend == "ray":
            _ray_map(fn, items, keys, parallel, fault, record)
        elif parallel.workers > 1 and len(items) > 1:
            _local_pool(fn, items, keys, parallel, fault, record)
        else:
            _in_process(fn, items, keys, parallel, fault, record)
    finally:
        bar.close()
    outcome.seconds = time.perf_counter() - t0
    if outcome.failed:
        raise TasksFailed(outcome)
    if progress or outcome.retried:
        print(outcome.summary_text(), file=sys.stderr)
    return outcome.results


# ---------------------------------------------------------------------------------------------- command line


def add_parallel_arguments(p: argparse.ArgumentParser, workers_default: int = 1) -> argparse.ArgumentParser:
    """--workers, --backend, --ray-address, --max-retries: the same four options on every data stage."""
    g = p.add_argument_group("parallel execution (one task per log)")
    g.add_argument("--workers", type=positive_int, default=workers_default,
                   help=f"local: worker processes; ray without --ray-address: CPUs of the Ray instance started "
                        f"here (default {workers_default})")
    g.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local: processes on this machine (default); ray: Ray tasks (needs the cluster extra)")
    g.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="with --backend ray: the cluster's head, HOST:PORT or 'auto' (the cluster running here; "
                        "default: start a single-machine Ray instance)")
    g.add_argument("--max-retries", type=int, default=Parallel.max_retries,
                   help=f"extra attempts of a log whose task failed or whose worker died (default "
                        f"{Parallel.max_retries})")
    return p


def parallel_from_args(args: argparse.Namespace) -> Parallel:
    """The Parallel of parsed `add_parallel_arguments` options (ValueError on a bad combination)."""
    return Parallel(backend=args.backend, workers=args.workers, ray_address=args.ray_address,
                    max_retries=args.max_retries)
