"""LoRA folded into qkv at export: no rank-r MatMuls left in encoder.onnx, and the graph still computes the
unfolded torch model (max abs difference <= 1e-4 on the scene tokens, the export's FP32 parity tolerance)."""
from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch

import drivever_onnx_fixture as fx
from export import onnx_export as ox
from models.verifier import EncoderGraph
from runtime import Verifier


def _weight_matmuls(path):
    """(node op, weight dims) of every MatMul / Gemm whose second input is an initializer."""
    g = onnx.load(str(path)).graph
    inits = {i.name: tuple(i.dims) for i in g.initializer}
    return [(n.op_type, inits[n.input[1]]) for n in g.node if n.op_type in ("MatMul", "Gemm") and n.input[1] in inits]


@pytest.fixture(scope="module")
def model():
    return fx.lively_model()  # the weights of the tiny_dir export


@torch.no_grad()
def test_fold_is_the_same_function_and_leaves_the_model_alone(model):
    folded = ox.fold_layerscale(ox.fold_lora(model))
    assert not any(".lora_" in n for n, _ in folded.named_parameters())
    assert not any(n.endswith("gamma") for n, _ in folded.named_parameters())
    assert any(".lora_" in n for n, _ in model.named_parameters())  # a copy: the original keeps its LoRA
    x = ox.example_inputs(model.cfg, "encoder", b=1, seed=3)[0]
    a, b = EncoderGraph(model)(x), EncoderGraph(folded)(x)
    assert a.std() > 1e-2 and torch.abs(a - b).max() <= 1e-5


def test_exported_encoder_has_no_lora_matmuls(tiny_dir, model, tmp_path):
    cfg = model.cfg
    mm = _weight_matmuls(tiny_dir / "encoder.onnx")
    assert not [d for _, d in mm if cfg.lora_rank in d]  # no (dim, r) or (r, dim) weight left
    assert len(mm) == 4 * cfg.vit_depth + 1  # qkv, proj, fc1, fc2 per block + the neck
    m = json.loads((tiny_dir / "manifest.json").read_text())
    assert m["export_transforms"] == {"lora_folded_into_qkv": True, "layerscale_folded_into_linear": True}
    ox.export_graph(model, "encoder", tmp_path / "unfolded.onnx")  # the same model without the fold
    unfolded = _weight_matmuls(tmp_path / "unfolded.onnx")
    assert len([d for _, d in unfolded if cfg.lora_rank in d]) == 4 * cfg.vit_depth  # A_q, B_q, A_v, B_v per block
    muls = {k: sum(n.op_type == "Mul" for n in onnx.load(str(p)).graph.node)
            for k, p in (("folded", tiny_dir / "encoder.onnx"), ("unfolded", tmp_path / "unfolded.onnx"))}
    assert muls["unfolded"] - muls["folded"] == 2 * cfg.vit_depth  # LayerScale ls1, ls2 merged into proj, fc2


@torch.no_grad()
def test_folded_graph_matches_the_unfolded_torch_model(tiny_dir, model, images):
    x = ox.torch_preprocess(images, model.cfg)
    ref = EncoderGraph(model)(x)[0].numpy()
    got = Verifier(tiny_dir, threads=2)._encode(x[0].numpy())
    assert np.abs(got - ref).max() <= 1e-4 and ref.std() > 1e-2
