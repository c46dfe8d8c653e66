"""The single-process training loop: metrics, atomic checkpoints, exact resume, data validation."""
from __future__ import annotations

import csv
from dataclasses import replace

import pytest
import torch

from models.config import tiny
from models.epoch_loop import cosine_lr
from models.options import VerifierTrainOptions
from models.train import TrainData, train
from models.verifier import DriveVer

CFG = replace(tiny(), n_layers=1, embed_hidden=64, head_hidden=64)


def _data(s=6, k=3, seed=0) -> TrainData:
    g = torch.Generator().manual_seed(seed)
    u = torch.nn.functional.normalize(torch.randn(s, k, 24, generator=g), dim=-1).reshape(s, k, 8, 3)
    mask = torch.ones(s, k, dtype=torch.bool)
    mask[:, 0] = False
    return TrainData(scene_tokens=torch.randn(s, 64, CFG.d_model, generator=g),
                     candidates=torch.randn(s, k, 8, 3, generator=g), ego_status=torch.randn(s, 4, generator=g),
                     command=torch.randint(0, 4, (s,), generator=g), p_gt=(torch.rand(s, k, generator=g) > 0.5).float(),
                     target=u, target_mask=mask)


def _model():
    torch.manual_seed(0)
    return DriveVer(CFG)


def test_cosine_lr():
    assert cosine_lr(0, 10, 1e-4) == pytest.approx(1e-4)
    assert cosine_lr(5, 10, 1e-4) == pytest.approx(5e-5)
    assert cosine_lr(10, 10, 1e-4) == pytest.approx(0.0)


def test_warmup_rises_linearly_to_the_peak_then_follows_the_cosine():
    peak, total, warm = 1e-3, 12, 4
    assert [cosine_lr(s, total, peak, warm) for s in range(warm)] == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3])
    assert cosine_lr(warm, total, peak, warm) == pytest.approx(peak)  # the cosine starts at its peak
    assert cosine_lr(warm + 4, total, peak, warm) == pytest.approx(peak / 2)  # halfway through the 8 cosine steps
    assert cosine_lr(total, total, peak, warm) == pytest.approx(0.0)


@pytest.mark.parametrize("bad", [{"warmup": 1.0}, {"warmup": -0.1}, {"grad_clip": -1.0}])
def test_bad_warmup_or_clip_is_refused(bad):
    from models.options import PlannerTrainOptions

    with pytest.raises(ValueError, match=next(iter(bad))):
        PlannerTrainOptions(**bad)


def test_grad_clip_bounds_the_gradient_the_optimiser_sees(tmp_path, monkeypatch):
    seen = []
    model = _model()
    for p in model.parameters():
        if p.requires_grad:
            p.register_hook(lambda g: g * 1e6)  # an exploding gradient
    step = torch.optim.AdamW.step

    def spy(self, *a, **k):
        grads = [p.grad for g in self.param_groups for p in g["params"] if p.grad is not None]
        seen.append(torch.linalg.vector_norm(torch.cat([g.flatten() for g in grads])).item())
        return step(self, *a, **k)

    monkeypatch.setattr(torch.optim.AdamW, "step", spy)
    train(model, _data(), tmp_path / "c", VerifierTrainOptions(epochs=1, batch_size=3, grad_clip=0.5),
          log=lambda s: None)
    assert len(seen) == 2 and seen == pytest.approx([0.5, 0.5], rel=1e-4)  # clipped down from ~1e6


def test_train_writes_metrics_and_resumes_exactly(tmp_path):
    opts = VerifierTrainOptions(epochs=2, batch_size=4, lr=1e-3)
    data = _data()
    rows = train(_model(), data, tmp_path / "a", opts, val_data=_data(seed=1), log=lambda s: None)
    assert [r["epoch"] for r in rows] == [0, 1]
    with open(tmp_path / "a" / "metrics.csv") as f:
        got = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in got] == [0, 1] and "val_cos" in got[0]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["last.pt", "metrics.csv"]
    # one epoch, then resume for the second: same weights as two epochs straight
    assert len(train(_model(), data, tmp_path / "b", opts, stop_after=1, log=lambda s: None)) == 1
    with pytest.raises(ValueError, match="options"):
        train(_model(), data, tmp_path / "b", replace(opts, lr=5e-4), resume=True, log=lambda s: None)
    train(_model(), data, tmp_path / "b", opts, resume=True, log=lambda s: None)
    a = torch.load(tmp_path / "a" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "last.pt", weights_only=True)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)


def test_data_shapes_are_checked():
    d = _data()
    with pytest.raises(ValueError, match="candidates"):
        replace(d, candidates=torch.zeros(6, 3, 8, 2))
