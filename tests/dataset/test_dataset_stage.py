"""`drivever dataset` / `dataset-stats` (stages/dataset.py, stages/dataset_stats.py) run from their command lines,
and the CSV score source round trip."""
import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from dataset.config import DatasetConfig
from dataset.reader import load_dataset, read_manifest
from dataset.sampling import SIDE_HUMAN
from dataset.stats import dataset_stats, format_stats
from stages import dataset as dataset_stage
from stages import dataset_stats as stats_stage
from stages.dataset import DatasetOptions


def _parse(stage, argv: list[str]):
    return stage.add_arguments(argparse.ArgumentParser(prog=f"drivever {stage.name}")).parse_args(argv)


def _run(stage, argv: list[str]) -> int:
    return stage.STAGE(_parse(stage.STAGE, argv))


def test_cli_build_and_stats(fake_root, tmp_path, capsys):
    out = tmp_path / "ds"
    assert _run(dataset_stage, ["--data", str(fake_root), "--split", "mini", "--out", str(out), "--n-candidates", "6",
                                "--n-half", "2", "--state-clusters", "2", "--frame-interval", "0", "--seed", "5",
                                "--include-same-log", "--quiet"]) == 0
    manifest = read_manifest(out)
    assert manifest["n_rows_per_scene"] == 5
    cfg = manifest["config"]  # the flags are the build's DatasetConfig; no scene filter file in the fake world
    assert (cfg["n_candidates"], cfg["n_half"], cfg["state_clusters"], cfg["frame_interval"], cfg["seed"]) == \
        (6, 2, 2, 0, 5)
    assert cfg["exclude_same_log"] is False and cfg["scene_filter_file"] == ""
    assert cfg["kmeans_n_init"] == DatasetConfig.kmeans_n_init and cfg["metric"] == DatasetConfig.metric
    assert _run(stats_stage, [str(out), "--json", str(tmp_path / "st.json")]) == 0
    text = capsys.readouterr().out
    assert "scene filter: all" in text and "built 6 logs, 0 already done" in text
    assert "p_gt=1 fraction" in text and "fill rate" in text and "per command" in text
    st = dataset_stats(out)
    assert json.loads((tmp_path / "st.json").read_text())["counts"] == st["counts"]
    assert st["counts"]["scenes"] == 12 and sum(st["histograms"]["human"]) == 12
    assert sum(v["scenes"] for v in st["per_command"].values()) == 12
    assert set(st["build_time"]["seconds"]) >= {"score", "read_log"}
    assert isinstance(format_stats(st), str)


def test_recorded_command_rebuilds_the_options():
    o = DatasetOptions(out=Path("ds"), data=Path("d"), split="s", shard="1/2", human_threshold=0.7,
                       config=DatasetConfig(n_candidates=6, n_half=2, split_threshold=0.6, exclude_same_log=False,
                                            metric="epdms-v2", n_perturbed=3, direction_eps=1e-4))
    argv = dataset_stage.STAGE.command_line(o)
    assert argv[:2] == ["drivever", "dataset"]
    assert "--include-same-log" in argv and argv[argv.index("--n-candidates") + 1] == "6"
    assert "--seed" not in argv  # defaults are left out
    assert dataset_stage.STAGE.parse(_parse(dataset_stage.STAGE, argv[2:])) == o


def test_bad_options_are_refused(tmp_path):
    with pytest.raises(ValueError, match="scene_filter"):
        DatasetOptions(out=tmp_path, config=DatasetConfig(scene_filter_file="x.json"))
    with pytest.raises(ValueError, match="n_candidates"):  # the config's own check, from the command line
        dataset_stage.STAGE.parse(_parse(dataset_stage.STAGE, ["--out", "x", "--n-candidates", "4", "--n-half", "3"]))
    with pytest.raises(ValueError, match="--data and --split"):
        dataset_stage.run(DatasetOptions(out=tmp_path / "ds"))


def test_csv_score_source_matches_the_scorer(reference_build, fake_root, small_config, tmp_path):
    """export candidates -> score them into a per-(token, candidate) CSV -> build from the CSV."""
    from dataset.build import build_dataset, export_candidates
    from scoring.split_scoring import score_split, write_csv

    cand = export_candidates(fake_root, "mini", tmp_path / "cand.npz", small_config,
                             library=reference_build / "library.npz", progress=False)
    csv = write_csv(score_split(fake_root, "mini", str(cand), "pdms", progress=False), tmp_path / "scores.csv")
    build_dataset(fake_root, "mini", tmp_path / "ds", small_config, scores_csv=csv, candidates=cand,
                  progress=False)
    a, b = load_dataset(reference_build), load_dataset(tmp_path / "ds")
    assert read_manifest(tmp_path / "ds")["score_source"]["kind"] == "csv"
    np.testing.assert_array_equal(a["source_token"], b["source_token"])  # same candidates, same samples
    np.testing.assert_allclose(a["pdms"], b["pdms"], atol=1e-9)
    np.testing.assert_array_equal(a["p_gt"], b["p_gt"])
    np.testing.assert_allclose(a["sub_EP"], b["sub_EP"], atol=1e-9)
    assert np.all(b["side"][:, 0] == SIDE_HUMAN)
