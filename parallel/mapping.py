"""`map_logs`: [fn(item) for item in items] on the chosen backend, in input order, with retries and a progress bar
(the package docstring, parallel/__init__.py, says how each backend runs)."""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, Sequence

from parallel.core import InputError, Outcome, Parallel, TasksFailed, fault_from_env
from parallel.lifetime import sigterm_as_exit
from parallel.local import in_process, local_pool
from parallel.ray_backend import ray_map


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
        if isinstance(result, InputError):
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
        elif parallel.backend == "ray":  # Ray handles SIGTERM in the driver itself (it ends the job's tasks)
            ray_map(fn, items, keys, parallel, fault, record)
        else:
            with sigterm_as_exit():  # SIGTERM unwinds like Ctrl-C: workers stopped, temp files removed
                if parallel.workers > 1 and len(items) > 1:
                    local_pool(fn, items, keys, parallel, fault, record)
                else:
                    in_process(fn, items, keys, parallel, fault, record)
    finally:
        bar.close()
    outcome.seconds = time.perf_counter() - t0
    if outcome.failed:
        raise TasksFailed(outcome)
    if progress or outcome.retried:
        print(outcome.summary_text(), file=sys.stderr)
    return outcome.results
