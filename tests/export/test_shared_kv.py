"""Shared scene K/V (export --shared-kv): the heads on scene_kv.onnx's output equal the separate heads."""
from __future__ import annotations

import json
import shutil

import numpy as np
import onnxruntime as ort
import pytest
import torch

from profiling.synthetic_inputs import candidates  # plausible (N, 8, 3) candidates
from export.kv_graphs import scene_kv, with_given_kv
from export.onnx_export import example_inputs, export_model, random_weights_model
from runtime import Verifier
from runtime.contract import SCENE_KV, SCENE_KV_GRAPH, SCENE_TOKENS
from runtime.manifest import read_manifest

TOL = 1e-6  # shared-K/V heads vs separate heads, same inputs (issue 20)
STATUS = np.array([7.0, 0.2, 0.4, -0.1], np.float32)


@pytest.fixture(scope="module")
def model():
    return random_weights_model("tiny", 3)


@pytest.fixture(scope="module")
def dirs(model, tmp_path_factory):
    root = tmp_path_factory.mktemp("shared_kv")
    for name, kv in (("separate", False), ("shared", True)):
        export_model(model, root / name, "tiny", trained=False, shared_kv=kv, log=lambda s: None)
    return root / "separate", root / "shared"


@pytest.fixture(scope="module")
def verifiers(dirs):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random weights: UntrainedModelWarning
        return Verifier(dirs[0], threads=1), Verifier(dirs[1], threads=1)


@pytest.fixture(scope="module")
def tokens(verifiers):
    rng = np.random.default_rng(0)
    m = verifiers[0].manifest
    return [rng.standard_normal((m.n_scene_tokens, m.token_dim)).astype(np.float32) for _ in range(3)]


@torch.no_grad()
def test_torch_heads_on_given_kv_equal_the_model_heads(model):
    view = with_given_kv(model)
    for n in (1, 5):
        t, traj, status, cmd = example_inputs(model.cfg, "confidence", n=n, seed=n)
        kv = scene_kv(model, t)
        assert kv.shape == (2, model.cfg.n_layers, 2, model.cfg.n_heads, model.cfg.n_scene_tokens,
                            model.cfg.d_model // model.cfg.n_heads)
        torch.testing.assert_close(view.confidence_head(kv, traj, status, cmd),
                                   model.confidence_head(t, traj, status, cmd), rtol=0, atol=TOL)
        torch.testing.assert_close(view.refinement_head(kv, traj, status, cmd),
                                   model.refinement_head(t, traj, status, cmd), rtol=0, atol=TOL)


def test_manifest_and_verifier_say_so(dirs, verifiers):
    sep, kv = (read_manifest(d) for d in dirs)
    assert sep.scene_kv_shape is None and sep.graph_names == ("encoder", "confidence", "refinement")
    assert kv.graph_names == ("encoder", "confidence", "refinement", SCENE_KV_GRAPH)
    assert kv.raw["scene_kv"]["graph"] == SCENE_KV_GRAPH and kv.scene_kv_shape == tuple(kv.raw["scene_kv"]["shape"])
    assert not verifiers[0].shared_scene_kv and verifiers[1].shared_scene_kv
    raw = json.loads((dirs[1] / "manifest.json").read_text())
    assert [s["name"] for s in raw["graphs"]["fp32"]["confidence"]["inputs"]][0] == SCENE_KV
    assert raw["export_check"]["max_abs_diff"]["confidence@N=7"] <= 1e-4


def test_each_graph_loads_on_its_own(dirs):
    for g in ("encoder", "confidence", "refinement", SCENE_KV_GRAPH):
        sess = ort.InferenceSession(str(dirs[1] / f"{g}.onnx"), providers=["CPUExecutionProvider"])
        names = [i.name for i in sess.get_inputs()]
        assert names[0] == {"encoder": "images", SCENE_KV_GRAPH: SCENE_TOKENS}.get(g, SCENE_KV)


def test_shared_kv_heads_equal_separate_heads(verifiers, tokens):
    sep, kv = verifiers
    traj = candidates(64)
    for tok in tokens:
        p_sep, p_kv = sep.confidence(tok, STATUS, 1, traj), kv.confidence(tok, STATUS, 1, traj)
        np.testing.assert_allclose(p_kv, p_sep, rtol=0, atol=TOL)
        np.testing.assert_allclose(kv.direction(tok, STATUS, 2, traj), sep.direction(tok, STATUS, 2, traj),
                                   rtol=0, atol=TOL)
        for th in (sep.threshold, float(np.median(p_sep)), 0.0):
            a = sep.refine(None, STATUS, 1, traj, scene_tokens=tok, threshold=th)
            b = kv.refine(None, STATUS, 1, traj, scene_tokens=tok, threshold=th)
            np.testing.assert_array_equal(a.gated_in, b.gated_in)  # gate decisions identical
            assert a.status == b.status
            np.testing.assert_allclose(b.trajectory, a.trajectory, rtol=0, atol=TOL)


def test_scene_kv_is_made_once_per_scene(dirs, verifiers, tokens):
    _, kv = verifiers
    w = Verifier(dirs[1], threads=1)
    real = w._sessions[SCENE_KV_GRAPH]
    calls = []

    class Spy:
        def run(self, names, feeds):
            calls.append(1)
            return real.run(names, feeds)

    w._sessions[SCENE_KV_GRAPH] = Spy()
    traj = candidates(4)
    for _ in range(3):
        r = w.refine(None, STATUS, 1, traj, scene_tokens=tokens[0], threshold=0.0)  # both heads run
    assert len(calls) == 1 and r.refined.all()
    w.confidence(tokens[1], STATUS, 1, traj)
    w.direction(tokens[1], STATUS, 1, traj)
    assert len(calls) == 2  # a new scene: made once more
    np.testing.assert_array_equal(w.refine(None, STATUS, 1, traj, scene_tokens=tokens[0], threshold=0.0).trajectory,
                                  r.trajectory)


def test_bad_scene_kv_shape_is_rejected(dirs, tmp_path):
    d = tmp_path / "kv"
    shutil.copytree(dirs[1], d)
    m = json.loads((d / "manifest.json").read_text())
    m["scene_kv"]["shape"][1] += 1
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match=r"scene_kv.shape .* is not the model config's"):
        read_manifest(d)
