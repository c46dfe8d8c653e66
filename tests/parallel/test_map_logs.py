"""map_logs on the local backend: order, retries of raised and exited attempts, failures, the clear errors of
the ray backend when Ray is missing or its cluster cannot be reached. Toy tasks are builtins (`abs`), which a
spawned worker unpickles without importing the tests."""
from __future__ import annotations

import os
import socket
import subprocess
import sys

from dataclasses import dataclass

import pytest

from drivever import cli
from parallel import FAULT_ENV, BackendUnavailable, Parallel, TasksFailed, map_logs
from parallel.core import fault_from_env
from stages.flags import add_arguments, from_args
from stages.parallel_flags import parallel_flags

KEYS = ["log_a", "log_b", "log_c", "log_d"]


@pytest.mark.parametrize("workers", [1, 2])
def test_results_in_input_order(workers):
    seen = []
    out = map_logs(abs, [-4, -3, -2, -1], KEYS, Parallel(workers=workers), progress=False,
                   on_result=lambda i, r: seen.append((i, r)))
    assert out == [4, 3, 2, 1]
    assert sorted(seen) == [(0, 4), (1, 3), (2, 2), (3, 1)]


@pytest.mark.parametrize("workers, kind", [(1, "raise"), (2, "raise"), (2, "exit")])
def test_first_attempt_fault_is_retried(workers, kind, monkeypatch, capsys):
    monkeypatch.setenv(FAULT_ENV, f"log_c:{kind}")
    out = map_logs(abs, [-4, -3, -2, -1], KEYS, Parallel(workers=workers), progress=False)
    assert out == [4, 3, 2, 1]
    err = capsys.readouterr().err
    assert "4 done, 1 retried, 0 failed" in err
    why = "InjectedFault" if kind == "raise" else "worker process exited with code 17"
    assert f"retried log_c (1x): {why}" in err


@pytest.mark.parametrize("workers", [1, 2])
def test_item_failing_every_attempt_is_reported_after_the_others(workers):
    done = []
    with pytest.raises(TasksFailed) as e:
        map_logs(abs, [-1, "x", -3], KEYS[:3], Parallel(workers=workers, max_retries=1), progress=False,
                 on_result=lambda i, r: done.append(i))
    outcome = e.value.outcome
    assert sorted(done) == [0, 2]
    assert outcome.attempts["log_b"] == 2 and list(outcome.failed) == ["log_b"]
    assert "bad operand type" in outcome.failed["log_b"]
    assert "FAILED log_b: TypeError" in str(e.value)


def test_no_retries_means_one_attempt(monkeypatch):
    monkeypatch.setenv(FAULT_ENV, "log_a:raise")
    with pytest.raises(TasksFailed) as e:
        map_logs(abs, [-1, -2], KEYS[:2], Parallel(max_retries=0), progress=False)
    assert e.value.outcome.attempts == {"log_a": 1, "log_b": 1}
    assert e.value.outcome.results == [None, 2]


@pytest.mark.parametrize("spec", ["log_a", "log_a:crash", ":raise"])
def test_bad_fault_spec(spec, monkeypatch):
    monkeypatch.setenv(FAULT_ENV, spec)
    with pytest.raises(ValueError, match=FAULT_ENV):
        fault_from_env()


def test_bad_options():
    with pytest.raises(ValueError, match="backend must be one of"):
        Parallel(backend="slurm")
    with pytest.raises(ValueError, match="workers must be"):
        Parallel(workers=0)
    with pytest.raises(ValueError, match="needs backend 'ray'"):
        Parallel(ray_address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="one key per item"):
        map_logs(abs, [1, 2], ["a"], progress=False)
    with pytest.raises(ValueError, match="distinct keys"):
        map_logs(abs, [1, 2], ["a", "a"], progress=False)


@dataclass(frozen=True)
class _WithParallel:
    parallel: Parallel = parallel_flags(workers=2)


