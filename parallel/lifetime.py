"""A map's processes end with its driver, whatever ends it, and remove their temp files on the way.

- A local worker (parallel/local.py) calls `exit_with_parent` first: SIGTERM then raises SystemExit, so the
  atomic writers' cleanup runs (scenes/atomic.py removes the temp file of an unfinished write) and nothing
  half-written is left; the kernel sends it SIGTERM when its parent dies, even by SIGKILL (Linux
  PR_SET_PDEATHSIG; elsewhere a thread that watches the parent pid); and it ignores SIGINT: Ctrl-C reaches the
  whole process group, and the driver, not each worker, decides what happens to the work. A worker that runs a
  map itself (a stage inside a stage) is the driver of its own workers, so a whole tree of pools unwinds.
- The driver runs a map inside `sigterm_as_exit`: SIGTERM (a job scheduler's stop) raises SystemExit(143) as
  Ctrl-C raises KeyboardInterrupt, so the backend stops its workers or cancels its Ray tasks, and an
  in-process item removes its temp file, before the process ends.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from typing import Iterator

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_POLL_S = 0.5  # how often the fallback watcher looks at the parent pid


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def exit_with_parent(parent_pid: int) -> None:
    """Make this process (a worker spawned by `parent_pid`) end when its parent ends (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    if not _parent_death_signal(signal.SIGTERM):
        threading.Thread(target=watch_parent, args=(parent_pid,), daemon=True, name="watch-parent").start()
    if os.getppid() != parent_pid:  # the parent died before the kernel was asked to tell
        raise SystemExit(128 + signal.SIGTERM)


def _parent_death_signal(sig: int) -> bool:
    """Ask the kernel to send `sig` to this process when its parent dies; False where it cannot (not Linux)."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0


def watch_parent(parent_pid: int) -> None:
    """Send this process SIGTERM once its parent is gone (then the process is re-parented, so getppid changes)."""
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)


@contextmanager
def sigterm_as_exit() -> Iterator[None]:
    """While the block runs, SIGTERM raises SystemExit(143) here; only in the main thread and only where SIGTERM
    still has its default action (a handler of the caller's, or a worker's own, stays)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
