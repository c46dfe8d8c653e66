"""export/to_onnx.py on the tiny model: manifest, dynamic N by name, parity with torch, profiles; the paper size with
its encoder compared against torch."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

import drivever_onnx_fixture as fx
from drivever.cli import main as drivever_main
from export import onnx_export as ox
from models.checkpoint import load_checkpoint
from models.config import paper, tiny
from models.refine import RefineOptions
from models.refine import refine as torch_refine
from models.verifier import ConfidenceGraph, DriveVer, EncoderGraph, RefinementGraph
from runtime import UntrainedModelWarning, Verifier
from runtime.manifest import GRAPH_NAMES, MANIFEST_FORMAT, sha256_file


@pytest.fixture(scope="module")
def model(tiny_ckpt):
    return load_checkpoint(tiny_ckpt).model.eval()


@pytest.fixture(scope="module")
def manifest(tiny_dir):
    return json.loads((tiny_dir / "manifest.json").read_text())


def _dims(value_info):
    return [d.dim_param or d.dim_value for d in value_info.type.tensor_type.shape.dim]


def test_writes_three_single_file_graphs_and_a_manifest(tiny_dir, manifest, tiny_ckpt):
    assert sorted(p.name for p in tiny_dir.iterdir()) == [
        "confidence.onnx", "encoder.onnx", "manifest.json", "refinement.onnx"]  # no external .data files
    assert manifest["format"] == MANIFEST_FORMAT and manifest["profile"] == "tiny"
    cfg = tiny()
    assert manifest["model_config"] == cfg.to_dict()
    assert manifest["image_size"] == [112, 196] and manifest["camera_order"] == list(cfg.camera_order)
    assert manifest["normalization"]["mean"] == [0.485, 0.456, 0.406]
    assert manifest["normalization"]["std"] == [0.229, 0.224, 0.225]
    assert manifest["preprocessing"]["interpolation"] == "INTER_AREA"
    assert manifest["threshold"] == 0.75 and manifest["alpha"] == 0.5
    assert manifest["refine_target"] == "direction" and manifest["opset"] == ox.OPSET == 20
    assert manifest["precision"] == "fp32" and list(manifest["graphs"]) == ["fp32"]
    for g in GRAPH_NAMES:
        e = manifest["graphs"]["fp32"][g]
        assert e["sha256"] == sha256_file(tiny_dir / e["file"])
    counts = manifest["parameter_counts"]
    assert counts["model"]["total"] == sum(p.numel() for p in DriveVer(cfg).parameters())
    assert counts["graphs"]["encoder"] == counts["model"]["encoder total"]
    assert set(manifest["versions"]) >= {"torch", "onnx", "onnxruntime"}
    assert manifest["versions"]["onnxruntime"] == ort.__version__
    assert manifest["source_checkpoint"]["sha256"] == sha256_file(tiny_ckpt)
    check = manifest["export_check"]
    assert check["encoder_checked"] and check["n_values"] == [1, 7, 64]
    assert max(check["max_abs_diff"].values()) <= 1e-4


def test_candidate_axis_is_dynamic_by_name(tiny_dir):
    for g, out_name, out_rest in (("confidence", "confidence", []), ("refinement", "direction", [8, 3])):
        m = onnx.load(str(tiny_dir / f"{g}.onnx"))
        ins = {i.name: _dims(i) for i in m.graph.input}
        assert ins == {"scene_tokens": [1, 64, 128], "trajectory": ["N", 8, 3], "ego_status": [1, 4],
                       "command": [1, 4]}
        assert {o.name: _dims(o) for o in m.graph.output} == {out_name: ["N"] + out_rest}
    enc = onnx.load(str(tiny_dir / "encoder.onnx"))
    assert {i.name: _dims(i) for i in enc.graph.input} == {"images": ["B", 4, 3, 112, 196]}
    assert {o.name: _dims(o) for o in enc.graph.output} == {"scene_tokens": ["B", 64, 128]}


@pytest.mark.parametrize("graph", ["confidence", "refinement"])
def test_scene_keys_values_are_projected_once_per_call(tiny_dir, graph):
    """The cross-attention K/V projections see the (1, 64, d) scene tokens, never an N-sized tensor."""
    m = onnx.shape_inference.infer_shapes(onnx.load(str(tiny_dir / f"{graph}.onnx")))
    shapes = {v.name: _dims(v) for v in list(m.graph.value_info) + list(m.graph.input) + list(m.graph.output)}
    kv_nodes = []
    for node in m.graph.node:
        scopes = next((p.value for p in node.metadata_props if p.key == "pkg.torch.onnx.name_scopes"), "")
        if ".cross_attn.kv" in scopes:
            kv_nodes.append(node)
            for name in list(node.input) + list(node.output):
                if name in shapes:
                    assert "N" not in shapes[name], (node.name, name, shapes[name])
    assert len({n.name for n in kv_nodes}) >= tiny().n_layers  # found the projections at all
    scene_kv = [shapes[o] for n in kv_nodes for o in n.output if o in shapes]
    assert [1, 64, 2 * tiny().d_model] in scene_kv


@torch.no_grad()
@pytest.mark.parametrize("n", [1, 7, 64])
def test_heads_match_torch(tiny_dir, model, n):
    t, traj, status, cmd = ox.example_inputs(model.cfg, "confidence", n=n, seed=100 + n)
    feeds = {"scene_tokens": t.numpy(), "trajectory": traj.numpy(), "ego_status": status.numpy(),
             "command": cmd.numpy()}
    for g, cls in (("confidence", ConfidenceGraph), ("refinement", RefinementGraph)):
        sess = ort.InferenceSession(str(tiny_dir / f"{g}.onnx"), providers=["CPUExecutionProvider"])
        got = sess.run(None, feeds)[0]
        ref = cls(model)(t, traj, status, cmd).numpy()
        assert got.shape == ref.shape
        assert np.abs(got - ref).max() <= 1e-4


@torch.no_grad()
def test_encoder_matches_torch_on_rendered_images(tiny_dir, model, images, tmp_path):
    v = Verifier(tiny_dir, threads=2)
    x = ox.torch_preprocess(images, model.cfg)  # the torch side calls the runtime's numpy preprocessing
    assert x.shape == (1, 4, 3, 112, 196)
    ref = EncoderGraph(model)(x)[0].numpy()
    got = v.encode(images)
    assert got.shape == (64, 128)
    assert np.abs(got - ref).max() <= 1e-4
    assert ref.std() > 1e-2  # the tokens really depend on the images (lively weights)
    blank = {c: np.full_like(img, 127) for c, img in images.items()}
    assert np.abs(v.encode(blank) - got).max() > 1e-2
    # JPEG paths decode with OpenCV into the same arrays a caller would pass
    import cv2

    paths = {}
    for c, img in images.items():
        paths[c] = tmp_path / f"{c}.jpg"
        cv2.imwrite(str(paths[c]), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    decoded = {c: cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for c, p in paths.items()}
    np.testing.assert_array_equal(v.encode(paths), v.encode(decoded))


@torch.no_grad()
def test_runtime_refine_matches_torch_refine(tiny_dir, model, images):
    v = Verifier(tiny_dir, threads=2)
    tokens = v.encode(images)
    _, traj, status, cmd = ox.example_inputs(model.cfg, "confidence", n=32, seed=5)
    p = v.confidence(tokens, status.numpy()[0], int(cmd.argmax()), traj.numpy())
    q = np.sort(p)
    # Threshold in the widest gap between the middle candidates, so that no confidence lies within the ONNX vs
    # torch tolerance (1e-4, asserted below) of it and both sides take the same gate decisions on any CPU.
    gaps = np.diff(q[8:25])
    k = 8 + int(np.argmax(gaps))
    th = float(q[k] + q[k + 1]) / 2
    assert gaps.max() > 2e-4
    ref = torch_refine(model, torch.from_numpy(tokens)[None], traj, status, cmd, RefineOptions(threshold=th, alpha=0.7))
    v2 = Verifier(tiny_dir, threads=2, threshold=th, alpha=0.7)
    got = v2.refine(None, status.numpy()[0], int(cmd.argmax()), traj.numpy(), scene_tokens=tokens)
    np.testing.assert_array_equal(got.refined, ref.refined.numpy())
    assert 0 < got.refined.sum() < 32
    assert np.abs(got.trajectory - ref.trajectory.numpy()).max() <= 1e-4
    assert np.abs(got.confidence - ref.confidence.numpy()).max() <= 1e-4


@torch.no_grad()
def test_residual_model_is_added_as_is(tmp_path, images):
    """A "residual" model's output is metres/radians: the runtime adds it without alpha, as torch does."""
    model = fx.lively_model("residual", seed=3)
    x = ox.torch_preprocess(images, model.cfg).numpy()
    manifest = ox.export_model(model, tmp_path / "res", images=x, log=lambda s: None)
    assert manifest["refine_target"] == "residual" and manifest["profile"] == "tiny"
    tokens = EncoderGraph(model)(torch.from_numpy(x))
    _, traj, status, cmd = ox.example_inputs(model.cfg, "confidence", n=16, seed=9)
    ref = torch_refine(model, tokens, traj, status, cmd, RefineOptions(threshold=0.0, alpha=0.123))
    for alpha in (0.123, 1.0):  # alpha has no effect on a residual model
        got = Verifier(tmp_path / "res", threshold=0.0, alpha=alpha).refine(
            images, status.numpy(), cmd.numpy()[0], traj.numpy())
        assert got.refined.all()
        assert np.abs(got.trajectory - ref.trajectory.numpy()).max() <= 1e-4


