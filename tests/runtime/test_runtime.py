"""runtime.Verifier on the tiny onnx_dir: gate, subset refinement, independence, token reuse, bad input, tampering."""
from __future__ import annotations

import json
import shutil
import threading

import cv2
import numpy as np
import pytest

from runtime import Preprocessing, Verifier
from runtime.manifest import add_precision_variant, read_manifest, sha256_file
from runtime.verifier import NONFINITE_CONFIDENCE, NONFINITE_REFINEMENT, PASSED, REFINED, resolve_providers

STATUS = np.array([6.0, 0.1, 0.3, -0.05])  # vx, vy [m/s], ax, ay [m/s^2]


def candidates(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(1, 9)[:, None] * 0.5
    out = np.zeros((n, 8, 3), np.float32)
    v = rng.uniform(2, 12, n)[:, None]
    yaw_rate = rng.uniform(-0.3, 0.3, n)[:, None]
    out[..., 2] = yaw_rate * t[:, 0]
    out[..., 0] = v * t[:, 0]
    out[..., 1] = 0.5 * v * yaw_rate * t[:, 0] ** 2
    return out


@pytest.fixture(scope="module")
def v(tiny_dir):
    return Verifier(tiny_dir, threads=2)


@pytest.fixture(scope="module")
def tokens(v, images):
    return v.encode(images)


class Spy:
    """Wraps an onnxruntime session and records the trajectory batch and the thread of every run."""

    def __init__(self, sess, transform=None):
        self.sess, self.calls, self.threads, self.transform = sess, [], [], transform

    def get_inputs(self):
        return self.sess.get_inputs()

    def get_outputs(self):
        return self.sess.get_outputs()

    def run(self, names, feeds):
        self.calls.append(feeds["trajectory"].copy())
        self.threads.append(threading.current_thread().name)
        out = self.sess.run(names, feeds)
        return [self.transform(out[0], feeds)] if self.transform else out


def spied(tiny_dir, graph="refinement", transform=None, **kw) -> tuple[Verifier, Spy]:
    w = Verifier(tiny_dir, threads=1, **kw)
    spy = Spy(w._sessions[graph], transform)
    w._sessions[graph] = spy
    return w, spy


# ---------------------------------------------------------------------------------------------- gate
def test_threshold_zero_refines_everything(tiny_dir, images):
    w, spy = spied(tiny_dir, threshold=0.0)
    traj = candidates(9)
    r = w.refine(images, STATUS, 1, traj)
    assert r.refined.all() and r.status == (REFINED,) * 9 and not r.failed.any()
    assert len(spy.calls) == 1 and spy.calls[0].shape == (9, 8, 3)
    assert r.timings["refinement"] > 0
    step = r.trajectory - traj
    step[..., 2] = (step[..., 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(np.linalg.norm(step.reshape(9, -1), axis=1), 0.5, rtol=1e-4)  # alpha * unit u


def test_threshold_one_never_runs_the_refinement_graph(tiny_dir, images):
    w, spy = spied(tiny_dir, threshold=1.0)
    traj = candidates(9)
    r = w.refine(images, STATUS, 1, traj)
    assert not r.refined.any() and r.status == (PASSED,) * 9
    assert spy.calls == [] and r.timings["refinement"] == 0.0
    np.testing.assert_array_equal(r.trajectory, traj)
    assert np.all((r.confidence > 0) & (r.confidence < 1))


def test_only_the_gated_in_subset_is_refined(tiny_dir, tokens):
    w0 = Verifier(tiny_dir, threads=1)
    traj = candidates(20, seed=3)
    p = w0.refine(None, STATUS, 2, traj, scene_tokens=tokens).confidence
    q = np.sort(p)
    th = float(q[11] + q[12]) / 2
    w, spy = spied(tiny_dir, threshold=th)
    r = w.refine(None, STATUS, 2, traj, scene_tokens=tokens)
    gate = p > th
    np.testing.assert_array_equal(r.refined, gate)
    assert len(spy.calls) == 1
    np.testing.assert_array_equal(spy.calls[0], traj[gate])  # only the gated-in candidates were fed
    np.testing.assert_array_equal(r.trajectory[~gate], traj[~gate])
    assert np.all(np.abs(r.trajectory[gate] - traj[gate]).reshape(gate.sum(), -1).max(axis=1) > 0)


def test_alpha_scales_the_step(tiny_dir, tokens):
    traj = candidates(5)
    r1 = Verifier(tiny_dir, threshold=0.0, alpha=0.25).refine(None, STATUS, 1, traj, scene_tokens=tokens)
    r2 = Verifier(tiny_dir, threshold=0.0, alpha=0.5).refine(None, STATUS, 1, traj, scene_tokens=tokens)
    d1, d2 = r1.trajectory - traj, r2.trajectory - traj
    np.testing.assert_allclose(d2[..., :2], 2 * d1[..., :2], atol=1e-5)


def test_residual_manifest_adds_the_output_without_alpha(tiny_dir, tokens, tmp_path):
    d = tmp_path / "res"
    shutil.copytree(tiny_dir, d)
    m = json.loads((d / "manifest.json").read_text())
    m["refine_target"] = "residual"
    (d / "manifest.json").write_text(json.dumps(m))
    traj = candidates(4)
    u = Verifier(tiny_dir, threshold=0.0, alpha=1.0).refine(None, STATUS, 1, traj, scene_tokens=tokens).trajectory
    for alpha in (0.1, 3.0):
        r = Verifier(d, threshold=0.0, alpha=alpha).refine(None, STATUS, 1, traj, scene_tokens=tokens)
        np.testing.assert_allclose(r.trajectory, u, atol=1e-6)


# ---------------------------------------------------------------------------------------------- batching
def test_candidates_are_independent(v, tokens):
    traj = candidates(12, seed=7)
    w = Verifier(v.manifest.path.parent, threads=1, threshold=0.0)
    batch = w.refine(None, STATUS, 0, traj, scene_tokens=tokens)
    for i in (0, 5, 11):
        alone = w.refine(None, STATUS, 0, traj[i], scene_tokens=tokens)
        assert alone.trajectory.shape == (8, 3) and alone.confidence.shape == ()
        np.testing.assert_allclose(alone.trajectory, batch.trajectory[i], atol=1e-5)
        np.testing.assert_allclose(alone.confidence, batch.confidence[i], atol=1e-6)
    perm = np.random.default_rng(0).permutation(12)
    shuffled = w.refine(None, STATUS, 0, traj[perm], scene_tokens=tokens)
    np.testing.assert_allclose(shuffled.trajectory, batch.trajectory[perm], atol=1e-5)
    other = traj.copy()
    other[1:] += 5.0  # changing the other candidates does not change candidate 0
    np.testing.assert_allclose(w.refine(None, STATUS, 0, other, scene_tokens=tokens).trajectory[0],
                               batch.trajectory[0], atol=1e-5)


def test_scene_token_reuse_gives_identical_results(v, images, tokens):
    traj = candidates(16, seed=1)
    a = v.refine(images, STATUS, 1, traj)
    b = v.refine(None, STATUS, 1, traj, scene_tokens=tokens)
    c = v.refine(None, STATUS, 1, traj, scene_tokens=tokens[None])
    for r in (b, c):
        np.testing.assert_array_equal(a.trajectory, r.trajectory)
        np.testing.assert_array_equal(a.confidence, r.confidence)
        np.testing.assert_array_equal(a.refined, r.refined)
    assert b.timings["encoder"] == 0.0 and a.timings["encoder"] > 0 and a.timings["preprocess"] > 0


def test_command_forms_agree(v, tokens):
    traj = candidates(3)
    a = v.refine(None, STATUS, 2, traj, scene_tokens=tokens)
    for cmd in (np.int32(2), [0, 0, 1, 0], np.array([[0, 0, 1, 0]], np.float32), np.array([0, 0, 1, 0], bool)):
        np.testing.assert_array_equal(v.refine(None, STATUS, cmd, traj, scene_tokens=tokens).trajectory, a.trajectory)


def run_in_threads(work, n: int) -> None:
    """work(0) ... work(n - 1), each in its own thread, all at once; re-raises the first exception one raised."""
    errors = []

    def guarded(i):
        try:
            work(i)
        except Exception as e:  # noqa: BLE001 (re-raised below, in the test's thread)
            errors.append(e)

    threads = [threading.Thread(target=guarded, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]


def test_thread_safe_for_concurrent_callers(v, images):
    trajs = [candidates(8, seed=s) for s in range(4)]
    want = [v.refine(images, STATUS, s % 4, t) for s, t in enumerate(trajs)]
    got = {}

    def work(k):
        for rep in range(3):
            s = (k + rep) % 4
            got[(k, rep)] = (s, v.refine(images, STATUS, s % 4, trajs[s]))

    run_in_threads(work, 4)
    assert len(got) == 12
    for s, r in got.values():
        np.testing.assert_array_equal(r.trajectory, want[s].trajectory)
        np.testing.assert_array_equal(r.confidence, want[s].confidence)


def test_does_not_modify_the_callers_arrays(v, images):
    traj = candidates(4)
    keep = traj.copy()
    imgs = {c: im.copy() for c, im in images.items()}
    Verifier(v.manifest.path.parent, threshold=0.0).refine(imgs, STATUS, 1, traj)
    np.testing.assert_array_equal(traj, keep)
    for c in images:
        np.testing.assert_array_equal(imgs[c], images[c])


# ---------------------------------------------------------------------------------------------- non-finite outputs
def test_nonfinite_outputs_keep_the_original_trajectory(tiny_dir, tokens):
    traj = candidates(6)

    def nan_rows(out, feeds):  # the refinement fails for its 1st and 3rd input row
        out = out.copy()
        out[[0, 2]] = np.nan
        return out

    w, _ = spied(tiny_dir, "refinement", nan_rows, threshold=0.0)
    r = w.refine(None, STATUS, 1, traj, scene_tokens=tokens)
    assert r.status == (NONFINITE_REFINEMENT, REFINED, NONFINITE_REFINEMENT, REFINED, REFINED, REFINED)
    np.testing.assert_array_equal(r.failed, [1, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(r.trajectory[[0, 2]], traj[[0, 2]])
    assert np.all(np.isfinite(r.trajectory)) and np.all(np.isfinite(r.confidence))

    def inf_conf(out, feeds):
        out = out.copy()
        out[4] = np.inf
        out[1] = np.nan
        return out

    w, _ = spied(tiny_dir, "confidence", inf_conf, threshold=0.0)
    r = w.refine(None, STATUS, 1, traj, scene_tokens=tokens)
    assert r.status[1] == r.status[4] == NONFINITE_CONFIDENCE and r.failed[[1, 4]].all()
    assert not r.refined[[1, 4]].any() and r.refined[[0, 2, 3, 5]].all()
    np.testing.assert_array_equal(r.trajectory[[1, 4]], traj[[1, 4]])
    assert np.all(np.isfinite(r.confidence)) and r.confidence[1] == r.confidence[4] == 0.0


def test_nan_weights_in_a_graph_never_reach_the_caller(tiny_dir, tokens, tmp_path):
    """A refinement graph whose head bias is NaN (edited with onnx, manifest re-hashed) returns the inputs."""
    onnx = pytest.importorskip("onnx")
    from onnx import numpy_helper

    d = tmp_path / "nan"
    shutil.copytree(tiny_dir, d)
    g = onnx.load(str(d / "refinement.onnx"))
    init = next(i for i in g.graph.initializer if i.name.endswith("refinement_branch.head.2.bias"))
    init.CopyFrom(numpy_helper.from_array(np.full(numpy_helper.to_array(init).shape, np.nan, np.float32), init.name))
    onnx.save(g, str(d / "refinement.onnx"))
    m = json.loads((d / "manifest.json").read_text())
    m["graphs"]["fp32"]["refinement"]["sha256"] = sha256_file(d / "refinement.onnx")
    (d / "manifest.json").write_text(json.dumps(m))
    traj = candidates(5)
    r = Verifier(d, threshold=0.0).refine(None, STATUS, 1, traj, scene_tokens=tokens)
    assert r.status == (NONFINITE_REFINEMENT,) * 5 and r.failed.all() and not r.refined.any()
    np.testing.assert_array_equal(r.trajectory, traj)


# ---------------------------------------------------------------------------------------------- bad input
def _ok(images):
    return dict(images=images, ego_status=STATUS, command=1, trajectory=candidates(3))


BAD = [
    ("trajectory", np.zeros((3, 8, 2), np.float32), ValueError, "trajectory has shape"),
    ("trajectory", np.zeros((0, 8, 3), np.float32), ValueError, "N >= 1"),
    ("trajectory", np.zeros((2, 3, 8, 3), np.float32), ValueError, "trajectory has shape"),
    ("trajectory", np.zeros((3, 8, 3), np.int64), ValueError, "trajectory has dtype"),
    ("trajectory", np.full((3, 8, 3), np.nan, np.float32), ValueError, "trajectory contains non-finite"),
    ("trajectory", np.full((3, 8, 3), 1e39), ValueError, "beyond the float32 range"),
    ("trajectory", [["a"]], ValueError, "trajectory has dtype"),
    ("ego_status", np.zeros(3), ValueError, "ego_status has shape"),
    ("ego_status", np.array([1.0, np.inf, 0, 0]), ValueError, "ego_status contains non-finite"),
    ("ego_status", np.zeros(4, np.int32), ValueError, "ego_status has dtype"),
    ("command", 4, ValueError, "command 4 is out of range"),
    ("command", -1, ValueError, "out of range"),
    ("command", 1.0, ValueError, "command 1.0 has dtype"),
    ("command", True, ValueError, "has dtype bool"),
    ("command", [1, 1, 0, 0], ValueError, "not one-hot"),
    ("command", [0, 1, 0], ValueError, "command has shape"),
    ("command", "left", ValueError, "command"),
    ("images", "not a dict", ValueError, "images must be a dict"),
]


@pytest.mark.parametrize("key, value, exc, match", BAD, ids=[f"{b[0]}-{i}" for i, b in enumerate(BAD)])
def test_bad_inputs_raise_naming_the_input(v, images, key, value, exc, match):
    kw = _ok(images)
    kw[key] = value
    with pytest.raises(exc, match=match):
        v.refine(**kw)


def test_bad_images(v, images, tmp_path):
    def call(imgs):
        return v.refine(imgs, STATUS, 1, candidates(2))

    with pytest.raises(ValueError, match=r"unknown cameras \['CAM_X'\], missing cameras \[\]"):
        call({**images, "CAM_X": images["CAM_F0"]})
    with pytest.raises(ValueError, match=r"missing cameras \['CAM_B0'\]"):
        call({c: im for c, im in images.items() if c != "CAM_B0"})
    with pytest.raises(ValueError, match=r"images\['CAM_L0'\] has dtype float32, expected uint8"):
        call({**images, "CAM_L0": images["CAM_L0"].astype(np.float32)})
    with pytest.raises(ValueError, match=r"images\['CAM_R0'\] has shape \(180, 320\), expected \(H, W, 3\)"):
        call({**images, "CAM_R0": images["CAM_R0"][..., 0]})
    with pytest.raises(ValueError, match=r"images\['CAM_F0'\] is 8x8, expected at least 16x16"):
        call({**images, "CAM_F0": np.zeros((8, 8, 3), np.uint8)})
    with pytest.raises(ValueError, match="cameras differ in size"):
        call({**images, "CAM_F0": np.zeros((90, 160, 3), np.uint8)})
    with pytest.raises(ValueError, match=r"images\['CAM_F0'\] must be an RGB uint8 array"):
        call({**images, "CAM_F0": [[1, 2, 3]]})
    with pytest.raises(FileNotFoundError, match=r"images\['CAM_B0'\]: image file not found"):
        call({**images, "CAM_B0": tmp_path / "missing.jpg"})
    (tmp_path / "junk.jpg").write_bytes(b"\xff\xd8 definitely not a jpeg")
    with pytest.raises(ValueError, match=r"images\['CAM_B0'\]: cannot decode"):
        call({**images, "CAM_B0": str(tmp_path / "junk.jpg")})
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(ValueError, match="cannot decode"):
        call({**images, "CAM_B0": tmp_path / "empty.jpg"})
    fixed = Verifier(v.manifest.path.parent, source_hw=(1080, 1920))
    with pytest.raises(ValueError, match=r"images\['CAM_F0'\] is 320x180 \(WxH\), expected 1920x1080"):
        fixed.refine(images, STATUS, 1, candidates(2))


def test_bad_tokens_and_arguments(v, images, tokens):
    with pytest.raises(ValueError, match=r"scene_tokens has shape \(64, 127\), expected \(64, 128\)"):
        v.refine(None, STATUS, 1, candidates(2), scene_tokens=tokens[:, :-1])
    with pytest.raises(ValueError, match="scene_tokens contains non-finite"):
        v.refine(None, STATUS, 1, candidates(2), scene_tokens=np.full_like(tokens, np.nan))
    with pytest.raises(ValueError, match="either images or scene_tokens"):
        v.refine(images, STATUS, 1, candidates(2), scene_tokens=tokens)
    with pytest.raises(ValueError, match="no scene_tokens"):
        v.refine(None, STATUS, 1, candidates(2))
    d = v.manifest.path.parent
    for kw, match in (({"threshold": 1.5}, "threshold must be"), ({"alpha": -1.0}, "alpha must be"),
                      ({"alpha": float("nan")}, "alpha must be"), ({"threads": 0}, "threads must be"),
                      ({"precision": "int8"}, r"precision 'int8' is not in .* \(available: \['fp32'\]\)"),
                      ({"providers": ["NoSuchExecutionProvider"]}, "not available"),
                      ({"source_hw": None, "threshold": True}, "threshold must be")):
        with pytest.raises(ValueError, match=match):
            Verifier(d, **kw)


# ---------------------------------------------------------------------------------------------- manifest
@pytest.fixture()
def copy_dir(tiny_dir, tmp_path):
    d = tmp_path / "onnx"
    shutil.copytree(tiny_dir, d)
    return d


def _edit(d, fn):
    m = json.loads((d / "manifest.json").read_text())
    fn(m)
    (d / "manifest.json").write_text(json.dumps(m))


def test_tampered_graph_fails_the_checksum(copy_dir):
    p = copy_dir / "confidence.onnx"
    data = bytearray(p.read_bytes())
    data[-10] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"confidence.onnx: sha256 .* differs from the manifest"):
        Verifier(copy_dir)


def test_swapped_graph_fails_the_signature_check(copy_dir):
    shutil.copy(copy_dir / "refinement.onnx", copy_dir / "confidence.onnx")  # right hash, wrong graph
    _edit(copy_dir, lambda m: m["graphs"]["fp32"]["confidence"].update(sha256=sha256_file(copy_dir / "confidence.onnx")))
    with pytest.raises(ValueError, match=r"confidence.onnx: graph signature .*direction.* differs .*confidence"):
        Verifier(copy_dir)


@pytest.mark.parametrize("edit, exc, match", [
    (lambda m: m.pop("camera_order"), ValueError, r"missing keys \['camera_order'\]"),
    (lambda m: m.update(format="drivever-onnx/0"), ValueError, "format 'drivever-onnx/0'"),
    (lambda m: m["contract"].update(token_dim=256), ValueError, "differs from the contract"),
    (lambda m: m.update(image_size=[224, 224]), ValueError, "differs from the contract"),
    (lambda m: m["graphs"]["fp32"]["encoder"]["inputs"][0].update(name="pixels"), ValueError,
     "differs from the contract"),
    (lambda m: m.update(refine_target="sideways"), ValueError, "refine_target 'sideways'"),
    (lambda m: m.update(threshold=2), ValueError, "threshold must be"),
    (lambda m: m["preprocessing"].update(interpolation="INTER_CUBIC"), ValueError, "interpolation 'INTER_CUBIC'"),
    (lambda m: m["graphs"]["fp32"].pop("refinement"), ValueError, r"lacks graphs \['refinement'\]"),
    (lambda m: m["graphs"]["fp32"]["encoder"].update(file="../encoder.onnx"), ValueError, "plain path"),
    (lambda m: m["graphs"]["fp32"]["encoder"].update(file="gone.onnx"), FileNotFoundError, "gone.onnx"),
])
def test_bad_manifest_fails_clearly(copy_dir, edit, exc, match):
    _edit(copy_dir, edit)
    with pytest.raises(exc, match=match):
        Verifier(copy_dir)


def test_missing_or_broken_manifest(copy_dir, tmp_path):
    with pytest.raises(FileNotFoundError, match="onnx_dir not found"):
        Verifier(tmp_path / "nothing")
    (copy_dir / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        Verifier(copy_dir)
    (copy_dir / "manifest.json").unlink()
    with pytest.raises(FileNotFoundError, match="no manifest.json"):
        Verifier(copy_dir)


def test_int8_variant_listed_by_calibration_runs(copy_dir, tokens):
    quant = pytest.importorskip("onnxruntime.quantization")
    for g in ("encoder", "confidence", "refinement"):
        quant.quantize_dynamic(str(copy_dir / f"{g}.onnx"), str(copy_dir / f"{g}.int8.onnx"),
                               weight_type=quant.QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])
    add_precision_variant(copy_dir, "int8", {g: f"{g}.int8.onnx" for g in ("encoder", "confidence", "refinement")},
                          notes={"method": "quantize_dynamic"})
    assert read_manifest(copy_dir).precisions == ("fp32", "int8")
    traj = candidates(8)
    a = Verifier(copy_dir).refine(None, STATUS, 1, traj, scene_tokens=tokens)
    b = Verifier(copy_dir, precision="int8").refine(None, STATUS, 1, traj, scene_tokens=tokens)
    assert np.abs(a.confidence - b.confidence).max() < 0.05


# ---------------------------------------------------------------------------------------------- misc
def test_preprocessing_is_cv2_inter_area_then_imagenet(v, images):
    pre = v.preprocessing
    assert isinstance(pre, Preprocessing) and pre.interpolation == "INTER_AREA" and pre.image_hw == (112, 196)
    x = pre(images)
    assert x.shape == (4, 3, 112, 196) and x.dtype == np.float32 and x.flags["C_CONTIGUOUS"]
    for i, c in enumerate(v.camera_order):
        r = cv2.resize(images[c], (196, 112), interpolation=cv2.INTER_AREA).astype(np.float64) / 255.0
        ref = ((r - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]).transpose(2, 0, 1)
        np.testing.assert_allclose(x[i], ref, atol=1e-5)
    same = {c: cv2.resize(im, (196, 112), interpolation=cv2.INTER_AREA) for c, im in images.items()}
    np.testing.assert_array_equal(pre(same), x)  # already model-sized images are not resized again


def test_providers():
    import onnxruntime as ort

    have = ort.get_available_providers()
    assert resolve_providers(None) == ["CPUExecutionProvider"]
    auto = resolve_providers("auto")
    assert auto[-1] == "CPUExecutionProvider"
    assert [p for p in auto[:-1]] == [p for p in ("TensorrtExecutionProvider", "CUDAExecutionProvider") if p in have]
    assert resolve_providers(["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    with pytest.raises(ValueError, match=r"\['NoSuchExecutionProvider'\] are not available .* available: "):
        resolve_providers("NoSuchExecutionProvider")
    with pytest.raises(ValueError, match="not available"):
        resolve_providers([])


# ------------------------------------------------------------------------------------------ concurrent heads
@pytest.mark.parametrize("threshold", [0.0, 1.0, None])
@pytest.mark.parametrize("n", [1, 5])
def test_concurrent_heads_give_the_sequential_result(tiny_dir, tokens, threshold, n):
    """concurrent_heads changes where the heads run, not what refine returns: trajectories, confidences and
    statuses of the default Verifier (to 1e-6: the heads run on one intra-op thread instead of two)."""
    seq, conc = Verifier(tiny_dir, threads=2), Verifier(tiny_dir, threads=2, concurrent_heads=True)
    traj = candidates(n, seed=n)
    a = seq.refine(None, STATUS, 1, traj, scene_tokens=tokens, threshold=threshold)
    b = conc.refine(None, STATUS, 1, traj, scene_tokens=tokens, threshold=threshold)
    np.testing.assert_allclose(b.trajectory, a.trajectory, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.confidence, a.confidence, rtol=0, atol=1e-6)
    assert b.status == a.status


def test_concurrent_heads_refine_one_candidate_beside_the_gate(tiny_dir, tokens):
    """One candidate: the refinement runs on the Verifier's worker thread, also when the gate then stays closed
    (its output is dropped); several candidates: only the gated-in ones are refined, in the caller's thread."""
    w, spy = spied(tiny_dir, concurrent_heads=True)
    one = candidates(1)[0]
    assert w.refine(None, STATUS, 1, one, scene_tokens=tokens, threshold=0.0).status == (REFINED,)
    assert w.refine(None, STATUS, 1, one, scene_tokens=tokens, threshold=1.0).status == (PASSED,)
    assert len(spy.threads) == 2 and all(t.startswith("drivever-refinement") for t in spy.threads)
    r = w.refine(None, STATUS, 1, candidates(4), scene_tokens=tokens, threshold=1.0)
    assert r.status == (PASSED,) * 4 and len(spy.calls) == 2  # gate closed: not run
    w.refine(None, STATUS, 1, candidates(4), scene_tokens=tokens, threshold=0.0)
    assert spy.calls[-1].shape[0] == 4 and spy.threads[-1] == threading.current_thread().name


def test_concurrent_heads_are_thread_safe(tiny_dir, images):
    v = Verifier(tiny_dir, threads=2, concurrent_heads=True)
    trajs = [candidates(1, seed=s)[0] for s in range(4)]
    tok = v.encode(images)
    want = [v.refine(None, STATUS, s, t, scene_tokens=tok, threshold=0.0) for s, t in enumerate(trajs)]
    got = {}

    def work(k):
        for rep in range(5):
            s = (k + rep) % 4
            got[(k, rep)] = (s, v.refine(None, STATUS, s, trajs[s], scene_tokens=tok, threshold=0.0))

    run_in_threads(work, 4)
    assert len(got) == 20
    for s, r in got.values():
        np.testing.assert_array_equal(r.trajectory, want[s].trajectory)


def test_concurrent_heads_must_be_a_bool(tiny_dir):
    with pytest.raises(ValueError, match="concurrent_heads must be True or False, got 'yes'"):
        Verifier(tiny_dir, concurrent_heads="yes")