def test_shared_arguments():
    import argparse

    def parse(argv):
        p = add_arguments(argparse.ArgumentParser(), _WithParallel)
        return from_args(_WithParallel, p.parse_args(argv)).parallel

    assert parse([]) == Parallel(workers=2)
    assert parse(["--backend", "ray", "--ray-address", "auto", "--max-retries", "5"]) \
        == Parallel(backend="ray", workers=2, ray_address="auto", max_retries=5)
    assert parse(["--backend", "ray", "--ray-dashboard"]) == Parallel(backend="ray", workers=2, ray_dashboard=True)


_BLOCK_RAY = """
import sys
class NoRay:
    def find_spec(self, name, path=None, target=None):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray' (blocked by the test)")
sys.meta_path.insert(0, NoRay())
from drivever.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_backend_ray_without_ray_installed(tmp_path):
    r = subprocess.run([sys.executable, "-c", _BLOCK_RAY, "world", "--out", str(tmp_path), "--split", "mini",
                        "--logs", "1", "--backend", "ray", "--quiet"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "--backend ray needs Ray" in r.stderr and 'pip install -e ".[cluster]"' in r.stderr
    assert not (tmp_path / "navsim_logs").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_ray_address(tmp_path, capsys):
    pytest.importorskip("ray")
    port = _free_port()
    with pytest.raises(BackendUnavailable, match=f"cannot reach the Ray cluster at 127.0.0.1:{port}"):
        map_logs(abs, [-1], ["a"], Parallel(backend="ray", ray_address=f"127.0.0.1:{port}"), progress=False)
    rc = cli.main(["world", "--out", str(tmp_path), "--split", "mini", "--logs", "1", "--backend", "ray",
                   "--ray-address", f"127.0.0.1:{port}", "--quiet"])
    assert rc == 2
    assert f"cannot reach the Ray cluster at 127.0.0.1:{port}" in capsys.readouterr().err
    with pytest.raises(BackendUnavailable, match="is not 'auto'"):
        map_logs(abs, [-1], ["a"], Parallel(backend="ray", ray_address="headnode"), progress=False)


def test_fault_exit_in_process_ends_the_driver(tmp_path):
    """With workers = 1 the task runs in the driver: an `exit` fault is an interrupted run (exit code 17)."""
    code = "from parallel import map_logs; map_logs(abs, [-1, -2], ['a', 'b'], progress=False); print('x')"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, **{FAULT_ENV: "b:exit"}))
    assert r.returncode == 17 and "x" not in r.stdout


_REQUIRED = {"world": ["--out", "x", "--split", "s", "--logs", "1"],
             "score": ["--data", "x", "--split", "s", "--trajectories", "human", "--out", "x.csv"],
             "dataset": ["--out", "x"],
             "cache-tokens": ["--data", "x", "--split", "s", "--encoder", "e.pt", "--out", "x"],
             "benchmark": ["--out", "x"], "quickstart": []}


@pytest.mark.parametrize("command", sorted(_REQUIRED))
def test_every_data_stage_takes_the_backend_options(command):
    args = cli.build_parser().parse_args([command] + _REQUIRED[command] + ["--backend", "ray", "--ray-address",
                                                                          "auto", "--workers", "3"])
    assert args.func.parse(args).parallel == Parallel(backend="ray", workers=3, ray_address="auto")
    args = cli.build_parser().parse_args([command] + _REQUIRED[command] + ["--backend", "ray", "--ray-dashboard"])
    assert args.func.parse(args).parallel.ray_dashboard is True


@pytest.mark.parametrize("workers", [1, 2])
def test_bad_input_is_raised_as_it_is_without_retries(workers, capsys):
    with pytest.raises(ValueError, match="invalid literal for int"):
        map_logs(int, ["1", "x"], KEYS[:2], Parallel(workers=workers), progress=False)
    assert "retried" not in capsys.readouterr().err
