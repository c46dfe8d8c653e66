"""The dataset builder on the synthetic world's own output (2 small logs): the real code path end to end."""
import numpy as np
import pytest

from dataset.build import build_dataset
from dataset.config import DatasetConfig
from dataset.reader import load_dataset, read_manifest
from dataset.sampling import SIDE_HUMAN
from dataset.stats import dataset_stats
from dataset.token_cache import TokenCache, build_token_cache


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from scenes.world.generate import generate_split
    from scoring.pdm_closed import add_pdm_closed_reference

    root = tmp_path_factory.mktemp("world")
    generate_split(root, "navtrain", num_logs=3, seed=0, image_size=(64, 36), progress=False,  # log 1 has no route
                   finalize_cache=add_pdm_closed_reference)
    return root


def test_world_build_labels_and_token_cache(world, tmp_path):
    cfg = DatasetConfig(n_candidates=16, n_half=4, state_clusters=2, seed=0)
    r = build_dataset(world, "navtrain", tmp_path / "ds", cfg, progress=False)
    assert r.complete
    m = read_manifest(tmp_path / "ds")
    d = load_dataset(tmp_path / "ds", verify=True)
    S = len(d["tokens"])
    assert S > 10 and m["counts"]["failed_scenes"] == 0
    assert d["trajectories"].shape == (S, 9, 8, 3)
    thr = m["thresholds"]["human_pdms"]["value"]
    assert 0.0 < thr <= 1.0 and thr == pytest.approx(np.nanmean(d["pdms"][:, 0]))
    cand = d["side"] != SIDE_HUMAN
    np.testing.assert_array_equal(d["p_gt"][cand], (d["pdms"][cand] <= thr).astype(np.int8))
    assert np.all(d["p_gt"][~cand] == 0)
    u = d["u_gt"].reshape(S, 9, -1)
    np.testing.assert_allclose(np.linalg.norm(u[d["u_mask"]], axis=-1), 1.0, atol=1e-5)
    assert not np.any(d["source_token"][:, 1:] == d["tokens"][:, None])
    st = dataset_stats(tmp_path / "ds")
    assert st["counts"]["scenes"] == S and st["build_time"]["seconds"]["score"] > 0

    def encoder(images):
        return np.tile(np.array([images[c].mean() for c in images])[:, None, None], (1, 16, 256)).reshape(64, 256)

    build_token_cache(tmp_path / "ds", world, "navtrain", encoder, "mean-colour", token_shape=(64, 256),
                      progress=False)
    tc = TokenCache(tmp_path / "ds", "mean-colour")
    assert len(tc) == S and tc[str(d["tokens"][0])].dtype == np.float16
