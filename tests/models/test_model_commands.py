"""The model stages end to end on a small synthetic world: train-planner -> plan -> (dataset) -> cache-tokens ->
train, with the real tiny preset."""
from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from drivever.cli import main
from models.config import tiny
from models.token_encoder import ENCODER_FILE
from models.verifier_training import verifier_config


def run(*argv) -> int:
    return main([str(a) for a in argv])


@pytest.fixture(scope="module")
def planners(tiny_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("planners")
    assert run("train-planner", "--data", tiny_world, "--split", "mini", "--planner", "ego-mlp", "--config", "tiny",
               "--out", out / "ego.pt", "--epochs", "2", "--batch-size", "2", "--quiet") == 0
    assert run("train-planner", "--data", tiny_world, "--split", "mini", "--planner", "mini-drivor", "--config",
               "tiny", "--out", out / "md.pt", "--epochs", "1", "--batch-size", "2", "--val-fraction", "0.5",
               "--quiet") == 0
    assert run("train-planner", "--data", tiny_world, "--split", "mini", "--planner", "mini-drivor", "--config",
               "tiny", "--out", out / "md-prior.pt", "--epochs", "1", "--batch-size", "2", "--ego-prior",
               out / "ego.pt", "--quiet") == 0
    return out


def test_train_planner_writes_loadable_checkpoints(planners, tiny_world, capsys):
    from models.planners import load_planner

    ego, md = load_planner(planners / "ego.pt"), load_planner(planners / "md.pt")
    assert ego.config.kind == "ego-mlp" and md.config.kind == "mini-drivor"
    assert md.config.model.image_size == tiny().image_size and md.extra["val_logs"]
    assert len(md.extra["encoder_checksum"]) == 64 and "optimizer" not in md.extra
    assert (planners / "md.pt.run" / "last.pt").is_file() and (planners / "md.pt.run" / "metrics.csv").is_file()
    # --ego-prior: the ego-mlp's network rides along unchanged inside the mini-drivor
    prior = load_planner(planners / "md-prior.pt")
    assert prior.config.prior == "ego-mlp" and md.config.prior == "mlp"
    for k, v in ego.model.net.state_dict().items():
        assert torch.equal(prior.model.prior.state_dict()[k], v), k
    assert run("train-planner", "--data", tiny_world, "--split", "mini", "--planner", "mini-drivor", "--out",
               planners / "x.pt", "--ego-prior", planners / "md.pt", "--epochs", "1", "--quiet") != 0
    assert "is a mini-drivor planner; it must be an ego-mlp" in capsys.readouterr().err


def test_plan_writes_what_score_reads(planners, tiny_world, tmp_path):
    from scenes.plans import read_plans
    from scoring.split_scoring import score_split, summarise

    for name in ("constant-velocity", planners / "ego.pt", planners / "md.pt"):
        out = tmp_path / "plans.npz"
        assert run("plan", "--planner", name, "--data", tiny_world, "--split", "mini", "--out", out, "--quiet") == 0
        with np.load(out, allow_pickle=False) as z:
            tokens, traj = z["tokens"], z["trajectories"]
        assert traj.dtype == np.float32 and traj.shape == (len(tokens), 1, 8, 3) and len(tokens) > 0
        assert len(read_plans(out).by_token()) == len(tokens)
        if name == "constant-velocity":  # equals the scorer's own constant-velocity agent
            ours = summarise(score_split(tiny_world, "mini", str(out), progress=False))
            ref = summarise(score_split(tiny_world, "mini", "constant-velocity", progress=False))
            assert ours["scenes"] == ref["scenes"] > 0
            assert ours["mean"]["score"] == pytest.approx(ref["mean"]["score"], abs=1e-6)


def test_plan_writes_the_reference_agents_of_the_metric_cache(tiny_world, tmp_path):
    """human: the logged future; pdm-closed: the cache's PDM-Closed plan; both score as `drivever score`'s agents."""
    from scenes.metric_cache import cache_path, load_metric_cache
    from scenes.plans import read_plans
    from scoring.split_scoring import score_split, summarise

    for agent in ("human", "pdm-closed"):
        out = tmp_path / f"{agent}.npz"
        assert run("plan", "--planner", agent, "--data", tiny_world, "--split", "mini", "--scene-filter", "all",
                   "--out", out, "--quiet") == 0
        plans = read_plans(out)
        ours = score_split(tiny_world, "mini", str(out), progress=False)
        ref = score_split(tiny_world, "mini", agent, progress=False)
        assert summarise(ours)["scenes"] == summarise(ref)["scenes"] == len(plans.tokens) > 0
        assert summarise(ours)["mean"]["score"] == pytest.approx(summarise(ref)["mean"]["score"], abs=1e-6)
        logs = {r["token"]: r["log_name"] for r in ref}
        cache = load_metric_cache(cache_path(tiny_world, logs[plans.tokens[0]], plans.tokens[0]))
        if agent == "human":
            np.testing.assert_array_equal(plans.trajectories[0, 0], cache.human_trajectory.astype(np.float32))


def test_plan_with_blank_cameras_feeds_the_camera_planner_grey_images(planners, tiny_world, tmp_path, capsys):
    from models.planners import load_planner, preprocessing
    from models.planners.data import scene_loader
    from runtime.contract import BLANK_RGB
    from scenes.plans import read_plans

    seen, blank = tmp_path / "seen.npz", tmp_path / "blank.npz"
    for out, extra in ((seen, []), (blank, ["--blank-cameras"])):
        assert run("plan", "--planner", planners / "md.pt", "--data", tiny_world, "--split", "mini", "--scene-filter",
                   "all", "--out", out, "--quiet", *extra) == 0
    a, b = read_plans(seen), read_plans(blank)
    assert list(a.tokens) == list(b.tokens) and not np.allclose(a.trajectories, b.trajectories)
    # by definition: the planner's forward pass on mean-grey images of the cameras' sizes, the scene's ego status
    md = load_planner(planners / "md.pt").model.eval()
    cams = tuple(md.pc.model.camera_order)
    scene = scene_loader(tiny_world, "mini", 1, (str(b.tokens[0]),)).get_scene(str(b.tokens[0]), camera_names=cams)
    images = {c: np.full_like(img, BLANK_RGB) for c, img in scene.current_frame.cameras.images(cams).items()}
    status = scene.current_frame.ego_status
    with torch.no_grad():
        want, _ = md(torch.from_numpy(status.as_vector()[None]), torch.tensor([status.command]),
                     torch.from_numpy(preprocessing(md.pc.model)(images)[None]))
    np.testing.assert_allclose(b.trajectories[0, 0], want[0].numpy(), rtol=0, atol=1e-5)
    # a planner without cameras has nothing to blank
    for planner in ("human", "constant-velocity", planners / "ego.pt"):
        assert run("plan", "--planner", planner, "--data", tiny_world, "--split", "mini", "--out",
                   tmp_path / "x.npz", "--blank-cameras", "--quiet") == 2
        assert "has no cameras" in capsys.readouterr().err


def test_cache_tokens_then_train_driver(planners, tiny_world, tmp_path):
    from dataset import TokenCache, build_dataset, load_dataset
    from dataset.config import DatasetConfig
    from models.checkpoint import load_checkpoint
    from models.token_encoder import TorchSceneEncoder
    from models.planners import load_encoder
    from scenes.loader import SceneLoader
    from scenes.dataclasses import SceneFilter

    ds = tmp_path / "ds"
    assert build_dataset(tiny_world, "mini", ds, DatasetConfig(n_candidates=5, n_half=2, state_clusters=1, seed=0,
                                                        exclude_same_log=False),
                         progress=False).complete
    assert run("cache-tokens", "--data", tiny_world, "--split", "mini", "--encoder", planners / "md.pt",
               "--out", ds, "--quiet") == 0
    enc, checksum = load_encoder(planners / "md.pt")
    cache = TokenCache(ds, checksum)
    tokens = [str(t) for t in load_dataset(ds)["tokens"]]
    assert cache.shape == (64, tiny().d_model) and len(cache) == len(tokens)
    loader = SceneLoader(tiny_world, "mini", SceneFilter(frame_interval=1))
    images = loader.get_scene(tokens[0], camera_names=enc.cfg.camera_order).current_frame.cameras.images(
        enc.cfg.camera_order)
    np.testing.assert_allclose(cache[tokens[0]].astype(np.float32), TorchSceneEncoder(enc)(images), atol=2e-3,
                               rtol=2e-3)  # float16 storage
    assert load_encoder(cache_dir_of(ds, checksum) / ENCODER_FILE)[1] == checksum

    out = tmp_path / "v.pt"
    assert run("train", "--dataset", ds, "--config", "tiny", "--out", out, "--epochs", "2", "--batch-size", "2",
               "--val-fraction", "0.5", "--target", "residual") == 0
    ck = load_checkpoint(out)
    assert ck.config.refine_target == "residual" and ck.extra["encoder_checksum"] == checksum
    for k, v in enc.state_dict().items():  # DriveVer carries the encoder that made the cached tokens
        torch.testing.assert_close(ck.model.encoder.state_dict()[k], v, rtol=0, atol=0)
    with open(str(out) + ".run/metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and {"val_auroc", "val_acc75", "val_cos", "seconds"} <= set(rows[0])
    # resume: one epoch now, the rest later -> the same weights as two straight
    run_dir = tmp_path / "r"
    args = ["train", "--dataset", ds, "--config", "tiny", "--out", tmp_path / "v2.pt", "--epochs", "2",
            "--batch-size", "2", "--val-fraction", "0.5", "--target", "residual", "--run-dir", run_dir]
    assert run(*args, "--stop-after", "1") == 0 and not (tmp_path / "v2.pt").exists()
    assert run(*args, "--resume") == 0
    a, b = load_checkpoint(out).model.state_dict(), load_checkpoint(tmp_path / "v2.pt").model.state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)


def cache_dir_of(ds, checksum):
    from dataset.token_cache import cache_dir

    return cache_dir(ds, checksum)


def test_verifier_config_checks_the_encoder():
    from dataclasses import replace

    cfg = verifier_config("tiny", replace(tiny(), layerscale_init=0.1), "direction")
    assert cfg.layerscale_init == 0.1 and cfg.refine_target == "direction"
    with pytest.raises(ValueError, match="d_model"):
        verifier_config("tiny", replace(tiny(), d_model=64, n_heads=4), "direction")
