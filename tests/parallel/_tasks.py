"""Tasks for the process-lifetime tests, importable by the spawned workers and by Ray workers (the tests put this
folder on PYTHONPATH): they record their pid and then wait, so a test can kill the driver while they run."""
from __future__ import annotations

import os
import time
from pathlib import Path

HOLD_S = 120.0  # far longer than any test waits: a task that is still there after its driver died is an orphan


def hold(pid_file: str) -> int:
    """Write this process's pid to `pid_file` (complete once it exists), then sleep."""
    tmp = f"{pid_file}.{os.getpid()}.part"
    Path(tmp).write_text(str(os.getpid()))
    os.replace(tmp, pid_file)
    time.sleep(HOLD_S)
    return os.getpid()


def nested(folder: str) -> list:
    """A map inside a worker (a stage that runs a stage): two `hold` tasks on two workers of this worker's own."""
    from parallel import Parallel, map_logs

    paths = [str(Path(folder) / f"inner{i}.pid") for i in range(2)]
    return map_logs(hold, paths, ["inner0", "inner1"], Parallel(workers=2), progress=False)
