"""A Ray instance the project starts for `--backend ray` (no `--ray-address`) listens on 127.0.0.1 only, the
dashboard included when asked for (and off otherwise), and every one of its processes ends with the driver.

Measured from /proc while a task runs: the listening TCP sockets of every process under the driver (GCS, raylet
and its object manager, workers, agents, metrics, dashboard)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("ray")

from _procs import cmdline, descendants, kill_all, listeners, wait_for, wait_gone  # noqa: E402

from parallel.ray_backend import LOCAL_ONLY_ENV  # noqa: E402

GONE_S = 20.0  # Ray's own shutdown of a dozen processes, on a loaded 2-core machine
# After a SIGKILL of the driver, Ray's dashboard agent and runtime-env agent (idle) try to tell the dead GCS that
# their raylet died, with a 60 s timeout (ray/_private/utils.py publish_error_to_driver), and exit after it.
AGENTS = ("ray::DashboardAgent", "ray::RuntimeEnvAgent")
AGENTS_GONE_S = 90.0
_lingering: list[int] = []  # those agents' pids, checked by the last test of this module (Ray starts meanwhile)
DASHBOARD_LINE = "Ray dashboard: http://"

_DRIVER = """
import os, time
from parallel import Parallel, map_logs
def hold(path):  # defined here, so Ray pickles it by value
    open(path + ".part", "w").write(str(os.getpid()))
    os.replace(path + ".part", path)
    time.sleep(120)
map_logs(hold, [{path!r}], ["a"], Parallel(backend="ray", workers=1, ray_dashboard={dashboard}), progress=False)
"""


def _start(tmp_path, dashboard: bool) -> tuple[subprocess.Popen, int]:
    pid_file = tmp_path / "task.pid"
    proc = subprocess.Popen([sys.executable, "-c", _DRIVER.format(path=str(pid_file), dashboard=dashboard)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={k: v for k, v in os.environ.items() if k != LOCAL_ONLY_ENV})  # as a user runs it
    try:
        wait_for(lambda: pid_file.exists(), 240, "the Ray task to start", proc)
    except AssertionError:
        kill_all(descendants(proc.pid))
        raise
    time.sleep(2)  # the agents open their ports while the first task starts
    return proc, int(pid_file.read_text())


@pytest.mark.parametrize("dashboard, how", [(False, "sigkill"), (True, "ctrl-c")])
def test_a_ray_instance_started_here_listens_on_loopback_only(dashboard, how, tmp_path):
    proc, task_pid = _start(tmp_path, dashboard)
    tree = descendants(proc.pid)
    try:
        socks = listeners(tree)
        print(f"\nRay started here (dashboard {'on' if dashboard else 'off'}): {len(tree)} processes, "
              f"{len(socks)} listening TCP sockets:\n" + "\n".join("  " + s.line() for s in socks))
        assert task_pid in tree and len(socks) >= 6  # GCS, raylet (2), the driver, the task's worker, agents
        assert [s.line() for s in socks if not s.loopback] == []
        if how == "sigkill":
            os.kill(proc.pid, signal.SIGKILL)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        t0 = time.monotonic()
        proc.wait(timeout=GONE_S)
        err = proc.stderr.read()
        agents = [p for p in tree if cmdline(p).startswith(AGENTS)] if how == "sigkill" else []
        left, _ = wait_gone([p for p in tree if p not in agents], GONE_S)
        print(f"{how}: driver exit status {proc.returncode}; " + (
            f"all {len(tree) - len(agents)} processes but Ray's {len(agents)} idle agents gone "
            f"{time.monotonic() - t0:.1f} s after the signal" if not left else f"STILL RUNNING {left}"))
        assert not left, [cmdline(p) for p in left]
        _lingering.extend(agents)
    finally:
        kill_all([p for p in tree if p not in _lingering])
    dashboard_lines = [line for line in err.splitlines() if line.startswith(DASHBOARD_LINE)]
    if dashboard:
        port = int(dashboard_lines[0].split()[2].rsplit(":", 1)[1])
        assert dashboard_lines[0].startswith(f"{DASHBOARD_LINE}127.0.0.1:")
        assert port in {s.port for s in socks}
    else:
        assert dashboard_lines == []


def test_ray_imported_before_the_run_is_refused():
    """Ray reads its single-machine mode at import: a process that imported Ray without it gets a clear error, and
    no Ray instance that would listen on the network."""
    code = "import ray\nfrom parallel import Parallel, map_logs\nmap_logs(abs, [-1], ['a'], Parallel(backend='ray'))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={k: v for k, v in os.environ.items() if k != LOCAL_ONLY_ENV})
    assert r.returncode == 1
    assert f"Ray was imported before this run could set {LOCAL_ONLY_ENV}=0" in r.stderr


def test_dashboard_is_for_a_ray_instance_started_here():
    from parallel import Parallel

    assert Parallel().ray_dashboard is False
    with pytest.raises(ValueError, match="ray_dashboard is for the Ray instance started here"):
        Parallel(ray_dashboard=True)
    with pytest.raises(ValueError, match="ray_dashboard is for the Ray instance started here"):
        Parallel(backend="ray", ray_address="auto", ray_dashboard=True)


def test_the_agents_a_sigkill_left_exit_by_themselves():
    """What the SIGKILL test above left (Ray's two agents) is gone within a minute and a half of that test."""
    if not _lingering:
        pytest.skip("the SIGKILL test left no agent behind (or did not run)")
    left, seconds = wait_gone(_lingering, AGENTS_GONE_S)
    kill_all(left)
    print(f"Ray's agents left by the SIGKILL: gone {seconds:.1f} s after the previous test ended" if not left else
          f"Ray's agents STILL RUNNING {left}")
    assert not left
