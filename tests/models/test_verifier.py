"""DriveVer on the tiny config: shapes, ranges, candidate independence, the ONNX-form heads; paper size."""
from __future__ import annotations

import copy
from dataclasses import replace

import pytest
import torch

from models.config import paper, tiny
from models.refine import RefineOptions, refine
from models.verifier import ConfidenceGraph, DriveVer, EncoderGraph, RefinementGraph, parameter_breakdown


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return DriveVer(tiny()).eval()


def _inputs(cfg, b=2, k=6, seed=1):
    g = torch.Generator().manual_seed(seed)
    tokens = torch.randn(b, cfg.n_scene_tokens, cfg.d_model, generator=g)
    cand = torch.randn(b, k, 8, 3, generator=g) * torch.tensor([10.0, 3.0, 0.3])
    status = torch.randn(b, 4, generator=g)
    command = torch.randint(0, 4, (b,), generator=g)
    return tokens, cand, status, command


def test_paper_parameter_count_is_34m():
    with torch.device("meta"):  # no memory for weights or activations
        m = DriveVer(paper())
    parts = parameter_breakdown(m)
    print("\nDriveVer paper parameter breakdown:")
    for name, n in parts.items():
        print(f"  {name:40s} {n:>12,}")
    assert abs(parts["total"] - 34_000_000) <= 1_000_000
    assert parts["encoder total"] == 23_756_032  # drivor-reference.md section 4
    assert parts["encoder.lora (q, v)"] == 589_824 and parts["encoder.neck"] == 98_560


def test_encoder_shapes(model):
    cfg = model.cfg
    images = torch.randn(2, 4, 3, *cfg.image_size)
    with torch.no_grad():
        tokens = EncoderGraph(model)(images)
    assert tokens.shape == (2, 64, cfg.d_model) and torch.isfinite(tokens).all()
    # camera-major: changing camera 2's image changes only tokens 32..47
    images2 = images.clone()
    images2[:, 2] += 1.0
    with torch.no_grad():
        diff = (EncoderGraph(model)(images2) - tokens).abs().amax(dim=(0, 2))
    s = cfg.scene_registers
    assert (diff[2 * s:3 * s] > 0).all() and (diff[:2 * s] == 0).all() and (diff[3 * s:] == 0).all()


def test_encoder_rejects_wrong_image_size(model):
    with pytest.raises(Exception, match="image size"):
        model.encoder(torch.zeros(1, 4, 3, 28, 28))


def test_training_forward_shapes_and_ranges(model):
    tokens, cand, status, command = _inputs(model.cfg)
    with torch.no_grad():
        out = model(tokens, cand, status, command)
    assert out.p.shape == out.logit.shape == (2, 6) and out.u.shape == (2, 6, 8, 3)
    assert ((out.p >= 0) & (out.p <= 1)).all()
    torch.testing.assert_close(out.u.flatten(-2).norm(dim=-1), torch.ones(2, 6))
    # an int command and its one-hot give the same outputs
    with torch.no_grad():
        again = model(tokens, cand, status, torch.nn.functional.one_hot(command, 4).float())
    torch.testing.assert_close(again.p, out.p, rtol=0, atol=0)


def test_bad_shapes_raise(model):
    tokens, cand, status, command = _inputs(model.cfg)
    with pytest.raises(ValueError, match="candidates"):
        model(tokens, cand[..., :2], status, command)
    with pytest.raises(ValueError, match="scene_tokens"):
        model(tokens[:, :10], cand, status, command)
    with pytest.raises(ValueError, match="command"):
        model(tokens, cand, status, torch.zeros(2, 3))


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-6), (torch.float32, 1e-5)])
def test_candidate_independence(model, dtype, atol):
    """Candidate i's p and u are the same alone, among others, and permuted.

    float64 checks the structure at 1e-6; float32 differs by ~1e-6 only through batch-size-dependent GEMM
    blocking, so it gets 1e-5 (a leak between candidates would show at ~1e-2).
    """
    model = copy.deepcopy(model).to(dtype)
    tokens, cand, status, command = (t.to(dtype) if t.is_floating_point() else t for t in _inputs(model.cfg, 2, 5))
    with torch.no_grad():
        full = model(tokens, cand, status, command)
        perm = torch.randperm(5, generator=torch.Generator().manual_seed(3))
        permuted = model(tokens, cand[:, perm], status, command)
        torch.testing.assert_close(permuted.p, full.p[:, perm], rtol=0, atol=atol)
        torch.testing.assert_close(permuted.u, full.u[:, perm], rtol=0, atol=atol)
        for i in range(5):
            alone = model(tokens, cand[:, i:i + 1], status, command)
            torch.testing.assert_close(alone.p[:, 0], full.p[:, i], rtol=0, atol=atol)
            torch.testing.assert_close(alone.u[:, 0], full.u[:, i], rtol=0, atol=atol)
        # a changed neighbour does not move candidate 0
        other = cand.clone()
        other[:, 1:] += 5.0
        moved = model(tokens, other, status, command)
        torch.testing.assert_close(moved.p[:, 0], full.p[:, 0], rtol=0, atol=atol)


