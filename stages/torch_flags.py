"""The options every torch stage shares: `--device` and `--threads` (torch intra-op threads; what 0 means:
parallel/threads.py)."""
from __future__ import annotations

import argparse

from parallel.threads import AUTO, RECHECK_S
from stages.flags import flag

DEVICES = ("cpu", "cuda")


def _threads(text: str) -> int:
    """argparse type: a thread count >= 0 (0 = auto)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"threads must be an integer >= 0 (0 = auto), got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"threads must be >= 0 (0 = auto), got {text}")
    return v


def threads_flag(training: bool):
    """A `threads: int` options field, default 0: in a training stage it follows the machine's load
    (parallel.threads.ThreadGovernor); in an inference stage it is one thread per core, shared among the local
    workers (parallel.threads.fixed_threads)."""
    auto = (f"auto: one per core that other processes leave idle, re-checked every {RECHECK_S:g} s (the last bits "
            "of the model then depend on the load; fix N to reproduce a checkpoint)" if training else
            "one per core, shared among the local workers")
    return flag(AUTO, f"torch intra-op threads; 0 = {auto}", parse=_threads)
