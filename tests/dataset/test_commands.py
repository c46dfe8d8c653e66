"""`drivever dataset` / `dataset-stats` argparse functions, and the CSV score source round trip."""
import argparse

import numpy as np

from dataset.dataset_commands import add_dataset_arguments, add_stats_arguments, main_dataset, main_dataset_stats
from dataset.reader import load_dataset, read_manifest
from dataset.sampling import SIDE_HUMAN
from dataset.stats import dataset_stats, format_stats


def _parse(add, argv):
    return add(argparse.ArgumentParser()).parse_args(argv)


def test_cli_build_and_stats(fake_root, tmp_path, capsys):
    out = tmp_path / "ds"
    args = _parse(add_dataset_arguments, ["--data", str(fake_root), "--split", "mini", "--out", str(out),
                                          "--n-candidates", "6", "--n-half", "2", "--state-clusters", "2", "--frame-interval", "0",
                                          "--quiet"])
    assert main_dataset(args) == 0
    assert read_manifest(out)["n_rows_per_scene"] == 5
    assert main_dataset_stats(_parse(add_stats_arguments, [str(out), "--json", str(tmp_path / "st.json")])) == 0
    text = capsys.readouterr().out
    assert "p_gt=1 fraction" in text and "fill rate" in text and "per command" in text
    st = dataset_stats(out)
    assert st["counts"]["scenes"] == 12 and sum(st["histograms"]["human"]) == 12
    assert sum(v["scenes"] for v in st["per_command"].values()) == 12
    assert set(st["build_time"]["seconds"]) >= {"score", "read_log"}
    assert isinstance(format_stats(st), str)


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
