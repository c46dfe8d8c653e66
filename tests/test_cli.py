"""The `drivever` command line end to end on a one-log synthetic world: world -> show -> score."""
import csv
import json

import numpy as np
import pytest

from drivever.cli import ORDER, build_parser, commands, main


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    names = [c.name for c in commands()]
    assert set(names) <= set(ORDER) and len(names) == len(set(names))
    for name in names:
        assert name in out, name
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: drivever {name}"), name


def test_parser_defaults_are_the_options_defaults():
    """Every option a command declares defaults to its options dataclass's field of the same name."""
    import argparse
    import dataclasses

    checked = 0
    for cmd in commands():
        if not dataclasses.is_dataclass(cmd.options):
            continue
        parser = argparse.ArgumentParser()
        cmd.add_arguments(parser)
        actions = {a.dest: a for a in parser._actions}
        for f in dataclasses.fields(cmd.options):
            a = actions.get(f.name)
            if a is None or a.required or f.default is dataclasses.MISSING:
                continue
            default = list(f.default) if isinstance(f.default, tuple) and isinstance(a.default, list) else f.default
            assert a.default == default, f"{cmd.name} --{f.name.replace('_', '-')}: {a.default!r} != {f.default!r}"
            checked += 1
    assert checked >= 20


def test_bad_arguments_are_rejected(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["world", "--out", str(tmp_path), "--split", "x", "--logs", "0"])
    with pytest.raises(SystemExit):
        main(["world", "--out", str(tmp_path), "--split", "x", "--logs", "1", "--image-size", "640by360"])
    assert main(["show", "--data", str(tmp_path), "--split", "nosuch", "--out", str(tmp_path / "a.png")]) == 2
    assert "no NAVSIM logs folder" in capsys.readouterr().err


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli_world")
    assert main(["world", "--out", str(root), "--split", "mini", "--logs", "1", "--seed", "3",
                 "--image-size", "64x36", "--quiet"]) == 0
    return root


def test_world_show_and_score(world, tmp_path, capsys):
    summary = json.loads((world / "world_summary_mini.json").read_text())
    assert summary["num_logs"] == 1 and summary["num_scenes"] > 0
    png = tmp_path / "show.png"
    assert main(["show", "--data", str(world), "--split", "mini", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for metric in ("pdms", "epdms"):
        out = tmp_path / f"{metric}.csv"
        assert main(["score", "--data", str(world), "--split", "mini", "--trajectories", "human",
                     "--metric", metric, "--out", str(out), "--scene-filter", "all", "--quiet"]) == 0
        rows = list(csv.DictReader(open(out)))
        assert len(rows) == summary["num_scenes"] and all(r["error"] == "" for r in rows)
        assert all(0.0 <= float(r["score"]) <= 1.0 for r in rows)
    # an .npz of candidates: the human trajectory twice per scene gives two equal rows per token
    from scenes.metric_cache import cache_path, load_metric_cache

    tokens = [r["token"] for r in rows]
    logs = [r["log_name"] for r in rows]
    traj = np.stack([np.repeat(load_metric_cache(cache_path(world, lg, t)).human_trajectory[None], 2, 0)
                     for t, lg in zip(tokens, logs)])
    np.savez(tmp_path / "c.npz", tokens=np.array(tokens), trajectories=traj)
    assert main(["score", "--data", str(world), "--split", "mini", "--trajectories", str(tmp_path / "c.npz"),
                 "--metric", "pdms", "--out", str(tmp_path / "c.csv"), "--scene-filter", "all", "--quiet"]) == 0
    rows2 = list(csv.DictReader(open(tmp_path / "c.csv")))
    assert len(rows2) == 2 * len(tokens)
    assert rows2[0]["score"] == rows2[1]["score"]
    assert "PDMS" in capsys.readouterr().out


def test_world_writes_the_challenging_filter_that_score_uses_by_default(world, tmp_path):
    doc = json.loads((world / "scene_filters" / "mini" / "challenging.json").read_text())
    assert doc["rule"]["name"] == "challenging" and doc["split"] == "mini"
    summary = json.loads((world / "world_summary_mini.json").read_text())
    assert len(doc["scenes"]) == summary["num_scenes"]
    out = tmp_path / "cv.csv"
    assert main(["score", "--data", str(world), "--split", "mini", "--trajectories", "constant-velocity",
                 "--out", str(out), "--quiet"]) == (0 if doc["tokens"] else 1)
    assert [r["token"] for r in csv.DictReader(open(out))] == doc["tokens"]


def test_score_rejects_unknown_tokens(world, tmp_path, capsys):
    np.savez(tmp_path / "bad.npz", tokens=np.array(["nope"]), trajectories=np.zeros((1, 1, 8, 3)))
    assert main(["score", "--data", str(world), "--split", "mini", "--trajectories", str(tmp_path / "bad.npz"),
                 "--out", str(tmp_path / "x.csv"), "--quiet"]) == 2
    assert "not scenes of mini" in capsys.readouterr().err


def test_parser_defaults():
    args = build_parser().parse_args(["world", "--out", "d", "--split", "s", "--logs", "2"])
    o = args.func.parse(args)
    assert o.image_size == (640, 360) and o.seed == 0 and o.parallel.workers == 1 and o.scene_filter