def test_onnx_form_heads_match_training_forward(model):
    tokens, cand, status, command = _inputs(model.cfg, b=1, k=5)
    one_hot = torch.nn.functional.one_hot(command, 4).float()
    with torch.no_grad():
        full = model(tokens, cand, status, command)
        p = ConfidenceGraph(model)(tokens, cand[0], status, one_hot)
        u = RefinementGraph(model)(tokens, cand[0], status, one_hot)
        p1 = ConfidenceGraph(model)(tokens, cand[0, 2:3], status, one_hot)
    assert p.shape == (5,) and u.shape == (5, 8, 3) and p1.shape == (1,)
    torch.testing.assert_close(p, full.p[0], rtol=0, atol=1e-6)
    torch.testing.assert_close(u, full.u[0], rtol=0, atol=1e-6)
    torch.testing.assert_close(p1[0], p[2], rtol=0, atol=1e-6)


def test_scene_keys_values_are_projected_once_per_call(model):
    """Every cross-attention kv projection sees the (1, 64, d) scene, once, whatever N is."""
    seen = []
    hooks = [layer.cross_attn.kv.register_forward_hook(lambda m, i, o: seen.append(tuple(i[0].shape)))
             for layer in model.confidence_branch.decoder.layers]
    tokens, cand, status, command = _inputs(model.cfg, b=1, k=9)
    with torch.no_grad():
        model.confidence_head(tokens, cand[0], status, torch.nn.functional.one_hot(command, 4).float())
    for h in hooks:
        h.remove()
    assert seen == [(1, 64, model.cfg.d_model)] * model.cfg.n_layers


def test_residual_target_outputs_unnormalised_residuals():
    torch.manual_seed(0)
    m = DriveVer(replace(tiny(), refine_target="residual")).eval()
    tokens, cand, status, command = _inputs(m.cfg)
    with torch.no_grad():
        out = m(tokens, cand, status, command)
    assert out.u.shape == (2, 6, 8, 3)
    assert not torch.allclose(out.u.flatten(-2).norm(dim=-1), torch.ones(2, 6))


def test_refine_gates_by_confidence(model):
    tokens, cand, status, command = _inputs(model.cfg, b=1, k=6)
    one_hot = torch.nn.functional.one_hot(command, 4).float()
    p = model.confidence_head(tokens, cand[0], status, one_hot).detach()
    th = float(p.median())
    r = refine(model, tokens, cand[0], status, one_hot, RefineOptions(threshold=th))
    assert torch.equal(r.refined, p > th)
    assert torch.equal(r.trajectory[~r.refined], cand[0][~r.refined])
    u = model.refinement_head(tokens, cand[0], status, one_hot).detach()
    want = cand[0] + 0.5 * u
    torch.testing.assert_close(r.trajectory[r.refined], want[r.refined], rtol=0, atol=1e-5)
    everything = refine(model, tokens, cand[0], status, one_hot, RefineOptions(use_confidence=False))
    assert everything.refined.all() and torch.isnan(everything.confidence).all()
    with pytest.raises(ValueError, match="threshold"):
        RefineOptions(threshold=1.5)


def test_paper_widths_run_at_a_small_resolution():
    cfg = replace(paper(), image_size=(56, 98))  # the paper's network, only the position grid is smaller
    torch.manual_seed(0)
    m = DriveVer(cfg).eval()
    with torch.no_grad():
        tokens = m.encoder(torch.randn(1, 4, 3, 56, 98))
        out = m(tokens, torch.randn(1, 3, 8, 3), torch.randn(1, 4), torch.tensor([1]))
    assert tokens.shape == (1, 64, 256) and out.p.shape == (1, 3) and out.u.shape == (1, 3, 8, 3)


def test_lora_updates_q_and_v_only():
    from models.vit import LoRAQKV
    torch.manual_seed(0)
    qkv = LoRAQKV(16, 4)
    x = torch.randn(2, 5, 16)
    q0, k0, v0 = qkv(x)
    torch.testing.assert_close(torch.cat([q0, k0, v0], -1), torch.nn.functional.linear(x, qkv.weight, qkv.bias))
    with torch.no_grad():
        for b in (qkv.lora_b_q, qkv.lora_b_v):
            b.weight.normal_()
    q1, k1, v1 = qkv(x)
    assert torch.equal(k1, k0) and not torch.allclose(q1, q0) and not torch.allclose(v1, v0)
    torch.testing.assert_close(q1 - q0, qkv.lora_b_q(qkv.lora_a_q(x)))
