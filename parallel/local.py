"""The local backend: the items in this process (workers = 1) or in spawned worker processes, one item at a time
each, so that the driver knows which item to run again when a worker dies. The workers end with the driver,
whatever ends it (parallel/lifetime.py); they are not daemonic, so a worker may run a map of its own."""
from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from collections import deque
from multiprocessing.connection import wait

from parallel.core import Parallel, error_text, run_attempt
from parallel.lifetime import exit_with_parent

STOP_WAIT_S = 5.0  # how long a stopped worker may take to exit before it is terminated


def _worker_loop(conn, parent_pid: int) -> None:
    """A spawned worker: run (fn, item, key, attempt, fault) messages until None arrives or the driver is gone."""
    exit_with_parent(parent_pid)
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        try:
            conn.send(("ok", run_attempt(*msg)))
        except Exception as e:  # reported to the driver, which decides on a retry; SystemExit ends the worker
            conn.send(("error", error_text(e), traceback.format_exc()))


class _Worker:
    def __init__(self, ctx):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_loop, args=(child, os.getpid()))
        self.proc.start()
        child.close()

    def stop(self, now: bool = False) -> None:
        """Ask the worker to exit after its item (`now`: SIGTERM at once, which ends the item), then reap it."""
        if now:
            self.proc.terminate()
        else:
            try:
                self.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        self.proc.join(timeout=STOP_WAIT_S)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self.conn.close()


def local_pool(fn, items, keys, parallel: Parallel, fault, record) -> None:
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
    except BaseException:  # interrupted (Ctrl-C, SIGTERM) or bad input: the items in flight end now
        for w in list(busy):
            w.stop(now=True)
        busy.clear()
        raise
    finally:
        for w in idle + list(busy):
            w.stop()


def in_process(fn, items, keys, parallel: Parallel, fault, record) -> None:
    for i, (item, key) in enumerate(zip(items, keys)):
        attempt = 0
        while True:
            try:
                result = run_attempt(fn, item, key, attempt, fault)
            except Exception as e:
                attempt += 1
                if record(i, attempt, error=error_text(e)):
                    continue
                break
            record(i, attempt + 1, result=result)
            break

