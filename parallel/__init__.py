"""One parallel map over logs for every data stage: local processes (spawn) or tasks on a Ray cluster.

`map_logs(fn, items, keys, parallel)` runs `fn(item)` for every item (one item = one log's work) and returns
the results in input order. The stages write their outputs themselves, atomically, into a shared folder, so a
result here is only a small summary and the backend never changes what is written:

- `local`, workers = 1: in this process (no pickling; the default, as before).
- `local`, workers = K > 1: K spawned worker processes (never fork: the caller may hold torch / ONNX Runtime /
  OpenMP threads, which a forked child would deadlock on). The driver hands each worker one item at a time, so
  when a worker dies it knows which item to run again.
- `ray`: one Ray task per item (`max_retries`, exceptions retried too) on the cluster at `address`
  (`auto`: the running cluster; none: a Ray instance on this machine with `workers` CPUs, listening on 127.0.0.1
  only, its dashboard off unless `ray_dashboard`). Ray is imported only here and only for this backend (the
  optional `cluster` extra).

Whatever stops the driver (Ctrl-C, SIGTERM, SIGKILL), the local workers end with it and remove the temp file of
the write they were in (parallel/lifetime.py); Ray ends the tasks of a driver that is gone.

A ValueError or FileNotFoundError (bad input) is raised as it is, without retries. Any other failed attempt
(exception or a dead worker) is retried up to `max_retries` times; the driver then prints a
summary (done, retried, failed with each error) and raises `TasksFailed` if an item never succeeded, after
every other item has finished, so a rerun resumes with only the failed logs left.

Fault injection (tests): DRIVEVER_FAULT_INJECT=<key>:raise|exit makes the first attempt of the item with that
key raise `InjectedFault` or end its process (`os._exit`). With local workers = 1 the process is the driver
itself, so `exit` simulates an interrupted run.
"""
from parallel.core import (BACKENDS, FAULT_ENV, FAULT_EXIT_CODE, BackendUnavailable, InjectedFault, Outcome, Parallel,
                           TasksFailed)
from parallel.mapping import map_logs

__all__ = ["BACKENDS", "FAULT_ENV", "FAULT_EXIT_CODE", "BackendUnavailable", "InjectedFault", "Outcome", "Parallel",
           "TasksFailed", "map_logs"]
