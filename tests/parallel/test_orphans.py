"""No orphaned workers: when the driver of a local map dies, by Ctrl-C (SIGINT to its process group), SIGINT or
SIGTERM to it alone, or SIGKILL, every process it started (workers, the workers of a map inside a worker,
multiprocessing's resource tracker) is gone within seconds, though each task would run for minutes; nothing
half-written is left; and a world run killed mid-way resumes to the bytes of an uninterrupted run."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from _procs import descendants, kill_all, wait_for, wait_gone
from _small import SPLIT, digests, make_world

HERE = Path(__file__).resolve().parent
GONE_S = 10.0  # "within a few seconds", on a loaded 2-core machine (measured: 0.1-1.6 s; printed with -s)
LOGS = 3  # the killed world runs: one log done, the others in flight when the signal comes

# how the driver is stopped, and the exit status that shows the path it took
KILLS = {
    "ctrl-c": (lambda p: os.killpg(p.pid, signal.SIGINT), -signal.SIGINT),  # the terminal signals the whole group
    "sigint": (lambda p: os.kill(p.pid, signal.SIGINT), -signal.SIGINT),  # KeyboardInterrupt, re-raised as SIGINT
    "sigterm": (lambda p: os.kill(p.pid, signal.SIGTERM), 128 + signal.SIGTERM),  # SystemExit(143)
    "sigkill": (lambda p: os.kill(p.pid, signal.SIGKILL), -signal.SIGKILL),  # no cleanup in the driver at all
}


def _driver(code: str) -> subprocess.Popen:
    """`python -c code` in a session of its own (so that "ctrl-c" reaches it and its children only)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _kill_and_check(proc: subprocess.Popen, how: str) -> list[int]:
    """Stop the driver `how`; assert its whole process tree is gone within GONE_S. Returns the tree's pids."""
    tree = descendants(proc.pid)
    kill, status = KILLS[how]
    try:
        t0 = time.monotonic()
        kill(proc)
        proc.wait(timeout=GONE_S)
        driver_s = time.monotonic() - t0
        left, _ = wait_gone(tree, GONE_S)
        print(f"{how}: driver exit status {proc.returncode} after {driver_s:.2f} s; the {len(tree) - 1} processes "
              f"under it: " + (f"all gone {time.monotonic() - t0:.2f} s after the signal" if not left else
                               f"STILL RUNNING {left}"))
        assert not left, f"{how}: processes still running {GONE_S:g} s after the driver died: {left}"
        assert proc.returncode == status, proc.stderr.read()[-3000:]
    finally:
        kill_all(tree)
    return tree


@pytest.mark.parametrize("nested", [False, True], ids=["pool", "pool-in-a-worker"])
@pytest.mark.parametrize("how", sorted(KILLS))
def test_workers_end_with_their_driver(how, nested, tmp_path):
    if nested:  # two workers, each the driver of two workers of its own
        items = [str(tmp_path / f"outer{i}") for i in range(2)]
        for d in items:
            os.mkdir(d)
        task, pid_files = "_tasks.nested", [tmp_path / f"outer{i}" / f"inner{j}.pid" for i in range(2)
                                             for j in range(2)]
    else:
        items = [str(tmp_path / f"t{i}.pid") for i in range(2)]
        task, pid_files = "_tasks.hold", [Path(p) for p in items]
    proc = _driver(f"import _tasks\nfrom parallel import Parallel, map_logs\n"
                   f"map_logs({task}, {items!r}, ['a', 'b'], Parallel(workers=2), progress=False)")
    try:
        wait_for(lambda: all(p.exists() for p in pid_files), 120, "every task to start", proc)
    except AssertionError:
        kill_all(descendants(proc.pid))
        raise
    tree = _kill_and_check(proc, how)
    task_pids = {int(p.read_text()) for p in pid_files}
    assert task_pids <= set(tree) and len(tree) >= len(task_pids) + 1 + nested * 2


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The world of LOGS logs written in one go (one process)."""
    root = tmp_path_factory.mktemp("uninterrupted")
    make_world(root, logs=LOGS)
    return digests(root)


@pytest.mark.parametrize("how", sorted(KILLS))
def test_world_killed_mid_way_resumes_to_the_same_bytes(how, uninterrupted, tmp_path):
    """Two workers; the driver is stopped once the first log is done; nothing half-written remains (no temp file:
    each worker removed its own on the way out), and a rerun writes only the missing logs, the same bytes."""
    done = tmp_path / "world_state" / SPLIT
    proc = _driver(f"from _small import make_world\nfrom parallel import Parallel\n"
                   f"make_world({str(tmp_path)!r}, Parallel(workers=2), logs={LOGS})")
    try:
        wait_for(lambda: done.is_dir() and any(done.glob("*.json")), 300, "the first log", proc)
    except AssertionError:
        kill_all(descendants(proc.pid))
        raise
    _kill_and_check(proc, how)
    finished = sorted(p.stem for p in done.glob("*.json"))
    assert 1 <= len(finished) < LOGS, finished
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.tmp")) == []
    summary = make_world(tmp_path, logs=LOGS)
    assert summary["resumed_logs"] == len(finished) and len(list(done.glob("*.json"))) == LOGS
    assert digests(tmp_path) == uninterrupted


def test_the_fallback_watcher_ends_a_worker_whose_parent_died(tmp_path):
    """Where the kernel cannot signal a parent's death (not Linux), a thread watching the parent pid does it."""
    pid_file = tmp_path / "child.pid"
    child = (f"import os, threading, time; from parallel.lifetime import watch_parent; "
             f"threading.Thread(target=watch_parent, args=(os.getppid(),), daemon=True).start(); "
             f"open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(120)")
    parent = _driver(f"import subprocess, sys, time\nsubprocess.Popen([sys.executable, '-c', {child!r}])\n"
                     f"time.sleep(120)")
    try:
        wait_for(lambda: pid_file.exists() and pid_file.read_text(), 60, "the child", parent)
    except AssertionError:
        kill_all(descendants(parent.pid))
        raise
    child_pid = int(pid_file.read_text())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(timeout=30)
    left, seconds = wait_gone([child_pid], GONE_S)
    kill_all(left)
    print(f"fallback watcher: the child ended {seconds:.2f} s after its parent's SIGKILL")
    assert not left, f"the child outlived its parent by {GONE_S:g} s"