def test_profile_must_match_the_checkpoint(model, tmp_path):
    with pytest.raises(ValueError, match="not a 'paper' model.*vit_dim"):
        ox.export_model(model, tmp_path / "x", profile="paper", log=lambda s: None)
    with pytest.raises(ValueError, match="unknown profile"):
        ox.export_model(model, tmp_path / "x", profile="huge", log=lambda s: None)
    assert not (tmp_path / "x").exists()
    assert ox.matching_profile(tiny()) == "tiny" and ox.matching_profile(paper()) == "paper"


@torch.no_grad()
def test_resize_encoder_resamples_the_position_table(model):
    small = ox.resize_encoder(model, (56, 98))
    assert small.cfg.image_size == (56, 98)
    assert small.encoder.vit.pos_embed.shape == (1, 4 * 7, model.cfg.vit_dim)
    for k, v in small.state_dict().items():  # every other weight is the original
        if k != "encoder.vit.pos_embed":
            assert torch.equal(v, model.state_dict()[k]), k
    assert small.encoder(torch.zeros(1, 4, 3, 56, 98)).shape == (1, 64, 128)
    same = ox.resize_encoder(model, model.cfg.image_size)
    assert torch.allclose(same.encoder.vit.pos_embed, model.encoder.vit.pos_embed, atol=1e-6)


