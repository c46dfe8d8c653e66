"""NAVSIM scene-filter YAMLs (navtest.yaml-style) as `--scene-filter` and `drivever scene-filter --from-navsim`:
every key honoured or refused by name, missing logs and tokens counted, the kept tokens exactly NAVSIM's cut."""
import argparse
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from scenes.dataclasses import SceneFilter
from scenes.loader import SceneLoader, yaw_to_quaternion
from scenes.navsim_scene_filter import KEPT, NO_ROUTE, NOT_LISTED, read_navsim_filter, select_scenes
from scenes.scene_filters import (navsim_filter_document, navsim_filter_path, read_scene_filter,
                                  resolve_scene_filter)

SPLIT = "test"  # NAVSIM's data split of navtest
CAMS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
# log name -> frames; frames whose index is in NO_ROUTE_AT have an empty roadblock list
LOGS = {"2021.05.25.14.16.10_veh-35_01100_01664": 40, "2021.06.03.12.02.06_veh-35_00233_00609": 31,
        "2021.09.16.13.53.10_veh-42_00180_00342": 17}
NO_ROUTE_AT = {"2021.06.03.12.02.06_veh-35_00233_00609": {3, 4, 9}}


def _token(log: str, i: int) -> str:
    return f"{sorted(LOGS).index(log):04x}{i:012x}"  # 16 hex characters, unique per (log, frame)


def _frame(log: str, i: int) -> dict:
    route = [] if i in NO_ROUTE_AT.get(log, ()) else ["rb_1"]
    cams = {c: {"data_path": None, "sensor2lidar_rotation": np.eye(3), "sensor2lidar_translation": np.zeros(3),
                "cam_intrinsic": np.eye(3), "distortion": np.zeros(5)} for c in CAMS}
    return {"token": _token(log, i), "timestamp": 1_000_000 + 500_000 * i, "log_name": log, "log_token": "lt",
            "scene_name": "s", "scene_token": "st", "frame_idx": i, "map_location": "us-ma-boston",
            "roadblock_ids": route, "ego2global_translation": np.array([2.5 * i, 0.0, 0.0]),
            "ego2global_rotation": yaw_to_quaternion(0.0), "ego_dynamic_state": np.array([5.0, 0.0, 0.0, 0.0]),
            "driving_command": np.array([0, 1, 0, 0]), "traffic_lights": [], "cams": cams, "anns": None}


@pytest.fixture()
def data(tmp_path):
    """A NAVSIM data root: DATA/navsim_logs/test/<log>.pkl, pickled by hand as OpenScene does."""
    d = tmp_path / "data" / "navsim_logs" / SPLIT
    d.mkdir(parents=True)
    for log, n in LOGS.items():
        with open(d / f"{log}.pkl", "wb") as f:
            pickle.dump([_frame(log, i) for i in range(n)], f)
    return tmp_path / "data"


def navsim_filter_scenes(data_root: Path, f: dict) -> list[str]:
    """NAVSIM's `filter_scenes` restated from navsim-reference.md 1.4 (logs in sorted order), on raw pickles."""
    h, n = f.get("num_history_frames", 4), f.get("num_history_frames", 4) + f.get("num_future_frames", 10)
    step = f.get("frame_interval") or n
    kept = []
    for p in sorted((data_root / "navsim_logs" / SPLIT).iterdir()):
        if f.get("log_names") is not None and p.stem not in f["log_names"]:
            continue
        frames = pickle.loads(p.read_bytes())
        for i in range(0, len(frames), step):
            window = frames[i:i + n]
            if len(window) < n:
                continue
            if f.get("has_route", True) and len(window[h - 1]["roadblock_ids"]) == 0:
                continue
            if f.get("tokens") is not None and window[h - 1]["token"] not in f["tokens"]:
                continue
            kept.append(window[h - 1]["token"])
            if f.get("max_scenes") is not None and len(kept) >= f["max_scenes"]:
                return kept
    return kept


def _yaml(tmp_path, name="navtest.yaml", **keys) -> Path:
    doc = {"_target_": "navsim.common.dataclasses.SceneFilter", "_convert_": "all", "num_history_frames": 4,
           "num_future_frames": 10, "frame_interval": 1, "has_route": True, "max_scenes": None,
           "log_names": sorted(LOGS), "tokens": None}
    doc.update(keys)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _all_tokens(log: str) -> list[str]:
    return [_token(log, i) for i in range(LOGS[log])]


