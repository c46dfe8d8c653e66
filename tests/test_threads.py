"""parallel.threads: the torch thread count follows the cores other processes leave idle."""
import itertools

import pytest
import torch

import parallel.threads as th
from drivever.cli import build_parser


@pytest.fixture(autouse=True)
def keep_torch_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("cores, busy, want", [(2, 0.0, 2), (2, 0.49, 2), (2, 0.51, 1), (2, 1.0, 1), (2, 1.9, 1),
                                               (2, 7.0, 1), (8, 2.6, 5), (1, 0.0, 1)])
def test_idle_threads(cores, busy, want):
    assert th.idle_threads(cores, busy) == want


def _fake_stat(monkeypatch, busy_fractions):
    """/proc/stat readings whose busy share of the CPU time between successive reads is the given fractions."""
    ticks = itertools.accumulate(itertools.chain([(0.0, 0.0)], ((100 * f, 100.0) for f in busy_fractions)),
                                 lambda a, b: (a[0] + b[0], a[1] + b[1]))
    monkeypatch.setattr(th, "_busy_ticks", lambda stat: next(ticks))
    monkeypatch.setattr(th, "_own_cpu_s", lambda: 0.0)  # this process idle: every busy tick is another's


def test_auto_picks_the_idle_cores_and_follows_the_load(monkeypatch):
    # 2 cores, half the machine's CPU time busy = one core used by another process
    _fake_stat(monkeypatch, [0.5, 0.0, 1.0])
    monkeypatch.setattr(th, "RECHECK_S", 0.0)
    logs = []
    g = th.ThreadGovernor(th.AUTO, cores=2, log=logs.append)
    assert g.threads == 1 and torch.get_num_threads() == 1 and g.others_busy == pytest.approx(1.0)
    g.tick()  # the other process ended
    assert g.threads == 2 and torch.get_num_threads() == 2
    g.tick()  # two busy cores
    assert g.threads == 1 and torch.get_num_threads() == 1
    assert logs[0].startswith("torch threads: 1 (auto: other processes busy on 1.0 of 2 cores)")
    assert len(logs) == 3


def test_own_cpu_time_is_not_counted_as_load(monkeypatch):
    reads = iter([(0.0, 0.0), (100.0, 100.0)])  # the machine fully busy over the window ...
    marks = iter([0.0, 0.5])
    own = iter([0.0, 1.0])  # ... by this process: 1 CPU second in 0.5 s wall = its 2 threads
    monkeypatch.setattr(th, "_busy_ticks", lambda stat: next(reads))
    monkeypatch.setattr(th, "_own_cpu_s", lambda: next(own))
    monkeypatch.setattr(th.time, "monotonic", lambda: next(marks))
    monkeypatch.setattr(th.time, "sleep", lambda s: None)
    g = th.ThreadGovernor(th.AUTO, cores=2)
    assert g.others_busy == pytest.approx(0.0) and g.threads == 2


def test_fixed_threads_are_kept_whatever_the_load(monkeypatch):
    _fake_stat(monkeypatch, [1.0, 1.0])
    monkeypatch.setattr(th, "RECHECK_S", 0.0)
    g = th.ThreadGovernor(2, cores=2)
    g.tick()
    assert g.threads == 2 and torch.get_num_threads() == 2


def test_without_proc_stat_auto_keeps_torchs_default(tmp_path):
    torch.set_num_threads(1)
    g = th.ThreadGovernor(th.AUTO, cores=2, stat=tmp_path / "missing")
    g.tick()
    assert g.threads is None and torch.get_num_threads() == 1


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_bad_thread_counts(bad):
    with pytest.raises(ValueError, match="threads must be an integer >= 0"):
        th.check_threads(bad)


def test_every_torch_stage_takes_threads():
    p = build_parser()
    base = {"train-planner": ["--data", "D", "--planner", "ego-mlp", "--out", "P.pt"],
            "plan": ["--planner", "constant-velocity", "--data", "D", "--split", "navtest", "--out", "X.npz"],
            "cache-tokens": ["--data", "D", "--split", "navtrain", "--encoder", "P.pt", "--out", "DS"],
            "train": ["--dataset", "DS", "--out", "V.pt"]}
    for name, argv in base.items():
        args = p.parse_args([name, *argv])
        assert args.func.parse(args).threads == th.AUTO
        assert p.parse_args([name, *argv, "--threads", "1"]).threads == 1
        with pytest.raises(SystemExit):
            p.parse_args([name, *argv, "--threads", "-1"])


def test_inference_stages_use_a_fixed_count():
    assert th.fixed_threads(0, cores=2) == 2
    assert th.fixed_threads(0, workers=2, cores=2) == 1
    assert th.fixed_threads(0, workers=3, cores=2) == 1
    assert th.fixed_threads(3, workers=2, cores=2) == 3
    with pytest.raises(ValueError, match="threads"):
        th.fixed_threads(-2)
