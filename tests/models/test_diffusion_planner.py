"""mini-diffusion: the focal + nearest-mode loss on a hand-made case, the inference loop's two DDIM steps, mode
metrics, plans with every mode and its score through the plans file, same seed -> same plans, checkpoints,
token-cache reuse, and a short training on a tiny world."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from models.config import tiny
from models.planners.diffusion_config import DiffusionConfig
from models.planners.diffusion_loss import diffusion_loss, nearest_anchor, sigmoid_focal_loss
from models.planners.diffusion_net import MiniDiffusion

# the shrunk encoder of test_planners (same code), so CPU tests take a fraction of a second
SMALL = replace(tiny(), image_size=(28, 56), vit_dim=24, vit_depth=1, vit_heads=2, vit_mlp_dim=48, lora_rank=2,
                d_model=32, n_heads=2, ffn_dim=64, n_layers=1, embed_hidden=32, head_hidden=32, dropout=0.0)


def _quiet(*a, **k):
    pass


def _model(k: int = 3, seed: int = 0, **kw) -> MiniDiffusion:
    torch.manual_seed(seed)
    m = MiniDiffusion(DiffusionConfig(model=SMALL, n_anchors=k, dropout=0.0, **kw))
    t = torch.arange(1, 9, dtype=torch.float32) * 0.5
    speeds = torch.linspace(2.0, 10.0, k)
    anchors = torch.zeros(k, 8, 3)
    anchors[..., 0] = speeds[:, None] * t
    anchors[..., 1] = torch.linspace(-1.0, 1.0, k)[:, None] * t
    m.set_anchors(anchors)
    return m.eval()


# ------------------------------------------------------------------------------------------------ loss


def _focal_by_hand(logit: float, target: float, alpha: float = 0.25, gamma: float = 2.0) -> float:
    p = 1.0 / (1.0 + math.exp(-logit))
    p_t = p if target == 1 else 1 - p
    a_t = alpha if target == 1 else 1 - alpha
    return -a_t * (1 - p_t) ** gamma * math.log(p_t)


def test_sigmoid_focal_loss_is_its_definition():
    logits = torch.tensor([[2.0, -1.0, 0.5], [-3.0, 0.0, 1.5]], dtype=torch.float64)
    targets = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    want = np.mean([_focal_by_hand(float(lg), float(t)) for lg, t in zip(logits.flatten(), targets.flatten())])
    assert float(sigmoid_focal_loss(logits, targets, 0.25, 2.0)) == pytest.approx(want, rel=1e-12)
    # gamma 0, alpha 0.5: half the mean binary cross-entropy
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, targets)
    assert float(sigmoid_focal_loss(logits, targets, 0.5, 0.0)) == pytest.approx(0.5 * float(bce), rel=1e-12)


def test_focal_and_l1_on_the_nearest_mode_only():
    anchors = torch.zeros(3, 8, 2, dtype=torch.float64)
    anchors[0, :, 0] = torch.arange(1, 9) * 1.0  # slow
    anchors[1, :, 0] = torch.arange(1, 9) * 4.0  # fast
    anchors[2, :, 1] = torch.arange(1, 9) * 2.0  # sideways
    target = torch.zeros(1, 8, 3, dtype=torch.float64)
    target[0, :, 0] = torch.arange(1, 9) * 3.5  # nearest: the fast one
    target[0, :, 2] = 0.1
    assert nearest_anchor(anchors, target[..., :2]).tolist() == [1]
    logits = [torch.tensor([[0.3, -0.2, 1.0]], dtype=torch.float64), torch.tensor([[-1.0, 2.0, 0.0]],
                                                                                   dtype=torch.float64)]
    reg1 = torch.zeros(1, 3, 8, 3, dtype=torch.float64)
    reg1[0, 1] = target[0] + 0.5  # layer 1: off by 0.5 everywhere on the nearest mode
    reg1[0, 0] = 100.0  # other modes are never regressed
    reg2 = reg1.clone()
    reg2[0, 1, :, 0] = target[0, :, 0] - 2.0  # layer 2: x off by 2, y and heading exact
    reg2[0, 1, :, 1:] = target[0, :, 1:]
    out = diffusion_loss([reg1, reg2], logits, anchors, target, cls_weight=10.0, reg_weight=8.0, alpha=0.25,
                         gamma=2.0)
    onehot = [0.0, 1.0, 0.0]
    cls = sum(np.mean([_focal_by_hand(float(v), t) for v, t in zip(lg[0], onehot)]) for lg in logits)
    reg = 0.5 + 2.0 / 3.0  # mean |diff| over (8, 3): 0.5 everywhere; then 2 on x only
    assert float(out["cls"]) == pytest.approx(cls, rel=1e-12)
    assert float(out["reg"]) == pytest.approx(reg, rel=1e-12)
    assert float(out["loss"]) == pytest.approx(10 * cls + 8 * reg, rel=1e-12)
    # headings are compared wrapped: 2 pi off is no error
    reg3 = reg2.clone()
    reg3[0, 1, :, 2] += 2 * math.pi
    out3 = diffusion_loss([reg3], logits[1:], anchors, target, cls_weight=10.0, reg_weight=8.0, alpha=0.25,
                          gamma=2.0)
    assert float(out3["reg"]) == pytest.approx(2.0 / 3.0, rel=1e-9)


# ------------------------------------------------------------------------------------------------ the network


def test_sample_noises_to_t8_and_takes_ddim_steps_at_10_then_0(monkeypatch):
    m = _model()
    b, k = 2, 3
    scene = torch.randn(b, SMALL.n_scene_tokens, SMALL.d_model)
    ego, cmd = torch.randn(b, 4), torch.tensor([1, 2])
    noise = torch.randn(b, k, 8, 2)
    calls = []
    preds = [torch.randn(b, k, 8, 3) * 3, torch.randn(b, k, 8, 3) * 3]
    logits = [torch.randn(b, k), torch.randn(b, k)]

    def fake_denoise(scene_, ego_, cmd_, points, t):
        calls.append((points.clone(), t.clone()))
        i = len(calls) - 1
        return [torch.zeros_like(preds[i]), preds[i]], [torch.zeros_like(logits[i]), logits[i]]

    monkeypatch.setattr(m, "denoise", fake_denoise)
    traj, score = m.sample(scene, ego, cmd, noise)
    s = m.schedule
    x0 = m.normalise(m.anchors[..., :2]).expand(b, -1, -1, -1)
    ab8 = float(s.alphas_cumprod[8])
    x = math.sqrt(ab8) * x0 + math.sqrt(1 - ab8) * noise
    assert [c[1].tolist() for c in calls] == [[10, 10], [0, 0]]
    torch.testing.assert_close(calls[0][0], m.denormalise(x.clamp(-1, 1)), rtol=0, atol=1e-5)
    x = s.ddim_step(x, m.normalise(preds[0][..., :2]), 10, 9)
    torch.testing.assert_close(calls[1][0], m.denormalise(x.clamp(-1, 1)), rtol=0, atol=1e-5)
    torch.testing.assert_close(traj, preds[1])  # the last call's last layer, as DiffusionDrive returns it
    torch.testing.assert_close(score, torch.sigmoid(logits[1]))


def test_layers_cascade_offsets_from_their_input_positions():
    m = _model(n_layers=2)
    b = 2
    scene = torch.randn(b, SMALL.n_scene_tokens, SMALL.d_model)
    points = m.anchors[None, :, :, :2].expand(b, -1, -1, -1) + 0.3
    regs, logits = m.denoise(scene, torch.randn(b, 4), torch.tensor([0, 3]), points, torch.tensor([5, 5]))
    assert len(regs) == 2 and regs[0].shape == (b, 3, 8, 3) and logits[1].shape == (b, 3)
    # at init the classification scores start at the focal-loss prior 0.01
    torch.testing.assert_close(torch.sigmoid(logits[0]).mean(), torch.tensor(0.01), rtol=0.5, atol=0)
    # the offsets start at zero: the first layer gives each mode's anchor ("anchor") or its input ("noisy"),
    # the second one the first one's positions
    for r in regs:
        torch.testing.assert_close(r[..., :2], m.anchors[None, :, :, :2].expand(b, -1, -1, -1), rtol=0, atol=0)
    noisy = _model(n_layers=2, offset_from="noisy")
    regs_n, _ = noisy.denoise(scene, torch.randn(b, 4), torch.tensor([0, 3]), points, torch.tensor([5, 5]))
    for r in regs_n:
        torch.testing.assert_close(r[..., :2], points, rtol=0, atol=0)
    # the second layer starts from the first one's positions, detached: no gradient reaches the first regression
    regs[1].sum().backward()
    assert m.layers[0].reg[-1].weight.grad is None
    assert float(m.layers[1].reg[-1].weight.grad.abs().sum()) > 0


def test_encoder_is_frozen_and_tokens_are_float16_values():
    m = _model()
    assert not any(p.requires_grad for p in m.encoder.parameters())
    out = m.encode(torch.randn(1, 4, 3, *SMALL.image_size))
    torch.testing.assert_close(out, out.half().float(), rtol=0, atol=0)


# ------------------------------------------------------------------------------------------------ metrics


def test_mode_metrics_by_hand():
    from models.planners.mode_metrics import final_pose_coverage, min_final_error, mode_diversity, oracle_gap

    modes = np.zeros((1, 3, 8, 3))
    modes[0, 1, -1, :2] = (3.0, 0.0)
    modes[0, 2, -1, :2] = (0.0, 4.0)
    assert mode_diversity(modes) == pytest.approx((3 + 4 + 5) / 3)
    human = np.zeros((1, 8, 3))
    human[0, -1, :2] = (3.0, 1.5)
    assert min_final_error(modes, human)[0] == pytest.approx(1.5)
    assert final_pose_coverage(modes, human, 2.0) == 1.0 and final_pose_coverage(modes, human, 1.0) == 0.0
    g = oracle_gap(np.array([[0.5, 0.9, 0.1], [0.8, 0.2, 0.3]]), np.array([0, 0]))
    assert g == pytest.approx({"chosen": 0.65, "oracle": 0.85, "gap": 0.2})


# ------------------------------------------------------------------------------------------------ plans


@pytest.fixture(scope="module")
def checkpoint(tiny_world, tmp_path_factory):
    from models.planners.diffusion_checkpoint import save_diffusion

    m = _model(k=4)
    with torch.no_grad():  # as after training: offsets that depend on the (noisy) positions the layers see
        for layer in m.layers:
            layer.reg[-1].weight.normal_(0.0, 0.05)
    return save_diffusion(tmp_path_factory.mktemp("md") / "md.pt", m)


def _plan(ck, world, seed, batch_size=4, **kw):
    from models.planners.diffusion_plan import plan_mini_diffusion

    return plan_mini_diffusion(ck, world, "mini", seed=seed, batch_size=batch_size, frame_interval=1, device="cpu",
                               scene_tokens=None, progress=False, **kw)


def test_same_seed_same_plans_without_the_global_rng(checkpoint, tiny_world):
    state = torch.get_rng_state()
    a = _plan(checkpoint, tiny_world, 0)
    assert torch.equal(torch.get_rng_state(), state)  # planning never touches torch's global generator
    torch.manual_seed(123)  # nor depends on it
    b = _plan(checkpoint, tiny_world, 0)
    np.testing.assert_array_equal(a.modes, b.modes)
    np.testing.assert_array_equal(a.scores, b.scores)
    s = len(a.tokens)
    assert a.modes.shape == (s, 4, 8, 3) and a.scores.shape == (s, 4) and a.top.shape == (s, 8, 3)
    np.testing.assert_array_equal(a.top, a.modes[np.arange(s), a.scores.argmax(1)])
    c = _plan(checkpoint, tiny_world, 1)
    assert not np.allclose(c.modes, a.modes)
    # a scene's noise is its own: other batch sizes and subsets give the same plans (up to float rounding)
    d = _plan(checkpoint, tiny_world, 0, batch_size=1, max_scenes=3)
    np.testing.assert_allclose(d.modes, a.modes[:3], rtol=0, atol=1e-5)


def test_modes_with_scores_round_trip_through_the_plans_file(checkpoint, tiny_world, tmp_path):
    from scenes.atomic import write_npz
    from scenes.plans import read_plans, write_plans

    p = _plan(checkpoint, tiny_world, 0)
    modes, scores, names = p.ranked()
    assert np.all(np.diff(scores, axis=1) <= 0)  # by falling score: candidate 0 is the top mode
    np.testing.assert_array_equal(modes[:, 0], p.top)
    rows = np.arange(len(p.tokens))
    for j in range(modes.shape[1]):  # names say which anchor each candidate came from
        src = [int(n.split("-")[1]) for n in names[:, j]]
        np.testing.assert_array_equal(modes[:, j], p.modes[rows, src])
        np.testing.assert_array_equal(scores[:, j], p.scores[rows, src])
    path = write_plans(tmp_path / "modes.npz", p.tokens, modes, names, scores=scores)
    back = read_plans(path)
    np.testing.assert_array_equal(back.trajectories, modes)
    np.testing.assert_array_equal(back.scores, scores)
    np.testing.assert_array_equal(back.names, names)
    np.testing.assert_array_equal(back.tokens, p.tokens)
    # without scores: no `scores` array, the bytes of a plans file as before, read with scores None
    top = write_plans(tmp_path / "top.npz", p.tokens, p.top[:, None])
    old = write_npz(tmp_path / "old.npz", {"tokens": np.asarray(p.tokens).astype(str),
                                           "trajectories": p.top[:, None].astype(np.float32)})
    assert top.read_bytes() == old.read_bytes()
    assert read_plans(top).scores is None
    with pytest.raises(ValueError, match="scores must be finite"):
        write_plans(tmp_path / "bad.npz", p.tokens, modes, scores=np.full(scores.shape, np.nan))
    with pytest.raises(ValueError, match="scores must be finite"):
        write_plans(tmp_path / "bad.npz", p.tokens, modes, scores=scores[:, :2])


# ------------------------------------------------------------------------------------------------ checkpoint, data


def test_checkpoint_round_trip(checkpoint, tmp_path):
    from models.planners.checkpoint import encoder_checksum
    from models.planners.diffusion_checkpoint import is_diffusion_checkpoint, load_diffusion, save_diffusion

    ck = load_diffusion(checkpoint)
    ref = _model(k=4)
    ref.load_state_dict(torch.load(checkpoint, weights_only=True)["model"])
    assert ck.config == ref.dc and ck.extra["encoder_checksum"] == encoder_checksum(ref.encoder)
    for (n, a), (_, b) in zip(sorted(ck.model.state_dict().items()), sorted(ref.state_dict().items())):
        assert torch.equal(a, b), n
    assert is_diffusion_checkpoint(checkpoint) and not is_diffusion_checkpoint(tmp_path / "none.pt")
    bad = save_diffusion(tmp_path / "bad.pt", ref, encoder_checksum="0" * 64)
    with pytest.raises(ValueError, match="checksum"):
        load_diffusion(bad)
    with pytest.raises(ValueError, match="do not fit"):
        ref.set_anchors(torch.zeros(5, 8, 3))


def test_scene_tokens_come_from_the_cache_where_it_has_them(tiny_world):
    from models.planners.data import preprocessing, scene_loader
    from models.planners.diffusion_data import encode_scenes

    m = _model()
    loader = scene_loader(tiny_world, "mini")
    tokens = loader.tokens[:3]
    marker = np.full((SMALL.n_scene_tokens, SMALL.d_model), 0.5, np.float16)
    out = encode_scenes(m, tiny_world, "mini", tokens, frame_interval=1, batch_size=2, device="cpu",
                        progress=False, cached={tokens[1]: marker})
    assert out.dtype == torch.float16 and out.shape == (3, SMALL.n_scene_tokens, SMALL.d_model)
    assert torch.equal(out[1], torch.from_numpy(marker))
    pre = preprocessing(SMALL)
    cams = SMALL.camera_order
    img = pre(loader.get_scene(tokens[2], camera_names=cams).current_frame.cameras.images(cams))
    torch.testing.assert_close(out[2].float(), m.encode(torch.from_numpy(img)[None])[0], rtol=0, atol=2e-3)


def test_training_learns_and_writes_a_checkpoint_that_plans(tiny_world, tmp_path):
    from models.planners.anchors import kmeans_anchors, write_anchors
    from models.planners.checkpoint import save_planner
    from models.planners.config import PlannerConfig
    from models.planners.data import load_planner_data
    from models.planners.diffusion_checkpoint import load_diffusion
    from models.planners.diffusion_train import DiffusionTrainOptions, train_mini_diffusion
    from models.planners.nets import build_planner

    torch.manual_seed(0)
    md = save_planner(tmp_path / "md.pt", build_planner(PlannerConfig(kind="mini-drivor", model=SMALL, bev_weight=0)))
    humans = load_planner_data(tiny_world, "mini", progress=False).target.numpy()
    anchors = write_anchors(tmp_path / "anchors.npz", kmeans_anchors(humans, 3, seed=0, n_init=2))
    opts = DiffusionTrainOptions(epochs=40, batch_size=2, lr=3e-3, weight_decay=0.01, seed=0, warmup=0.0,
                                 grad_clip=1.0)
    res = train_mini_diffusion(tiny_world, "mini", md, anchors, tmp_path / "diff.pt", options=opts, scene_tokens=None,
                               frame_interval=1, val_fraction=0.0, config={"dropout": 0.0}, progress=False,
                               log=_quiet)
    assert res.checkpoint == tmp_path / "diff.pt" and len(res.rows) == 40
    first, last = res.rows[0]["train_loss"], res.rows[-1]["train_loss"]
    assert last < 0.5 * first, (first, last)
    ck = load_diffusion(res.checkpoint)
    assert ck.config.n_anchors == 3 and ck.extra["split"] == "mini"
    np.testing.assert_array_equal(ck.model.anchors.numpy(), kmeans_anchors(humans, 3, seed=0, n_init=2).anchors)
    assert res.rows[-1]["train_cls"] < res.rows[0]["train_cls"]
    # what the regression trains: the mode of each training scene's nearest anchor follows its human, as planned
    p = _plan(res.checkpoint, tiny_world, 0)
    human_by_token = dict(zip(load_planner_data(tiny_world, "mini", progress=False).tokens, humans))
    h = np.stack([human_by_token[t] for t in p.tokens])
    near = nearest_anchor(ck.model.anchors[..., :2], torch.from_numpy(h[..., :2])).numpy()
    err = np.linalg.norm(p.modes[np.arange(len(h)), near, :, :2] - h[..., :2], axis=-1).mean()
    assert err < 1.0, err  # metres, mean over the poses of the training scenes


def test_held_out_metrics_sample_as_planning_does():
    from models.planners.diffusion_data import DiffusionData
    from models.planners.diffusion_plan import sample_batch
    from models.planners.diffusion_train import evaluate_diffusion

    m = _model(k=3)
    s = 5
    torch.manual_seed(3)
    target = m.anchors[torch.tensor([0, 1, 2, 1, 0])].clone()
    target[..., :2] += torch.randn(s, 8, 2)
    data = DiffusionData(tokens=[f"t{i}" for i in range(s)], log_names=["a"] * s,
                         scene_tokens=torch.randn(s, SMALL.n_scene_tokens, SMALL.d_model).half(),
                         ego_status=torch.randn(s, 4), command=torch.zeros(s, dtype=torch.long), target=target)
    got = evaluate_diffusion(m, data, seed=0, batch_size=2)
    modes, scores = sample_batch(m, data.scene_tokens.float(), data.ego_status, data.command, data.tokens, 0)
    top = modes[torch.arange(s), scores.argmax(1)]
    d = torch.linalg.norm(top[..., :2] - target[..., :2], dim=-1)
    final = torch.linalg.norm(modes[:, :, -1, :2] - target[:, None, -1, :2], dim=-1).min(1).values
    assert got["ade"] == pytest.approx(float(d.mean()), rel=1e-5)
    assert got["fde"] == pytest.approx(float(d[:, -1].mean()), rel=1e-5)
    assert got["min_fde"] == pytest.approx(float(final.mean()), rel=1e-5)
    assert got["cover2m"] == pytest.approx(float((final <= 2.0).float().mean()))
