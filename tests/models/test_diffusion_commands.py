"""mini-diffusion through the command line: `drivever anchors`, `train-planner --planner mini-diffusion` and
`plan --modes` on a tiny world; flags that do not apply to a planner kind are refused."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from drivever.cli import main
from models.config import tiny

# the shrunk encoder of test_diffusion_planner (same code), so the CLI trains in seconds
SMALL = replace(tiny(), image_size=(28, 56), vit_dim=24, vit_depth=1, vit_heads=2, vit_mlp_dim=48, lora_rank=2,
                d_model=32, n_heads=2, ffn_dim=64, n_layers=1, embed_hidden=32, head_hidden=32, dropout=0.0)
EPOCHS = 3


@pytest.fixture(scope="module")
def trained(tiny_world, tmp_path_factory):
    """(folder, mini-drivor encoder checkpoint, anchors, mini-diffusion checkpoint), the last two made by the CLI."""
    from models.planners.checkpoint import save_planner
    from models.planners.config import PlannerConfig
    from models.planners.nets import build_planner

    d = tmp_path_factory.mktemp("md_cli")
    torch.manual_seed(0)
    encoder = save_planner(d / "mini-drivor.pt", build_planner(PlannerConfig(kind="mini-drivor", model=SMALL,
                                                                             bev_weight=0)))
    assert main(["anchors", "--data", str(tiny_world), "--split", "mini", "--k", "3", "--n-init", "2",
                 "--out", str(d / "anchors.npz"), "--quiet"]) == 0
    assert main(["train-planner", "--data", str(tiny_world), "--split", "mini", "--planner", "mini-diffusion",
                 "--encoder", str(encoder), "--anchors", str(d / "anchors.npz"), "--out", str(d / "diff.pt"),
                 "--epochs", str(EPOCHS), "--batch-size", "4", "--lr", "0.001", "--warmup", "0.1",
                 "--grad-clip", "1", "--threads", "1", "--quiet"]) == 0
    return d, encoder, d / "anchors.npz", d / "diff.pt"


def test_train_planner_trains_mini_diffusion_with_the_loop_flags(trained):
    from models.planners.anchors import read_anchors
    from models.planners.checkpoint import encoder_checksum, load_encoder
    from models.planners.diffusion_checkpoint import load_diffusion

    d, encoder, anchors, ckpt = trained
    ck = load_diffusion(ckpt)
    assert ck.extra["options"] == {"epochs": EPOCHS, "batch_size": 4, "lr": 0.001, "weight_decay": 0.01, "seed": 0,
                                   "warmup": 0.1, "grad_clip": 1.0}
    assert len(ck.extra["metrics"]) == EPOCHS and ck.config.n_anchors == 3 and ck.config.model == SMALL
    np.testing.assert_array_equal(ck.model.anchors.numpy(), read_anchors(anchors).anchors)
    enc, checksum = load_encoder(encoder)  # the frozen encoder is mini-drivor's, unchanged by training
    assert encoder_checksum(ck.model.encoder) == checksum
    for k, v in enc.state_dict().items():
        assert torch.equal(ck.model.encoder.state_dict()[k], v), k
    assert (Path(str(ckpt) + ".run") / "metrics.csv").is_file()


def test_plan_writes_the_top_mode_or_every_mode_with_its_score(trained, tiny_world, tmp_path):
    from models.planners.diffusion_plan import plan_mini_diffusion
    from scenes.plans import read_plans

    _, _, _, ckpt = trained
    base = ["plan", "--planner", str(ckpt), "--data", str(tiny_world), "--split", "mini", "--scene-filter", "all",
            "--quiet"]
    assert main(base + ["--out", str(tmp_path / "top.npz")]) == 0
    assert main(base + ["--out", str(tmp_path / "modes.npz"), "--modes"]) == 0
    assert main(base + ["--out", str(tmp_path / "again.npz"), "--modes"]) == 0
    assert main(base + ["--out", str(tmp_path / "batch2.npz"), "--modes", "--batch-size", "2"]) == 0
    assert main(base + ["--out", str(tmp_path / "seed1.npz"), "--modes", "--seed", "1"]) == 0
    top, modes = read_plans(tmp_path / "top.npz"), read_plans(tmp_path / "modes.npz")
    assert top.trajectories.shape[1] == 1 and top.scores is None and top.names is None
    s = len(modes.tokens)
    assert modes.trajectories.shape == (s, 3, 8, 3) and modes.scores.shape == (s, 3) and modes.names.shape == (s, 3)
    assert list(modes.tokens) == list(top.tokens)
    # what the library plans, ranked: candidate 0 is the top mode, scores fall, names say which anchor
    direct = plan_mini_diffusion(ckpt, tiny_world, "mini", seed=0, batch_size=16, frame_interval=1, device="cpu",
                                 scene_tokens=None, progress=False)
    np.testing.assert_array_equal(top.trajectories[:, 0], direct.top)
    np.testing.assert_array_equal(modes.trajectories[:, 0], direct.top)
    assert np.all(np.diff(modes.scores, axis=1) <= 0)
    for i in range(s):
        anchor = [int(n.split("-")[1]) for n in modes.names[i]]
        assert sorted(anchor) == [0, 1, 2]
        np.testing.assert_array_equal(modes.trajectories[i], direct.modes[i, anchor])
        np.testing.assert_array_equal(modes.scores[i], direct.scores[i, anchor])
    # the same seed gives the same plans (the same bytes; another batch size the same noise, so the same plans up
    # to float rounding of the batched matmuls); another seed other noise
    assert (tmp_path / "modes.npz").read_bytes() == (tmp_path / "again.npz").read_bytes()
    np.testing.assert_allclose(read_plans(tmp_path / "batch2.npz").trajectories, modes.trajectories, rtol=0, atol=1e-4)
    assert not np.array_equal(read_plans(tmp_path / "seed1.npz").trajectories, modes.trajectories)


def test_flags_that_do_not_apply_are_refused(trained, tiny_world, tmp_path, capsys):
    from stages.train_planner import TrainPlannerOptions

    d, encoder, anchors, ckpt = trained
    common = dict(data=Path(tiny_world), split="mini", out=tmp_path / "x.pt")
    with pytest.raises(ValueError, match="needs --encoder"):
        TrainPlannerOptions(planner="mini-diffusion", anchors=anchors, **common)
    for kw, flag_name in ((dict(bev_weight=0.0), "--bev-weight"), (dict(config="paper"), "--config"),
                          (dict(ego_prior=encoder), "--ego-prior")):
        with pytest.raises(ValueError, match=f"{flag_name} do not apply to mini-diffusion"):
            TrainPlannerOptions(planner="mini-diffusion", encoder=encoder, anchors=anchors, **common, **kw)
    with pytest.raises(ValueError, match="--anchors, --token-cache apply to mini-diffusion only, not to ego-mlp"):
        TrainPlannerOptions(planner="ego-mlp", anchors=anchors, token_cache=d, **common)
    argv = ["train-planner", "--data", str(tiny_world), "--split", "mini", "--planner", "mini-diffusion",
            "--encoder", str(encoder), "--anchors", str(anchors), "--out", str(tmp_path / "x.pt"), "--loss", "l2"]
    assert main(argv) == 2
    assert "--loss do not apply to mini-diffusion" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()
    plan = ["plan", "--planner", "constant-velocity", "--data", str(tiny_world), "--split", "mini", "--quiet",
            "--out", str(tmp_path / "cv.npz")]
    for extra in (["--modes"], ["--seed", "3"]):
        assert main(plan + extra) == 2
        assert f"{extra[0]} apply to a mini-diffusion checkpoint" in capsys.readouterr().err
    assert main(["plan", "--planner", str(ckpt), "--data", str(tiny_world), "--split", "mini", "--quiet",
                 "--out", str(tmp_path / "b.npz"), "--blank-cameras"]) == 2
    assert "blank_cameras" in capsys.readouterr().err
    assert not any(tmp_path.glob("*.npz"))
