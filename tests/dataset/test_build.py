"""End to end on a tiny NAVSIM-format split: shards, manifest, labels, reproducibility, resume, --shard, merge."""
import json

import numpy as np
import pytest

from dataset.build import build_dataset, parse_shard
from dataset.finalize import finalize_dataset, merge_datasets
from dataset.config import DatasetConfig
from scenes.atomic import read_npz
from dataset.library import PrimitiveLibrary
from dataset.reader import load_dataset, read_manifest
from dataset.sampling import FILL_NONE, SIDE_HIGH, SIDE_HUMAN, SIDE_LOW
from runtime.manifest import sha256_file
from scenes.loader import SceneLoader


def _same_dataset(a, b):
    ma, mb = read_manifest(a), read_manifest(b)
    assert ma == mb  # includes every shard's sha256: byte-identical shards
    for s in ma["shards"]:
        assert sha256_file(a / s["file"]) == sha256_file(b / s["file"])


def test_manifest_rows_and_labels(reference_build, fake_root, small_config):
    m = read_manifest(reference_build)
    d = load_dataset(reference_build, verify=True)
    S, R = len(d["tokens"]), small_config.n_rows
    assert m["counts"]["scenes"] == S == 12 and m["n_rows_per_scene"] == R == 5
    assert m["counts"]["failed_scenes"] == 0 and m["library"]["version"].startswith("primlib-")
    assert m["seed"] == 3 and m["score_source"] == {"kind": "scorer", "metric": "pdms-v1.1"}
    assert d["trajectories"].shape == (S, R, 8, 3) and d["p_gt"].shape == (S, R)
    # row 0 is the human: its own trajectory, p_gt 0, no direction
    np.testing.assert_array_equal(d["trajectories"][:, 0], d["human"])
    assert np.all(d["side"][:, 0] == SIDE_HUMAN) and np.all(d["p_gt"][:, 0] == 0) and not d["u_mask"][:, 0].any()
    np.testing.assert_array_equal(d["source_token"][:, 0], d["tokens"])
    # balance: n_half per side unless the scene records a fill
    n_high = (d["side"] == SIDE_HIGH).sum(1)
    n_low = (d["side"] == SIDE_LOW).sum(1)
    assert np.all(n_high + n_low == 2 * small_config.n_half)
    balanced = d["fill"] == FILL_NONE
    assert np.all(n_high[balanced] == small_config.n_half) and np.all(n_low[balanced] == small_config.n_half)
    assert np.all(np.minimum(d["n_high"], d["n_low"])[~balanced] < small_config.n_half)
    assert np.all(np.minimum(d["n_high"], d["n_low"])[balanced] >= small_config.n_half)
    assert m["fill"]["scenes_high_short"] + m["fill"]["scenes_low_short"] == int((~balanced).sum())
    # sides follow the 0.5 split; p_gt follows the human threshold, which is the mean human PDMS
    cand = d["side"] != SIDE_HUMAN
    assert np.all((d["pdms"][cand] >= 0.5) == (d["side"][cand] == SIDE_HIGH))
    thr = m["thresholds"]["human_pdms"]["value"]
    assert thr == pytest.approx(d["pdms"][:, 0].mean())
    np.testing.assert_array_equal(d["p_gt"][cand], np.where(d["pdms"][cand] > thr, 0, 1))
    # candidates are other scenes' human futures, never the scene's own
    assert not np.any(d["source_token"][:, 1:] == d["tokens"][:, None])
    loader = SceneLoader(fake_root, "mini")
    for s in range(S):
        for r in range(1, R):
            src = str(d["source_token"][s, r])
            np.testing.assert_allclose(d["trajectories"][s, r], loader.get_human_trajectory(src).poses, atol=1e-6)
    # directions: unit norm where defined, residual = human - candidate
    u = d["u_gt"].reshape(S, R, -1)
    np.testing.assert_allclose(np.linalg.norm(u[d["u_mask"]], axis=-1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(u[~d["u_mask"]], 0.0)
    res = d["human"][:, None] - d["trajectories"]
    np.testing.assert_allclose(d["residual"][..., :2], res[..., :2], atol=1e-5)
    # sub-scores are kept for every row
    assert {"sub_NC", "sub_DAC", "sub_DDC", "sub_TTC", "sub_EP", "sub_C"} <= set(d)
    assert m["class_balance"]["candidate_p_gt_0"] + m["class_balance"]["candidate_p_gt_1"] == S * (R - 1)


def test_retrieval_respects_the_command(fake_root, tmp_path):
    cfg = DatasetConfig(n_candidates=3, n_half=1, state_clusters=1, seed=0, frame_interval=0,
                        exclude_same_log=False)  # 4 scenes per command: 3 others
    build_dataset(fake_root, "mini", tmp_path / "ds", cfg, progress=False)
    d = load_dataset(tmp_path / "ds")
    lib = PrimitiveLibrary.load(tmp_path / "ds" / "library.npz")
    cmd_of = dict(zip(lib.tokens.tolist(), lib.commands.tolist()))
    assert np.all(d["clusters_used"] == 1) and not d["crossed_command"].any()
    for s in range(len(d["tokens"])):
        assert {cmd_of[str(t)] for t in d["source_token"][s, 1:]} == {int(d["command"][s])}


def test_reproducible_with_a_seed_and_seed_matters(reference_build, fake_root, small_config, tmp_path):
    build_dataset(fake_root, "mini", tmp_path / "again", small_config, progress=False)
    _same_dataset(reference_build, tmp_path / "again")
    other = DatasetConfig(**dict(small_config.to_dict(), seed=4))
    build_dataset(fake_root, "mini", tmp_path / "other", other, progress=False)
    a, b = load_dataset(reference_build), load_dataset(tmp_path / "other")
    assert not np.array_equal(a["source_token"], b["source_token"])


def test_resume_after_an_interrupted_build(reference_build, fake_root, small_config, tmp_path):
    out = tmp_path / "ds"
    done = []

    def crash(summary):
        done.append(summary["log_name"])
        if len(done) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        build_dataset(fake_root, "mini", out, small_config, progress=False, on_shard_done=crash)
    assert not (out / "manifest.json").exists() and sorted(p.stem for p in (out / "shards").glob("*.npz")) == done
    with pytest.raises(FileNotFoundError, match="not finished"):
        read_manifest(out)
    r = build_dataset(fake_root, "mini", out, small_config, progress=False)
    assert sorted(r.logs_skipped) == sorted(done) and len(r.logs_built) == 4 and r.complete
    for lg in done:  # not redone (they are relabelled in place only if the threshold differs)
        _, meta = read_npz(out / "shards" / f"{lg}.npz")
        assert meta["label_threshold"] is not None
    _same_dataset(reference_build, out)
    # a finished build resumes to a no-op
    r = build_dataset(fake_root, "mini", out, small_config, progress=False)
    assert r.logs_built == [] and r.complete


def test_a_different_config_does_not_resume(reference_build, fake_root, small_config, tmp_path):
    import shutil

    out = tmp_path / "ds"
    shutil.copytree(reference_build, out)
    with pytest.raises(ValueError, match="different"):
        build_dataset(fake_root, "mini", out, DatasetConfig(**dict(small_config.to_dict(), n_half=1)),
                      progress=False)


def test_shards_merge_to_the_same_dataset(reference_build, fake_root, small_config, tmp_path):
    # parts in one folder: the last part writes the manifest
    out = tmp_path / "same"
    r0 = build_dataset(fake_root, "mini", out, small_config, shard="0/3", progress=False)
    assert not r0.complete and len(r0.logs_built) == 2 and len(r0.logs_missing) == 4
    build_dataset(fake_root, "mini", out, small_config, shard=(2, 3), progress=False)
    r1 = build_dataset(fake_root, "mini", out, small_config, shard="1/3", progress=False)
    assert r1.complete
    _same_dataset(reference_build, out)
    # parts on "different machines" (folders), then merged; workers do not change the result
    parts = [tmp_path / f"part{i}" for i in range(2)]
    for i, p in enumerate(parts):
        build_dataset(fake_root, "mini", p, small_config, shard=(i, 2), workers=2 if i else 1, progress=False)
    merge_datasets(parts, tmp_path / "merged", progress=False)
    _same_dataset(reference_build, tmp_path / "merged")


def test_given_threshold_relabels_without_rescoring(reference_build, fake_root, small_config, tmp_path):
    import shutil

    out = tmp_path / "ds"
    shutil.copytree(reference_build, out)
    r = build_dataset(fake_root, "mini", out, small_config, human_threshold=0.5, progress=False)
    assert r.logs_built == []
    m = read_manifest(out)
    assert m["thresholds"]["human_pdms"] == {"value": 0.5, "source": "given"}
    d = load_dataset(out)
    cand = d["side"] != SIDE_HUMAN
    np.testing.assert_array_equal(d["p_gt"][cand], np.where(d["pdms"][cand] > 0.5, 0, 1))
    finalize_dataset(out, progress=False)  # idempotent
    assert read_manifest(out) == m


def test_bad_arguments_are_named(fake_root, small_config, tmp_path):
    with pytest.raises(ValueError, match="i/n"):
        parse_shard("3")
    with pytest.raises(ValueError, match="0 <= i < n"):
        parse_shard("2/2")
    with pytest.raises(FileNotFoundError, match="split 'nope'"):
        build_dataset(fake_root, "nope", tmp_path / "x", small_config, progress=False)
    with pytest.raises(ValueError, match="n_candidates"):
        DatasetConfig(n_candidates=4, n_half=3)
    with pytest.raises(ValueError, match="metric"):
        DatasetConfig(metric="pdms")
    with pytest.raises(ValueError, match="human_threshold"):
        build_dataset(fake_root, "mini", tmp_path / "x", small_config, human_threshold=94.8, progress=False)
    with pytest.raises(ValueError, match="candidates"):
        build_dataset(fake_root, "mini", tmp_path / "x", small_config, scores_csv=fake_root / "navsim_logs" / "mini"
                      / "log_000.pkl", progress=False)


def test_missing_metric_cache_is_a_counted_failure(fake_root, small_config, tmp_path):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(fake_root, root)
    victim = sorted((root / "metric_cache" / "log_001").glob("*.npz"))[0]
    victim.unlink()
    build_dataset(root, "mini", tmp_path / "ds", small_config, progress=False)
    m = read_manifest(tmp_path / "ds")
    assert m["counts"]["failed_scenes"] == 1 and m["counts"]["scenes"] == 11
    assert m["failures"][0]["token"] == victim.stem and "FileNotFoundError" in m["failures"][0]["reason"]


def test_manifest_is_plain_json(reference_build):
    text = (reference_build / "manifest.json").read_text()
    json.loads(text)
    for p in (reference_build / "shards").glob("*.npz"):
        np.load(p, allow_pickle=False).close()


def test_an_existing_library_can_be_given(reference_build, fake_root, small_config, tmp_path):
    lib = reference_build / "library.npz"
    build_dataset(fake_root, "mini", tmp_path / "ds", small_config, library=lib, progress=False)
    m = read_manifest(tmp_path / "ds")
    assert m["library"]["version"] == read_manifest(reference_build)["library"]["version"]
    assert not (tmp_path / "ds" / "library.npz").exists()
    np.testing.assert_array_equal(load_dataset(tmp_path / "ds")["pdms"], load_dataset(reference_build)["pdms"])


def test_blas_thread_count_does_not_change_the_dataset(reference_build, fake_root, small_config, tmp_path):
    """Byte-identical shards, library and manifest whether BLAS/OpenMP run 1 or 2 threads."""
    from threadpoolctl import threadpool_limits

    for threads in (1, 2):
        with threadpool_limits(limits=threads):
            build_dataset(fake_root, "mini", tmp_path / f"t{threads}", small_config, progress=False)
    _same_dataset(tmp_path / "t1", tmp_path / "t2")
    _same_dataset(reference_build, tmp_path / "t1")
    assert sha256_file(tmp_path / "t1" / "library.npz") == sha256_file(tmp_path / "t2" / "library.npz")


def test_perturbed_humans_join_the_candidates(reference_build, fake_root, small_config, tmp_path):
    from dataclasses import replace

    from dataset.shard_rows import PERTURBED_PREFIX

    cfg = replace(small_config, n_perturbed=6)
    out = tmp_path / "ds"
    assert build_dataset(fake_root, "mini", out, cfg, progress=False).complete
    d, ref = load_dataset(out), load_dataset(reference_build)
    assert read_manifest(out)["config"]["n_perturbed"] == 6
    assert "n_perturbed" not in read_manifest(reference_build)["config"]  # retrieval-only fingerprints unchanged
    np.testing.assert_array_equal(d["n_retrieved"], ref["n_retrieved"])  # retrieval itself is unchanged
    src = d["source_token"].astype(str)
    pert = np.char.startswith(src, PERTURBED_PREFIX)
    assert pert.any() and not pert[:, 0].any()  # sampled like any candidate; row 0 stays the human
    for s, r in zip(*np.nonzero(pert)):  # each is the scene's own human, re-timed and bent: same start, same turn
        tau, human = d["trajectories"][s, r], d["human"][s]
        assert not np.allclose(tau, human)
        assert np.sign(tau[-1, 0]) == np.sign(human[-1, 0]) or abs(human[-1, 0]) < 1e-3
    # the rows' labels follow the same definitions as the retrieved ones
    res = d["human"][:, None] - d["trajectories"]
    np.testing.assert_allclose(d["residual"][..., :2], res[..., :2], atol=1e-5)
    cand = d["side"] != SIDE_HUMAN
    assert np.all((d["pdms"][cand] >= 0.5) == (d["side"][cand] == SIDE_HIGH))
    with pytest.raises(ValueError, match="n_perturbed"):
        DatasetConfig(n_perturbed=-1)
    # an external scorer only scores the exported (retrieved) candidates: refused rather than silently dropped
    from dataset.build import export_candidates

    with pytest.raises(ValueError, match="n_perturbed=6 needs the built-in scorer"):
        build_dataset(fake_root, "mini", tmp_path / "csv", cfg, scores_csv=tmp_path / "s.csv",
                      candidates=tmp_path / "c.npz", progress=False)
    with pytest.raises(ValueError, match="export with n_perturbed=0"):
        export_candidates(fake_root, "mini", tmp_path / "c.npz", cfg, progress=False)
