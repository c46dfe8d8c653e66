"""Scene filters: the challenging rule on hand-made scenes, the filter file round trip and its errors, and the
commands that read a split honouring `--scene-filter`."""
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "dataset"))

from fake_world import log_params, write_fake_split  # noqa: E402

from drivever.cli import main as drivever_main  # noqa: E402
from scenes.metric_cache import MapPolygon, load_metric_cache, save_metric_cache  # noqa: E402
from scenes.scene_filters import (FILTER_FORMAT, filter_path, read_scene_filter, resolve_scene_filter,  # noqa: E402
                                  write_scene_filter)
from scoring.challenging_rule import (CV_SOLVES, HUMAN_FAILS, KEPT, UNSCORABLE, ChallengingRule,  # noqa: E402
                                  compute_scene_filter, make_rule)

NUM_LOGS = 6


def test_rule_thresholds_and_boundaries():
    r = ChallengingRule(cv_max=0.8, human_min=0.9)
    assert r.decide(0.2, 0.95) == KEPT
    assert r.decide(0.8, 0.95) == CV_SOLVES  # PDMS >= cv_max: already solved
    assert r.decide(0.79, 0.9) == KEPT  # human exactly at the minimum is good enough
    assert r.decide(0.79, 0.89) == HUMAN_FAILS
    assert r.decide(0.95, 0.1) == CV_SOLVES  # the first reason is recorded
    assert r.decide(math.nan, 1.0) == UNSCORABLE and r.decide(0.0, math.nan) == UNSCORABLE


@pytest.mark.parametrize("params, bad", [({"cv_max": 1.5}, "cv_max"), ({"human_min": -0.1}, "human_min"),
                                         ({"cv_max": "0.8"}, "cv_max")])
