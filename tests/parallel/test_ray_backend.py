"""The ray backend on a Ray instance this module starts as the project starts one (loopback only, 2 CPUs, no
dashboard): the same bytes as the local backend for world and dataset, the same score rows, retried faults, resume
across backends, a driver in another process connecting by address, and the tasks of such a driver ending with
it, whatever stops it."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from _procs import kill_all, wait_for, wait_gone  # noqa: E402
from _small import LOG_NAMES, SPLIT, dataset_config, digests, make_world  # noqa: E402

from parallel import FAULT_ENV, Parallel, TasksFailed, map_logs  # noqa: E402
from parallel.ray_backend import connect  # noqa: E402

RAY = Parallel(backend="ray", workers=2)
GONE_S = 15.0  # a stopped driver's tasks end within this (measured: a few seconds)


@pytest.fixture(scope="module")
def ray_cluster():
    """The GCS address of a Ray instance on 127.0.0.1 that lives for this module."""
    connect(RAY)
    try:
        address = ray.get_runtime_context().gcs_address
        assert address.startswith("127.0.0.1:"), address
        yield address
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """World, dataset and score CSV made by the local backend (one process)."""
    from dataset.build import build_dataset
    from scoring.split_scoring import score_split, write_csv

    root = tmp_path_factory.mktemp("local")
    make_world(root / "world")
    build_dataset(root / "world", SPLIT, root / "ds", dataset_config(), progress=False)
    write_csv(score_split(root / "world", SPLIT, "human", "epdms", progress=False), root / "score.csv")
    return root


def test_world_same_bytes_with_a_worker_that_exits(ray_cluster, reference, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(FAULT_ENV, f"{LOG_NAMES[1]}:exit")
    summary = make_world(tmp_path, RAY, progress=True)
    assert summary["backend"] == "ray" and summary["num_logs"] == 2
    assert digests(tmp_path) == digests(reference / "world")
    err = capsys.readouterr().err
    assert "2 done, 1 retried, 0 failed" in err and f"retried {LOG_NAMES[1]} (1x): worker process died" in err


def test_dataset_same_bytes_with_a_raising_task(ray_cluster, reference, tmp_path, monkeypatch, capsys):
    from dataset.build import build_dataset

    monkeypatch.setenv(FAULT_ENV, f"{LOG_NAMES[0]}:raise")
    r = build_dataset(reference / "world", SPLIT, tmp_path, dataset_config(), parallel=RAY)
    assert r.complete and sorted(r.logs_built) == LOG_NAMES
    assert digests(tmp_path, exclude=("timings",)) == digests(reference / "ds", exclude=("timings",))
    assert f"retried {LOG_NAMES[0]} (1x): InjectedFault" in capsys.readouterr().err


def test_score_rows_identical(ray_cluster, reference, tmp_path):
    from scoring.split_scoring import score_split, write_csv

    write_csv(score_split(reference / "world", SPLIT, "human", "epdms", progress=False, parallel=RAY),
              tmp_path / "score.csv")
    assert (tmp_path / "score.csv").read_bytes() == (reference / "score.csv").read_bytes()


def test_interrupted_world_resumes_on_ray(ray_cluster, reference, tmp_path):
    """A local one-process run dies after its first log; the rerun on Ray skips that log and ends identical."""
    code = f"import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); from _small import make_world; " \
           f"make_world({str(tmp_path)!r})"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, **{FAULT_ENV: f"{LOG_NAMES[1]}:exit"}))
    assert r.returncode == 17, r.stderr
    assert (tmp_path / "world_state" / SPLIT / f"{LOG_NAMES[0]}.json").is_file()
    assert not (tmp_path / "world_state" / SPLIT / f"{LOG_NAMES[1]}.json").exists()
    summary = make_world(tmp_path, RAY)
    assert summary["resumed_logs"] == 1
    assert digests(tmp_path) == digests(reference / "world")


def test_failed_dataset_log_resumes_locally(ray_cluster, reference, tmp_path, monkeypatch):
    """A Ray build whose log fails every attempt keeps the other shards; a local rerun builds only that log."""
    import shutil

    from dataset.build import build_dataset

    tmp_path.mkdir(exist_ok=True)
    shutil.copyfile(reference / "ds" / "library.npz", tmp_path / "library.npz")  # reused: the fault hits a shard
    monkeypatch.setenv(FAULT_ENV, f"{LOG_NAMES[1]}:raise")
    with pytest.raises(TasksFailed, match=f"FAILED {LOG_NAMES[1]}: InjectedFault"):
        build_dataset(reference / "world", SPLIT, tmp_path, dataset_config(), progress=False,
                      parallel=Parallel(backend="ray", max_retries=0))
    assert (tmp_path / "shards" / f"{LOG_NAMES[0]}.npz").is_file() and not (tmp_path / "manifest.json").exists()
    monkeypatch.delenv(FAULT_ENV)
    r = build_dataset(reference / "world", SPLIT, tmp_path, dataset_config(), progress=False, workers=2)
    assert r.logs_skipped == [LOG_NAMES[0]] and r.logs_built == [LOG_NAMES[1]] and r.complete
    assert digests(tmp_path, exclude=("timings",)) == digests(reference / "ds", exclude=("timings",))


def test_command_line_driver_connects_by_address(ray_cluster, reference, tmp_path):
    """`drivever score --backend ray --ray-address ADDR` from another process, on this module's cluster."""
    out = tmp_path / "score.csv"
    r = subprocess.run([sys.executable, "-m", "drivever.cli", "score", "--data", str(reference / "world"),
                        "--split", SPLIT, "--trajectories", "human", "--metric", "epdms", "--out", str(out),
                        "--backend", "ray", "--ray-address", ray_cluster, "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == (reference / "score.csv").read_bytes()


def test_interrupted_score_resumes_on_ray(ray_cluster, reference, tmp_path):
    """`drivever score` dies after its first log; the rerun on Ray scores only the other log, same CSV bytes."""
    from drivever import cli
    from scoring.split_scoring import parts_dir

    out = tmp_path / "score.csv"
    argv = ["score", "--data", str(reference / "world"), "--split", SPLIT, "--trajectories", "human", "--metric",
            "epdms", "--out", str(out), "--quiet"]
    r = subprocess.run([sys.executable, "-m", "drivever.cli"] + argv, capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, **{FAULT_ENV: f"{LOG_NAMES[1]}:exit"}))
    assert r.returncode == 17, r.stderr
    assert [p.name for p in parts_dir(out).iterdir()] == [f"{LOG_NAMES[0]}.json"] and not out.exists()
    assert cli.main(argv + ["--backend", "ray"]) == 0
    assert out.read_bytes() == (reference / "score.csv").read_bytes()
    assert not parts_dir(out).exists()


_HOLD_DRIVER = """
import os, time
from parallel import Parallel, map_logs
def hold(path):  # defined here, so Ray pickles it by value
    open(path + ".part", "w").write(str(os.getpid()))
    os.replace(path + ".part", path)
    time.sleep(120)
map_logs(hold, {paths!r}, ["a", "b"], Parallel(backend="ray", ray_address={address!r}), progress=False)
"""


@pytest.mark.parametrize("how", ["ctrl-c", "sigint", "sigterm", "sigkill"])
def test_a_stopped_driver_leaves_no_task_running_on_the_cluster(ray_cluster, tmp_path, how):
    """A driver connected by address runs two 2-minute tasks; stopped by Ctrl-C (its process group), SIGINT,
    SIGTERM or SIGKILL, its tasks' processes are gone within seconds, and the cluster takes new work."""
    paths = [str(tmp_path / f"t{i}.pid") for i in range(2)]
    proc = subprocess.Popen([sys.executable, "-c", _HOLD_DRIVER.format(paths=paths, address=ray_cluster)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_for(lambda: all(os.path.exists(p) for p in paths), 180, "both tasks to start", proc)
    except AssertionError:
        proc.kill()
        raise
    tasks = [int(Path(p).read_text()) for p in paths]
    t0 = time.monotonic()
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        os.kill(proc.pid, {"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sigkill": signal.SIGKILL}[how])
    proc.wait(timeout=60)
    left, _ = wait_gone(tasks, GONE_S)
    kill_all(left)
    print(f"{how}: driver exit status {proc.returncode}; " + (
        f"its 2 tasks' processes gone {time.monotonic() - t0:.1f} s after the signal" if not left else
        f"tasks STILL RUNNING {left}"))
    assert not left
    assert map_logs(abs, [-1, -2], ["x", "y"], RAY, progress=False) == [1, 2]  # the cluster lives on
