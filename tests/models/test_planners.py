"""Base planners: constant-velocity equals the scorer's agent, image preprocessing equals the runtime's, BEV
targets, checkpoints, encoder checksums, and an exactly resumable training loop."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from models.config import tiny
from models.planners import (PlannerTrainOptions, build_planner, constant_velocity, encoder_checksum,
                             fit_planner, imitation_loss, load_encoder, load_planner, load_planner_data, preprocessing,
                             save_encoder, save_planner, split_by_log)
from models.planners.config import BEV_CHANNELS, PlannerConfig, bev_grid
from models.planners.data import bev_target, scene_loader

# a very small mini-drivor (same code, shrunk) so CPU tests take a fraction of a second
SMALL = replace(tiny(), image_size=(28, 56), vit_dim=24, vit_depth=1, vit_heads=2, vit_mlp_dim=48, lora_rank=2,
                d_model=32, n_heads=2, ffn_dim=64, n_layers=1, embed_hidden=32, head_hidden=32, dropout=0.0)


def _quiet(*a, **k):
    pass


@pytest.fixture(scope="module")
def world_data(tiny_world):
    return load_planner_data(tiny_world, "mini", SMALL, with_images=True, with_bev=True, progress=False)


def test_constant_velocity_matches_the_scorers_agent(tiny_world):
    from scenes.metric_cache import cache_path, load_metric_cache
    from scoring.split_scoring import constant_velocity_trajectory

    loader = scene_loader(tiny_world, "mini")
    assert len(loader.tokens) >= 2
    for t in loader.tokens:
        ego = loader.get_scene(t).current_frame.ego_status.as_vector()
        ours = constant_velocity(torch.from_numpy(ego)[None].double())[0].numpy()
        ref = constant_velocity_trajectory(load_metric_cache(cache_path(tiny_world, loader.log_name(t), t)))
        np.testing.assert_allclose(ours, ref, atol=1e-5)


def test_images_equal_the_runtime_preprocessing(tiny_world, world_data):
    loader = scene_loader(tiny_world, "mini")
    pre = preprocessing(SMALL)
    for i in (0, len(world_data) - 1):
        t = world_data.tokens[i]
        ref = pre(loader.get_scene(t, camera_names=SMALL.camera_order).current_frame.cameras.images(SMALL.camera_order))
        got = world_data.batch(torch.tensor([i]))["images"][0].numpy()
        assert got.shape == (4, 3, 28, 56) and got.dtype == np.float32
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)


def test_scene_arrays_and_bev_targets(tiny_world, world_data):
    d = world_data
    s = len(d)
    assert d.ego_status.shape == (s, 4) and d.command.shape == (s,) and d.target.shape == (s, 8, 3)
    assert d.bev.shape == (s, len(BEV_CHANNELS), *bev_grid())
    assert float(d.bev.min()) >= 0.0 and float(d.bev.max()) <= 1.0
    # the ego stands on the drivable map: the cell holding (x, y) = (0, 0) is mostly drivable
    gx0, gy0 = 2, bev_grid()[1] // 2  # x in [0, 4), y in [0, 4)
    assert float(d.bev[:, 0, gx0, gy0 - 1:gy0 + 1].mean()) > 0.5
    # the human future of the scene's log: first pose ahead of the ego at speed > 0
    moving = d.ego_status[:, 0] > 1.0
    assert torch.all(d.target[moving, 0, 0] > 0)


def test_bev_target_of_a_hand_made_cache():
    from types import SimpleNamespace

    from scenes.metric_cache import MapPolygon, Observation

    square = MapPolygon("a", "lane", np.array([[100.0, 48.0], [140.0, 48.0], [140.0, 52.0], [100.0, 52.0]]))
    obs = Observation(tokens=("car",), types=("vehicle",), length=np.array([4.0]), width=np.array([4.0]),
                      height=np.array([1.5]), present=np.array([[True]]), x=np.array([[122.0]]),
                      y=np.array([[50.0]]), heading=np.array([[0.0]]), vx=np.zeros((1, 1)), vy=np.zeros((1, 1)))
    ego = np.zeros(11)
    ego[:3] = (100.0, 50.0, 0.0)  # at the lane's start, heading +x
    cache = SimpleNamespace(ego_state=ego, map_polygons=(square,), route_lane_ids=("a",), observation=obs)
    b = bev_target(cache)
    # lane: x in [0, 40) m, y in [-2, 2) m -> cells x 2..11, y cells 3 and 4 half covered each (cv2 fills edge
    # pixels, so an upper edge may gain one 0.5 m pixel: 5/8 instead of 4/8)
    assert np.all(b[0, 2:12, 3] == 0.5) and np.all((b[0, 2:12, 4] >= 0.5) & (b[0, 2:12, 4] <= 0.625))
    assert b[0].sum() == b[0, 2:12, 3:5].sum()
    np.testing.assert_array_equal(b[1], b[0])  # the lane is on the route
    # the car: x in [20, 24) m, y in [-2, 2) m
    assert b[2, 7, 3] == 0.5 and 0.5 <= b[2, 7, 4] <= 0.625 and 1.0 <= b[2].sum() <= 4.5 ** 2 / 16


def test_planner_shapes_loss_and_checkpoint_roundtrip(tmp_path):
    torch.manual_seed(0)
    b = 3
    ego, cmd = torch.randn(b, 4), torch.tensor([0, 1, 3])
    images = torch.randn(b, 4, 3, *SMALL.image_size)
    for kind in ("ego-mlp", "mini-drivor"):
        pc = PlannerConfig(kind=kind, model=SMALL, mlp_hidden=16, mlp_layers=2)
        net = build_planner(pc).eval()
        traj, bev = net(ego, cmd, images)
        assert traj.shape == (b, 8, 3)
        assert (bev is None) == (kind == "ego-mlp")
        if bev is not None:
            assert bev.shape == (b, len(BEV_CHANNELS), *bev_grid())
        save_planner(tmp_path / f"{kind}.pt", net, note="x")
        ck = load_planner(tmp_path / f"{kind}.pt")
        assert ck.config == pc and ck.extra["note"] == "x"
        torch.testing.assert_close(ck.model(ego, cmd, images)[0], traj)
        assert PlannerConfig.from_dict(pc.to_dict()) == pc
    # headings compare wrapped: +pi and -pi are the same heading
    a, c = torch.zeros(1, 8, 3), torch.zeros(1, 8, 3)
    a[..., 2], c[..., 2] = np.pi - 1e-4, -np.pi + 1e-4
    assert imitation_loss(a, c, torch.tensor([30.0, 10.0, 1.0])) < 1e-3
    with pytest.raises(ValueError, match="planner kind"):
        PlannerConfig(kind="constant-velocity", model=SMALL)
    with pytest.raises(ValueError, match="head_init_std must be >= 0, got -0.1"):
        PlannerConfig(kind="mini-drivor", model=SMALL, head_init_std=-0.1)


def test_encoder_checksum_and_files(tmp_path):
    torch.manual_seed(0)
    net = build_planner(PlannerConfig(kind="mini-drivor", model=SMALL))
    c0 = encoder_checksum(net.encoder)
    assert c0 == encoder_checksum(net.encoder) and len(c0) == 64
    save_planner(tmp_path / "p.pt", net)
    enc, c = load_encoder(tmp_path / "p.pt")
    assert c == c0 and not any(p.requires_grad for p in enc.parameters())
    save_encoder(tmp_path / "e.pt", enc)
    assert load_encoder(tmp_path / "e.pt")[1] == c0
    with torch.no_grad():
        net.encoder.neck.bias.add_(1e-3)
    assert encoder_checksum(net.encoder) != c0
    save_planner(tmp_path / "ego.pt", build_planner(PlannerConfig(kind="ego-mlp", model=SMALL)))
    with pytest.raises(ValueError, match="no image encoder"):
        load_encoder(tmp_path / "ego.pt")


def test_split_by_log_holds_out_whole_logs():
    logs = ["a"] * 3 + ["b"] * 2 + ["c"] * 4 + ["d"]
    is_val, val = split_by_log(logs, 0.25, seed=1)
    assert len(val) == 1 and all((lg in val) == v for lg, v in zip(logs, is_val))
    assert split_by_log(logs, 0.25, seed=1)[1] == val
    assert not split_by_log(logs, 0.0)[0].any()


def test_training_learns_and_resume_continues_the_schedule(world_data, tmp_path):
    pc = PlannerConfig(kind="mini-drivor", model=SMALL, bev_weight=0.5)
    opts = PlannerTrainOptions(epochs=3, batch_size=2, lr=1e-3)

    def fresh():
        torch.manual_seed(0)
        return build_planner(pc)

    rows = fit_planner(fresh(), world_data, tmp_path / "a", opts, val_data=world_data, log=_quiet)
    assert [r["epoch"] for r in rows] == [0, 1, 2] and "val_ade" in rows[0] and rows[0]["train_bev"] > 0
    # one epoch, stop, then resume: the same weights and the same learning rates as three epochs straight
    assert len(fit_planner(fresh(), world_data, tmp_path / "b", opts, stop_after=1, log=_quiet)) == 1
    with pytest.raises(ValueError, match="options"):
        fit_planner(fresh(), world_data, tmp_path / "b", replace(opts, lr=5e-4), resume=True, log=_quiet)
    rows_b = fit_planner(fresh(), world_data, tmp_path / "b", opts, resume=True, log=_quiet)
    assert [r["lr"] for r in rows_b] == [r["lr"] for r in rows]
    a = torch.load(tmp_path / "a" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "last.pt", weights_only=True)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)
    # ego-mlp fits the human futures better than standing still
    torch.manual_seed(0)
    mlp = build_planner(PlannerConfig(kind="ego-mlp", model=SMALL))
    rows = fit_planner(mlp, world_data, tmp_path / "m", PlannerTrainOptions(epochs=30, batch_size=4, lr=3e-3),
                         val_data=world_data, log=_quiet)
    assert rows[-1]["val_l1"] < 0.5 * rows[0]["val_l1"]


def test_mini_drivor_on_an_ego_mlp_prior_starts_as_it_and_keeps_it_frozen(world_data, tmp_path):
    """prior "ego-mlp": with head_init_std 0 (the default) the untrained planner's trajectories are the ego-mlp's
    (its head starts at zero); with a std the head's last layer has it and the start is near the prior; training
    moves the image decoder but never the copied ego-mlp."""
    from stages.train_planner import TrainPlannerOptions

    torch.manual_seed(0)
    ego = build_planner(PlannerConfig(kind="ego-mlp", model=SMALL)).eval()
    b = world_data.batch(torch.arange(len(world_data)))
    near = build_planner(PlannerConfig(kind="mini-drivor", model=SMALL, prior="ego-mlp", head_init_std=0.002))
    near.load_ego_prior(ego)
    assert near.head[-1].weight.std().item() == pytest.approx(0.002, rel=0.2)
    md = build_planner(PlannerConfig(kind="mini-drivor", model=SMALL, prior="ego-mlp"))
    md.load_ego_prior(ego)
    with torch.no_grad():
        want = ego(b["ego_status"], b["command"])[0]
        torch.testing.assert_close(md.eval()(b["ego_status"], b["command"], b["images"])[0], want,
                                   rtol=0, atol=1e-6)
        start = (near.eval()(b["ego_status"], b["command"], b["images"])[0] - want) / near.traj_scale
    assert 0 < start.abs().mean() < 0.05  # traj_scale units: a small offset from the prior, not zero
    fit_planner(md, world_data, tmp_path / "run", PlannerTrainOptions(epochs=2, batch_size=2, lr=1e-3), log=_quiet)
    for k, v in ego.net.state_dict().items():
        assert torch.equal(md.prior.state_dict()[k], v), k
    assert md.head[-1].weight.abs().sum() > 0
    with torch.no_grad():
        moved = md.eval()(b["ego_status"], b["command"], b["images"])[0]
    assert (moved - want).abs().max() > 1e-4
    save_planner(tmp_path / "md.pt", md)
    ck = load_planner(tmp_path / "md.pt")
    assert ck.config.prior == "ego-mlp"
    with torch.no_grad():
        torch.testing.assert_close(ck.model(b["ego_status"], b["command"], b["images"])[0], moved)
    # what is refused
    with pytest.raises(ValueError, match="prior='ego-mlp'"):
        build_planner(PlannerConfig(kind="mini-drivor", model=SMALL)).load_ego_prior(ego)
    with pytest.raises(ValueError, match="does not match"):
        md.load_ego_prior(build_planner(PlannerConfig(kind="ego-mlp", model=SMALL, mlp_hidden=16)))
    with pytest.raises(ValueError, match="must be an ego-mlp"):
        md.load_ego_prior(md)
    with pytest.raises(ValueError, match="mini-drivor option"):
        PlannerConfig(kind="ego-mlp", model=SMALL, prior="ego-mlp")
    with pytest.raises(ValueError, match="prior must be one of"):
        PlannerConfig(kind="mini-drivor", model=SMALL, prior="big")
    with pytest.raises(ValueError, match="ego_prior is a mini-drivor option"):
        TrainPlannerOptions(data=tmp_path, planner="ego-mlp", out=tmp_path / "e.pt", ego_prior=tmp_path / "md.pt")


def test_the_l2_loss_trains_and_the_l1_is_still_reported():
    """planner_loss: loss = the chosen imitation term + bev_weight x BEV BCE (by definition); "l1" is always the L1."""
    from models.planners.train import planner_loss

    torch.manual_seed(0)
    net = build_planner(PlannerConfig(kind="mini-drivor", model=SMALL, bev_weight=0.5)).eval()
    b = {"ego_status": torch.randn(2, 4), "command": torch.tensor([0, 2]), "target": torch.randn(2, 8, 3),
         "images": torch.randn(2, 4, 3, *SMALL.image_size), "bev": torch.rand(2, len(BEV_CHANNELS), *bev_grid())}
    with torch.no_grad():
        pred, bev = net(b["ego_status"], b["command"], b["images"])
        bce = torch.nn.functional.binary_cross_entropy_with_logits(bev, b["bev"])
        for kind in ("l1", "l2"):
            terms = planner_loss(net, b, kind=kind)
            want = imitation_loss(pred, b["target"], net.traj_scale, kind) + 0.5 * bce
            torch.testing.assert_close(terms["loss"], want)
            torch.testing.assert_close(terms["l1"], imitation_loss(pred, b["target"], net.traj_scale))
    with pytest.raises(ValueError, match="imitation loss 'l3'"):
        imitation_loss(pred, b["target"], net.traj_scale, "l3")
