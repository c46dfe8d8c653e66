"""Torch intra-op threads that follow the machine's load: one thread per core the other processes leave idle.

Why: torch defaults to one thread per core, and each parallel region waits for its slowest thread. On 2 shared
cores with one other busy process a 2-thread mini-drivor epoch was seen to take 90-108 s instead of ~12 s, because
one of the two threads keeps losing its core; a single thread then runs at about single-core speed. Measured with
`perf/train_threads.py` (README, "Threads on a busy machine").

In the training stages `--threads 0` (auto, their default) picks max(1, cores - busy), where `busy` is the
number of cores other processes used (this machine's busy CPU time from /proc/stat minus this process's own CPU
time), and re-picks it every few seconds, so a run speeds back up when the other job ends. `--threads N` fixes N.
Without /proc/stat (not Linux) auto keeps torch's default. The thread count changes the last bits of a trained
model (torch's reductions split by thread), so a checkpoint is bit-reproducible on one machine only with a fixed
`--threads N`. The inference stages (plan, cache-tokens) stay deterministic: 0 there means one thread per core,
shared out among the local workers (`fixed_threads`).

Under `drivever --reproducible` (REPRODUCIBLE_ENV set, drivever/reproducible.py) 0 means REPRODUCIBLE_CORES cores
on every machine, never the load or the machine's core count: the same bytes need the same reduction splits.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

AUTO = 0
REPRODUCIBLE_ENV = "DRIVEVER_REPRODUCIBLE"  # "1": the ISA and thread counts are pinned (drivever/reproducible.py)
REPRODUCIBLE_CORES = 2  # what 0 (auto) means then, on every machine: the smallest machine the project supports
PROC_STAT = Path("/proc/stat")
SAMPLE_S = 0.25  # the first measurement's window
RECHECK_S = 5.0  # re-pick at most this often during training


def reproducible() -> bool:
    """True under `drivever --reproducible`: thread counts must not depend on the machine or its load."""
    return os.environ.get(REPRODUCIBLE_ENV) == "1"


def fixed_threads(threads: int, workers: int = 1, cores: int | None = None) -> int:
    """`threads`, or for 0 one thread per core shared among `workers` processes (>= 1); reproducible: per
    REPRODUCIBLE_CORES cores."""
    check_threads(threads)
    if reproducible():
        cores = REPRODUCIBLE_CORES
    return threads or max(1, (cores or os.cpu_count() or 1) // max(1, workers))


def check_threads(threads: int) -> None:
    """ValueError unless `threads` is an int >= 0 (0 = auto)."""
    if not isinstance(threads, int) or isinstance(threads, bool) or threads < 0:
        raise ValueError(f"threads must be an integer >= 0 (0 = auto), got {threads!r}")


def _busy_ticks(stat: Path = PROC_STAT) -> tuple[float, float] | None:
    """(busy, total) clock ticks of all CPUs since boot, or None when /proc/stat cannot be read."""
    try:
        first = stat.read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if not first or first[0] != "cpu":
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (float(x) for x in first[1:9])
    busy = user + nice + system + irq + softirq + steal  # guest time is already inside user
    return busy, busy + idle + iowait


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def idle_threads(cores: int, others_busy: float) -> int:
    """The thread count for `cores` cores of which other processes keep `others_busy` busy (rounded), >= 1."""
    return max(1, min(cores, cores - int(others_busy + 0.5)))


class ThreadGovernor:
    """Sets torch's intra-op thread count now and, if `threads` is auto, again whenever `tick()` finds the other
    processes' load changed (at most every RECHECK_S seconds)."""

    def __init__(self, threads: int = AUTO, cores: int | None = None, log=None, stat: Path = PROC_STAT):
        check_threads(threads)
        self.fixed = threads or (REPRODUCIBLE_CORES if reproducible() else None)
        self.cores = cores or os.cpu_count() or 1
        self.log = log
        self.stat = stat
        self.others_busy: float | None = None
        self._mark = self._sample()
        if self.fixed is None and self._mark is not None:
            time.sleep(SAMPLE_S)
            self._update()
        self.threads = self.fixed or (self._pick() if self.others_busy is not None else None)
        self._apply(initial=True)

    def _sample(self) -> tuple[float, float, float, float] | None:
        ticks = _busy_ticks(self.stat)
        return None if ticks is None else (*ticks, _own_cpu_s(), time.monotonic())

    def _update(self) -> None:
        now = self._sample()
        if now is None or self._mark is None:
            return
        d_busy, d_total, d_own, d_wall = (a - b for a, b in zip(now, self._mark))
        if d_total <= 0 or d_wall <= 0:
            return
        all_busy = self.cores * d_busy / d_total  # cores busy on average over the window
        self.others_busy = max(0.0, all_busy - d_own / d_wall)
        self._mark = now

    def _pick(self) -> int:
        return idle_threads(self.cores, self.others_busy)

    def _apply(self, initial: bool = False) -> None:
        import torch

        if self.threads is None:  # auto without /proc/stat: torch's default
            return
        if initial or torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
            if self.log is not None:
                why = ("fixed" if self.fixed else
                       f"auto: other processes busy on {self.others_busy:.1f} of {self.cores} cores")
                self.log(f"torch threads: {self.threads} ({why})")

    def tick(self) -> None:
        """Re-pick an auto thread count if RECHECK_S seconds have passed since the last pick."""
        if self.fixed is not None or self._mark is None or time.monotonic() - self._mark[3] < RECHECK_S:
            return
        self._update()
        self.threads = self._pick()
        self._apply()
