"""A few optimiser steps reduce the loss; checkpoints round-trip and reject mismatches."""
from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from models.checkpoint import load_checkpoint, save_checkpoint
from models.config import tiny
from models.losses import verifier_loss
from models.verifier import DriveVer


def _batch(cfg, b=4, k=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    tokens = torch.randn(b, cfg.n_scene_tokens, cfg.d_model, generator=g)
    cand = torch.randn(b, k, 8, 3, generator=g) * torch.tensor([10.0, 3.0, 0.3])
    status = torch.randn(b, 4, generator=g)
    command = torch.randint(0, 4, (b,), generator=g)
    p_gt = (torch.rand(b, k, generator=g) > 0.5).float()
    u_gt = torch.nn.functional.normalize(torch.randn(b, k, 24, generator=g), dim=-1).reshape(b, k, 8, 3)
    mask = torch.ones(b, k, dtype=torch.bool)
    mask[:, 0] = False  # row 0 plays the human trajectory: no direction target
    return tokens, cand, status, command, p_gt, u_gt, mask


def test_a_few_steps_reduce_the_loss():
    torch.manual_seed(0)
    model = DriveVer(tiny())
    trainable = [p for p in model.parameters() if p.requires_grad]
    assert not any(p.requires_grad for p in model.encoder.parameters())  # the encoder is frozen
    opt = torch.optim.AdamW(trainable, lr=1e-3)
    tokens, cand, status, command, p_gt, u_gt, mask = _batch(model.cfg, b=2, k=4)
    losses = []
    for _ in range(6):
        out = model(tokens, cand, status, command)
        loss = verifier_loss(out.logit, out.u, p_gt, u_gt, mask).total
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0], losses


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = DriveVer(replace(tiny(), refine_target="residual")).eval()
    path = tmp_path / "sub" / "model.pt"
    save_checkpoint(path, model, epoch=3, metrics={"loss": 0.5})
    assert [p.name for p in path.parent.iterdir()] == ["model.pt"]  # no temp file left behind
    ck = load_checkpoint(path)
    assert ck.config == model.cfg and ck.extra == {"epoch": 3, "metrics": {"loss": 0.5}}
    tokens, cand, status, command, *_ = _batch(model.cfg)
    with torch.no_grad():
        a, b = model(tokens, cand, status, command), ck.model.eval()(tokens, cand, status, command)
    assert torch.equal(a.p, b.p) and torch.equal(a.u, b.u)


def test_checkpoint_errors(tmp_path):
    model = DriveVer(tiny())
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(tmp_path / "x.pt", model, format=1)
    with pytest.raises(ValueError, match="differs"):
        save_checkpoint(tmp_path / "x.pt", model, config=replace(tiny(), dropout=0.0))
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "none.pt")
    torch.save({"weights": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a drivever-model/1 checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    save_checkpoint(tmp_path / "ok.pt", model)
    payload = torch.load(tmp_path / "ok.pt", weights_only=True)
    del payload["model"]["confidence_branch.head.2.bias"]
    payload["model"]["refinement_branch.head.0.weight"] = torch.zeros(2, 2)
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"missing keys \['confidence_branch.head.2.bias'\].*"
                                         r"refinement_branch.head.0.weight: file \(2, 2\)"):
        load_checkpoint(tmp_path / "bad.pt")