def test_rule_rejects_bad_parameters(params, bad):
    with pytest.raises(ValueError, match=bad):
        ChallengingRule(**params)
    with pytest.raises(ValueError, match="unknown scene-filter rule 'easy'"):
        make_rule("easy")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Six hand-made logs: logs 1 and 4 drive straight (constant velocity solves them), the others turn (it leaves
    their corridor); in one turning scene the drivable area is cut to the first metres, so the human fails."""
    root = tmp_path_factory.mktemp("filter_world")
    write_fake_split(root, "mini", num_logs=NUM_LOGS, scenes_per_log=2)
    victim = sorted((root / "metric_cache" / "log_000").glob("*.npz"))[0]
    cache = load_metric_cache(victim)
    x, y = cache.ego_state[:2]
    box = np.array([[x - 3, y - 3], [x + 3, y - 3], [x + 3, y + 3], [x - 3, y + 3]])
    save_metric_cache(replace(cache, map_polygons=(MapPolygon("rb", "roadblock", box), MapPolygon("ln", "lane", box))),
                      victim)
    return root, victim.stem


def test_challenging_rule_on_hand_made_scenes(world):
    root, victim = world
    doc = compute_scene_filter(root, "mini", ChallengingRule(), progress=False)
    assert doc["format"] == FILTER_FORMAT and doc["rule"] == {"name": "challenging", "cv_max": 0.8, "human_min": 0.8}
    cached = {p.stem for p in (root / "metric_cache").rglob("*.npz")}
    assert len(cached) == 2 * NUM_LOGS and cached <= set(doc["scenes"])
    for token, s in doc["scenes"].items():
        straight = log_params(int(s["log"][-3:]))[2] == 0.0
        if token not in cached:  # a window without a metric cache cannot be scored, so it is never kept
            assert s["reason"] == UNSCORABLE and "FileNotFoundError" in s["error"]
        elif token == victim:
            assert s["reason"] == HUMAN_FAILS and s["human_pdms"] < 0.8
        elif straight:
            assert s["reason"] == CV_SOLVES and s["cv_pdms"] >= 0.8
        else:
            assert s["reason"] == KEPT and s["cv_pdms"] < 0.8 <= s["human_pdms"]
    assert sorted(doc["tokens"]) == sorted(t for t, s in doc["scenes"].items() if s["reason"] == KEPT)
    per = doc["counts"]["per_scenario"]
    assert per["log_001"][CV_SOLVES] == 2 and "kept" not in per["log_001"]
    assert per["log_000"]["kept"] == 1 and per["log_000"][HUMAN_FAILS] == 1


def test_command_writes_the_filter_and_a_table(world, tmp_path, capsys):
    root, _ = world
    out = tmp_path / "f.json"
    assert drivever_main(["scene-filter", "--data", str(root), "--split", "mini", "--cv-max", "0.5", "--out", str(out),
                          "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "| scenario | scenes | kept | keep rate |" in text and "| **all** |" in text
    doc = read_scene_filter(out)
    assert doc["rule"]["cv_max"] == 0.5
    json.loads(out.read_text())  # strict JSON: no NaN


def test_file_round_trip_and_errors(world, tmp_path):
    root, _ = world
    doc = compute_scene_filter(root, "mini", ChallengingRule(), progress=False)
    path = write_scene_filter(filter_path(tmp_path, "mini", "challenging"), doc)
    back = read_scene_filter(path)
    assert back["tokens"] == doc["tokens"] and back["rule"] == doc["rule"] and back["counts"] == doc["counts"]
    for token, s in doc["scenes"].items():
        for k, v in s.items():  # unscorable scenes' NaN scores are stored as null
            assert back["scenes"][token][k] == (None if isinstance(v, float) and math.isnan(v) else v)
    assert not list(path.parent.glob("*.tmp"))
    with pytest.raises(FileNotFoundError, match="scene filter file not found"):
        read_scene_filter(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json is not valid JSON"):
        read_scene_filter(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ValueError, match="is not a scene filter"):
        read_scene_filter(tmp_path / "other.json")
    broken = dict(doc, tokens=doc["tokens"][:-1])
    with pytest.raises(ValueError, match="inconsistent"):
        write_scene_filter(tmp_path / "broken.json", broken)
    assert not (tmp_path / "broken.json").exists()


def test_resolve_specs(world, tmp_path):
    root, _ = world
    data = tmp_path / "data"
    assert resolve_scene_filter(data, "mini", "all").tokens is None
    assert resolve_scene_filter(data, "mini", "auto").tokens is None  # no filter written: every scene
    with pytest.raises(FileNotFoundError, match="drivever scene-filter --data .* --split mini --rule challenging"):
        resolve_scene_filter(data, "mini", "challenging")
    doc = compute_scene_filter(root, "mini", ChallengingRule(), progress=False)
    path = write_scene_filter(filter_path(data, "mini", "challenging"), doc)
    for spec in ("auto", "challenging", str(path)):
        assert resolve_scene_filter(data, "mini", spec).tokens == tuple(doc["tokens"])
    with pytest.raises(ValueError, match="is for split 'mini', not 'navtest'"):
        resolve_scene_filter(data, "navtest", str(path))
    with pytest.raises(ValueError, match="'hardest' is not one of"):
        resolve_scene_filter(data, "mini", "hardest")


def test_commands_read_only_the_kept_scenes(world, tmp_path):
    root, _ = world
    doc = compute_scene_filter(root, "mini", ChallengingRule(), progress=False)
    path = write_scene_filter(tmp_path / "keep.json", doc)
    kept = set(doc["tokens"])
    csv = tmp_path / "cv.csv"
    assert drivever_main(["score", "--data", str(root), "--split", "mini", "--trajectories", "constant-velocity",
                          "--out", str(csv), "--scene-filter", str(path), "--quiet"]) == 0
    import csv as csvlib

    with open(csv) as f:
        assert {r["token"] for r in csvlib.DictReader(f)} == kept
    plans = tmp_path / "plans.npz"
    assert drivever_main(["plan", "--planner", "constant-velocity", "--data", str(root), "--split", "mini",
                          "--out", str(plans), "--scene-filter", str(path), "--quiet"]) == 0
    with np.load(plans) as z:
        assert set(z["tokens"].tolist()) == kept
    ds = tmp_path / "ds"
    assert drivever_main(["dataset", "--data", str(root), "--split", "mini", "--out", str(ds), "--n-candidates", "4",
                          "--n-half", "1", "--state-clusters", "1", "--frame-interval", "0", "--include-same-log",
                          "--scene-filter", str(path), "--quiet"]) == 0
    from dataset.reader import load_dataset, read_manifest

    assert set(load_dataset(ds)["tokens"].tolist()) == kept
    assert read_manifest(ds)["config"]["scene_filter_file"] == str(path.resolve())


def test_a_fixed_subset_of_logs(world, tmp_path):
    """`drivever scene-filter --first-logs N`: every scene of the split's first N logs by name, nothing scored."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader

    world, _ = world
    out = tmp_path / "first.json"
    assert drivever_main(["scene-filter", "--data", str(world), "--split", "mini", "--first-logs", "1", "--out",
                          str(out)]) == 0
    doc = read_scene_filter(out)
    loader = SceneLoader(world, "mini", SceneFilter(frame_interval=1))
    first = sorted({loader.log_name(t) for t in loader.tokens})[0]
    assert doc["tokens"] == [t for t in loader.tokens if loader.log_name(t) == first] and doc["tokens"]
    assert resolve_scene_filter(world, "mini", str(out)).tokens == tuple(doc["tokens"])
    assert drivever_main(["scene-filter", "--data", str(world), "--split", "mini", "--first-logs", "99"]) == 2