def _resolve(data, spec, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complete filter warns about nothing
        return resolve_scene_filter(data, SPLIT, str(spec), **kw)


@pytest.mark.parametrize("keys", [
    {},  # frame_interval 1, every route scene of every listed log
    {"frame_interval": None},  # null: non-overlapping windows (navmini)
    {"frame_interval": 3},
    {"max_scenes": 7},  # stops in the first log
    {"max_scenes": 30},  # stops in the second log
    {"log_names": sorted(LOGS)[1:]},
    {"log_names": None},
    {"tokens": [_token(sorted(LOGS)[1], i) for i in (5, 6, 7, 8, 12)] + [_token(sorted(LOGS)[0], 20)]},
    {"tokens": [_token(sorted(LOGS)[1], 3)]},  # listed but no route: dropped, as NAVSIM drops it
])
def test_every_key_is_honoured_as_navsim_cuts(data, tmp_path, keys):
    path = _yaml(tmp_path, **keys)
    want = navsim_filter_scenes(data, yaml.safe_load(path.read_text()))
    resolved = resolve_scene_filter(data, SPLIT, str(path))
    assert list(resolved.tokens) == want
    # the scenes the stages then use (SceneLoader with the kept tokens, as every stage builds it) are exactly those
    assert SceneLoader(data, SPLIT, SceneFilter(frame_interval=1, tokens=resolved.tokens)).tokens == want
    assert SceneLoader(data, SPLIT, read_navsim_filter(path).scene_filter()).tokens == want
    # the written filter file holds the same tokens (what `drivever dataset` records and re-reads)
    assert read_scene_filter(resolved.path)["tokens"] == want


def test_keys_change_the_cut(data, tmp_path):
    """The parametrised cases above are not all the same cut: each key really changes what is kept."""
    first, second, third = sorted(LOGS)
    every = list(resolve_scene_filter(data, SPLIT, str(_yaml(tmp_path, "a.yaml"))).tokens)
    # frame_interval 1: windows start at 0 .. n-14; the second log loses its three routeless current frames
    assert len(every) == (40 - 13) + (31 - 13 - 3) + (17 - 13)
    assert _token(second, 3) not in every and _token(second, 4) not in every and _token(second, 9) not in every
    sparse = resolve_scene_filter(data, SPLIT, str(_yaml(tmp_path, "b.yaml", frame_interval=None))).tokens
    assert list(sparse) == [_token(first, 3), _token(first, 17), _token(second, 17), _token(third, 3)]
    capped = resolve_scene_filter(data, SPLIT, str(_yaml(tmp_path, "c.yaml", max_scenes=5))).tokens
    assert list(capped) == every[:5]
    only = resolve_scene_filter(data, SPLIT, str(_yaml(tmp_path, "d.yaml", log_names=[third]))).tokens
    assert list(only) == [_token(third, i + 3) for i in range(4)]


def test_document_records_why_each_scene_is_dropped(data, tmp_path):
    second = sorted(LOGS)[1]
    listed = [_token(second, i) for i in (5, 6, 7)]
    doc = navsim_filter_document(data, SPLIT, _yaml(tmp_path, tokens=listed, max_scenes=2), require_complete=False)
    assert doc["tokens"] == listed[:2]
    scenes = doc["scenes"]
    assert scenes[_token(second, 3)]["reason"] == NO_ROUTE  # windows 0, 1 have current frames 3, 4: no route
    assert scenes[_token(sorted(LOGS)[0], 3)]["reason"] == NOT_LISTED
    assert {scenes[t]["reason"] for t in listed[:2]} == {KEPT}
    assert listed[2] not in scenes  # the cut stopped at max_scenes, as NAVSIM's does
    assert doc["missing"]["tokens"] is None and doc["missing"]["stopped_at_max_scenes"]
    assert doc["counts"]["total"] == {"scenes": 27 + 4, KEPT: 2, NO_ROUTE: 2, NOT_LISTED: 27}
    assert doc["rule"]["name"] == "navsim" and doc["rule"]["file"] == "navtest.yaml"
    assert doc["rule"]["tokens"] == 3 and doc["rule"]["max_scenes"] == 2 and len(doc["rule"]["sha256"]) == 64


def test_missing_logs_and_tokens_are_counted_not_hidden(data, tmp_path):
    first = sorted(LOGS)[0]
    absent_logs = ["2021.10.06.07.26.10_veh-52_00006_00398", "2021.10.06.08.16.17_veh-52_00181_00574"]
    present = [_token(first, i) for i in (3, 4, 5)]
    absent = ["ffffffffffff0001", "ffffffffffff0002", _token(first, 39)]  # the last: a frame too late for a window
    path = _yaml(tmp_path, log_names=sorted(LOGS) + absent_logs, tokens=present + absent)
    logs_dir = data / "navsim_logs" / SPLIT
    message = f"navtest.yaml lists 5 logs and 6 tokens; 2 logs and 3 tokens are not in {logs_dir}; 3 scenes kept"
    with pytest.warns(UserWarning) as record:
        resolved = resolve_scene_filter(data, SPLIT, str(path))
    assert [str(w.message) for w in record if w.category is UserWarning] == [message]
    assert list(resolved.tokens) == present  # a partial download runs on the scenes it has
    assert message in resolved.describe()
    doc = read_scene_filter(resolved.path)
    assert doc["missing"]["logs"] == absent_logs and doc["missing"]["tokens"] == absent
    with pytest.raises(ValueError, match=r"2 logs and 3 tokens are not in .*every listed log and token is required"):
        resolve_scene_filter(data, SPLIT, str(path), require_complete=True)
    with pytest.raises(ValueError, match="2 logs and 3 tokens are not in"):
        navsim_filter_document(data, SPLIT, path, require_complete=True)


def test_complete_filter_says_so(data, tmp_path):
    sel = select_scenes(data, SPLIT, read_navsim_filter(_yaml(tmp_path, tokens=[_token(sorted(LOGS)[0], 3)])))
    assert sel.complete
    assert sel.summary() == (f"navtest.yaml lists 3 logs and 1 tokens; all are in {data / 'navsim_logs' / SPLIT}; "
                             f"1 scenes kept")
    resolved = _resolve(data, _yaml(tmp_path))  # no warning
    assert resolved.note == "" and resolved.name == "navsim navtest.yaml"


@pytest.mark.parametrize("keys, message", [
    ({"sensor_blobs": "x"}, r"unsupported key\(s\) \['sensor_blobs'\]"),
    ({"synthetic_sensor_path": "/x"}, r"unsupported key\(s\) \['synthetic_sensor_path'\]"),
    ({"include_synthetic_scenes": True}, "include_synthetic_scenes is True; DriveVer reads no synthetic scenes"),
    ({"synthetic_scene_tokens": ["0005b7348b80106e2"]}, "synthetic_scene_tokens is a list of 1 entries"),
    ({"reactive_synthetic_initial_tokens": ["0005b7348b80106e2"]}, "reactive_synthetic_initial_tokens is a list"),
    ({"non_reactive_synthetic_initial_tokens": ["0005b"]}, "non_reactive_synthetic_initial_tokens is a list"),
    ({"num_future_frames": 8}, "num_future_frames is 8; DriveVer's stages cut every scene with 4 history"),
    ({"num_history_frames": 2}, "num_history_frames is 2"),
    ({"num_history_frames": True}, "num_history_frames is True"),
    ({"has_route": False}, "has_route is False; only true is supported"),
    ({"_target_": "navsim.common.dataclasses.SensorConfig"}, "_target_ is 'navsim.common.dataclasses.SensorConfig'"),
    ({"frame_interval": 0}, "frame_interval must be a positive integer or null, got 0"),
    ({"max_scenes": "10"}, "max_scenes must be a positive integer or null"),
    ({"log_names": "one_log"}, "log_names must be a list of strings or null"),
])
def test_unsupported_or_wrong_keys_are_refused_by_name(data, tmp_path, keys, message):
    path = _yaml(tmp_path, **keys)
    with pytest.raises(ValueError, match=message):
        resolve_scene_filter(data, SPLIT, str(path))


def test_synthetic_keys_false_or_empty_are_accepted(data, tmp_path):
    path = _yaml(tmp_path, include_synthetic_scenes=False, synthetic_scene_tokens=[], all_mapping=None,
                 reactive_synthetic_initial_tokens=[], non_reactive_synthetic_initial_tokens=None)
    assert list(_resolve(data, path).tokens) == navsim_filter_scenes(data, {"frame_interval": 1})


def test_unquoted_numeric_tokens_and_other_files_are_refused(data, tmp_path):
    path = tmp_path / "digits.yaml"
    path.write_text("num_history_frames: 4\nnum_future_frames: 10\ntokens:\n  - 1234567890123456\n")
    with pytest.raises(ValueError, match="tokens holds 1 non-string entries .*quote them"):
        resolve_scene_filter(data, SPLIT, str(path))
    split_file = tmp_path / "navtest_split.yaml"
    split_file.write_text("defaults:\n  - scene_filter: navtest\n\ndata_split: test\n")
    with pytest.raises(ValueError, match="is a NAVSIM train_test_split file .*data_split 'test'"):
        resolve_scene_filter(data, SPLIT, str(split_file))
    (tmp_path / "list.yml").write_text("- a\n- b\n")
    with pytest.raises(ValueError, match="not a NAVSIM scene filter: it holds a list"):
        resolve_scene_filter(data, SPLIT, str(tmp_path / "list.yml"))
    (tmp_path / "bad.yaml").write_text("tokens: [a, b\n")
    with pytest.raises(ValueError, match="is not valid YAML"):
        resolve_scene_filter(data, SPLIT, str(tmp_path / "bad.yaml"))
    with pytest.raises(FileNotFoundError, match="NAVSIM scene-filter file not found"):
        resolve_scene_filter(data, SPLIT, str(tmp_path / "absent.yaml"))
    with pytest.raises(ValueError, match="is a NAVSIM scene-filter YAML, not a filter file"):
        read_scene_filter(_yaml(tmp_path))


def test_navtest_split_name_reads_the_test_folder(data, tmp_path):
    """`--split navtest` on a NAVSIM install reads navsim_logs/test (scenes.navsim_io.split_folder)."""
    path = _yaml(tmp_path)
    navtest = resolve_scene_filter(data, "navtest", str(path))
    assert navtest.tokens == resolve_scene_filter(data, SPLIT, str(path)).tokens
    assert navtest.path.parent == data / "scene_filters" / "navtest"  # the filter is the navtest split's


def test_filter_file_is_reused_until_the_logs_change(data, tmp_path, monkeypatch):
    path = _yaml(tmp_path)
    first = resolve_scene_filter(data, SPLIT, str(path))
    assert first.path == navsim_filter_path(data, SPLIT, read_navsim_filter(path).rule())
    assert first.path.name.startswith("navsim-navtest-") and first.path.parent == data / "scene_filters" / SPLIT
    import scenes.navsim_scene_filter as nsf

    def no_reading(*a, **k):
        raise AssertionError("the logs were read again")

    monkeypatch.setattr(nsf, "read_log", no_reading)
    again = resolve_scene_filter(data, SPLIT, str(path))
    assert again.tokens == first.tokens and again.path == first.path
    monkeypatch.undo()
    # a log grows (e.g. re-downloaded): the stored cut no longer describes the data, so it is cut again
    log = sorted(LOGS)[2]
    p = data / "navsim_logs" / SPLIT / f"{log}.pkl"
    p.write_bytes(pickle.dumps([_frame(log, i) for i in range(LOGS[log] + 2)]))
    grown = resolve_scene_filter(data, SPLIT, str(path))
    assert len(grown.tokens) == len(first.tokens) + 2
    # another YAML of the same name gets its own file
    (tmp_path / "other").mkdir()
    other = _yaml(tmp_path / "other", log_names=[log])
    assert resolve_scene_filter(data, SPLIT, str(other)).path != first.path


def _scene_filter_stage(argv: list[str]) -> int:
    """`drivever scene-filter ARGV`, through the stage's own generated parser."""
    from stages.scene_filter import STAGE

    parser = argparse.ArgumentParser()
    STAGE.add_arguments(parser)
    return STAGE(parser.parse_args(argv))


def test_stage_converts_a_yaml(data, tmp_path, capsys):
    first = sorted(LOGS)[0]
    path = _yaml(tmp_path, tokens=[_token(first, 3), "ffffffffffff0001"])
    out = tmp_path / "navtest.json"
    base = ["--data", str(data), "--split", SPLIT, "--from-navsim", str(path)]
    with pytest.warns(UserWarning, match="1 tokens are not in"):
        assert _scene_filter_stage(base + ["--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"navtest.yaml lists 3 logs and 2 tokens; 1 tokens are not in {data / 'navsim_logs' / SPLIT}" in text
    assert f"wrote {out}" in text
    assert read_scene_filter(out)["tokens"] == [_token(first, 3)]
    assert resolve_scene_filter(data, SPLIT, str(out)).tokens == (_token(first, 3),)
    with pytest.raises(ValueError, match="1 tokens are not in .*every listed log and token is required"):
        _scene_filter_stage(base + ["--require-all"])
    # the default output is where --scene-filter FILE.yaml puts it, so the stages reuse the conversion
    default = navsim_filter_path(data, SPLIT, read_navsim_filter(path).rule())
    assert not default.is_file()
    with pytest.warns(UserWarning):
        assert _scene_filter_stage(base) == 0
    assert default.is_file() and read_scene_filter(default)["tokens"] == [_token(first, 3)]