def test_cli_reports_bad_checkpoint(tmp_path, capsys):
    assert drivever_main(["export", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "o")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert drivever_main(["export", "--checkpoint", str(tmp_path / "junk.pt"), "--out", str(tmp_path / "o")]) == 2


def test_paper_profile_exports_checks_and_runs(tmp_path):
    """672x1148, random weights: `drivever export --random-weights --profile paper` with the encoder compared against
    torch on one sample (as every export: max abs diff <= PARITY_ATOL), onnx.checker, heads parity, one refine from
    NAVSIM-size images. About 2-3 minutes on 2 CPU cores: the one check of the paper-size encoder graph."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "drivever.cli", "export", "--random-weights", "--profile", "paper",
                           "--seed", "0", "--out", str(tmp_path / "onnx")], capture_output=True, text=True,
                          cwd=fx.REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    export_s = time.perf_counter() - t0
    m = json.loads((tmp_path / "onnx" / "manifest.json").read_text())
    assert m["image_size"] == [672, 1148] and m["profile"] == "paper"
    assert abs(m["parameter_counts"]["model"]["total"] - 34_000_000) <= 1_000_000
    check = m["export_check"]
    assert check["encoder_checked"] is True and "encoder" in check["max_abs_diff"]
    assert max(check["max_abs_diff"].values()) <= check["atol"] == ox.PARITY_ATOL
    for g in GRAPH_NAMES:
        onnx.checker.check_model(str(tmp_path / "onnx" / f"{g}.onnx"), full_check=True)
    with pytest.warns(UntrainedModelWarning):
        v = Verifier(tmp_path / "onnx", threads=2, threshold=0.0)
    imgs = {c: np.full((1080, 1920, 3), 90 + 30 * i, np.uint8) for i, c in enumerate(v.camera_order)}
    traj = np.cumsum(np.tile([[1.5, 0.0, 0.0]], (8, 1)), axis=0)[None].repeat(4, 0).astype(np.float32)
    r = v.refine(imgs, np.zeros(4), 1, traj)
    assert r.trajectory.shape == (4, 8, 3) and np.all(np.isfinite(r.trajectory)) and r.refined.all()
    print(f"\npaper export with encoder parity {export_s:.0f} s (encoder max abs diff "
          f"{check['max_abs_diff']['encoder']:.2e}), one refine {r.timings}")
