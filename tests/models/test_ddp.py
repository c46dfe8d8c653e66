"""Data-parallel training (models.ddp) with two CPU processes on gloo equals one process on the same global batch."""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from models.config import tiny
from models.ddp import DistContext, context_from_group, epoch_indices, local_batch_size
from models.options import VerifierTrainOptions
from models.train import TrainData, _loss, train
from models.verifier import DriveVer

CFG = replace(tiny(), n_layers=1, embed_hidden=32, head_hidden=32, ffn_dim=64, dropout=0.0)
REPO = Path(__file__).resolve().parents[2]


def _data(s=8, k=3, seed=0) -> TrainData:
    g = torch.Generator().manual_seed(seed)
    u = torch.nn.functional.normalize(torch.randn(s, k, 24, generator=g), dim=-1).reshape(s, k, 8, 3)
    mask = torch.rand(s, k, generator=g) > 0.3  # uneven masked counts per rank: the rescaling must handle it
    mask[0] = False
    return TrainData(scene_tokens=torch.randn(s, 64, CFG.d_model, generator=g),
                     candidates=torch.randn(s, k, 8, 3, generator=g), ego_status=torch.randn(s, 4, generator=g),
                     command=torch.randint(0, 4, (s,), generator=g), p_gt=(torch.rand(s, k, generator=g) > 0.5).float(),
                     target=u, target_mask=mask, valid=torch.rand(s, k, generator=g) > 0.2)


def _model() -> DriveVer:
    torch.manual_seed(0)
    return DriveVer(CFG)


def _grads(model) -> dict[str, torch.Tensor]:
    return {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.requires_grad}


def _worker(rank: int, world: int, init_file: str, out_dir: str, batch: int) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        ctx = context_from_group()
        data = _data()
        net = ctx.wrap(_model())
        idx = epoch_indices(len(data), 0, 0, ctx)[:local_batch_size(batch, ctx)]  # this rank's share of step 0
        _, terms = _loss(net, data.batch(idx), 0.5, ctx)
        terms.total.backward()
        if rank == 0:
            torch.save(_grads(net.module), Path(out_dir) / "grads.pt")
        # and two whole epochs of the training loop (rank 0 alone writes the folder)
        train(_model(), data, Path(out_dir) / "ddp", VerifierTrainOptions(epochs=2, batch_size=batch, lr=1e-3),
              ctx=ctx, log=lambda s: None)
    finally:
        dist.destroy_process_group()


def test_two_process_gradients_and_training_match_single_process(tmp_path):
    batch = 4
    mp.spawn(_worker, args=(2, str(tmp_path / "init"), str(tmp_path), batch), nprocs=2, join=True)
    # single process, the same global batch: the first `batch` entries of the epoch-0 order
    data = _data()
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(0))
    assert torch.equal(order, epoch_indices(len(data), 0, 0, DistContext()))
    shares = [epoch_indices(len(data), 0, 0, DistContext(rank=r, world_size=2))[:2] for r in (0, 1)]
    assert sorted(torch.cat(shares).tolist()) == sorted(order[:batch].tolist())  # ranks split the global batch
    model = _model()
    _, terms = _loss(model, data.batch(order[:batch]), 0.5)
    terms.total.backward()
    single, ddp = _grads(model), torch.load(tmp_path / "grads.pt", weights_only=True)
    assert single.keys() == ddp.keys()
    for k in single:
        torch.testing.assert_close(ddp[k], single[k], rtol=0, atol=1e-6, msg=k)
    # the loop: same weights as one process after two epochs. Tolerance: the attention key biases have a zero true
    # gradient (softmax ignores them), and AdamW divides their rounding noise by its own size, so they drift by
    # ~1e-5 (lr is 1e-3); every other weight agrees to ~1e-6.
    train(_model(), data, tmp_path / "one", VerifierTrainOptions(epochs=2, batch_size=batch, lr=1e-3),
          log=lambda s: None)
    a = torch.load(tmp_path / "one" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "ddp" / "last.pt", weights_only=True)
    assert sorted(p.name for p in (tmp_path / "ddp").iterdir()) == ["last.pt", "metrics.csv"]
    assert b["world_size"] == 2 and a["world_size"] == 1
    for k in a["model"]:
        torch.testing.assert_close(b["model"][k], a["model"][k], rtol=0, atol=1e-4, msg=k)
    for ra, rb in zip(a["metrics"], b["metrics"]):
        assert rb["train_loss"] == pytest.approx(ra["train_loss"], abs=1e-6)


def test_batch_must_divide_by_world_size():
    with pytest.raises(ValueError, match="multiple of the world size"):
        local_batch_size(5, DistContext(rank=0, world_size=2))


def test_torchrun_two_cpu_processes_run_the_cli(tiny_world, tmp_path):
    """`torchrun --nproc_per_node 2 -m drivever.cli train-planner ...` on CPU (gloo) gives the single-process
    result (ego-mlp: no dropout, so the ranks' random streams cannot differ; a scene every 3 frames: 4 scenes, so
    the sampler pads no epoch)."""
    args = ["-m", "drivever.cli", "train-planner", "--data", str(tiny_world), "--split", "mini", "--planner", "ego-mlp",
            "--scene-filter", "all", "--frame-interval", "3", "--epochs", "2", "--batch-size", "2", "--device", "cpu",
            "--threads", "1", "--quiet"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    run = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    p = subprocess.run(run + args + ["--out", str(tmp_path / "ddp.pt")], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    p = subprocess.run([sys.executable] + args + ["--out", str(tmp_path / "one.pt")], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    a = torch.load(tmp_path / "one.pt.run" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "ddp.pt.run" / "last.pt", weights_only=True)
    assert b["world_size"] == 2 and a["world_size"] == 1
    assert (tmp_path / "ddp.pt").is_file() and (tmp_path / "one.pt").is_file()
    for k in a["model"]:  # tolerance: see the test above
        torch.testing.assert_close(b["model"][k], a["model"][k], rtol=0, atol=1e-4, msg=k)
