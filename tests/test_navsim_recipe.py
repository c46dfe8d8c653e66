"""The README's NAVSIM recipe, end to end, on stand-ins for every real input (tests/navsim_standin.py): the
fixture's logs under OpenScene's folder names with stand-in camera blobs, its official-format metric caches,
navtrain.yaml / navtest.yaml in NAVSIM's format, and a checkpoint with DrivoR's key layout (random values).

The block runs as written, at the stand-in scale (`REPLACE`, `SCALE`): CFG=tiny (the DrivoR stand-in has the tiny
preset's widths), cpu, one worker, 8 calibration scenes, one training thread, no progress bars. It checks that the
DrivoR weights reached the tokens (the cache equals an encoder loaded by hand from the file), that the filters'
tokens are exactly the scenes used at every step, and that the weights' provenance reaches the ONNX manifest."""
from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import navsim_standin as ns
from models.config import tiny

REPLACE = {"CFG=paper": "CFG=tiny", "--device cuda": "--device cpu", "--workers 8": "--workers 1"}
# 18 navtrain scenes: calibrate on 8 of them (its default, 32, is more than there are); no progress bars
SCALE = {"calibrate": "--samples 8", "train": "--threads 1", **{s: "--quiet" for s in (
    "import-navsim-cache", "dataset", "cache-tokens", "plan", "verify", "score")}}


def _drivever(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "drivever.cli", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(environment, data root, run folder, the recipe's output) after running the recipe block on the stand-ins."""
    base = tmp_path_factory.mktemp("navsim-recipe")
    env = ns.standin_install(base, tiny())
    lines = ns.at_scale(ns.recipe_lines(), REPLACE, SCALE)
    script = base / "recipe.sh"
    script.write_text("set -euo pipefail\nset -x\n" + "\n".join(lines) + "\n")
    bin_dir = Path(sys.executable).parent  # `drivever` of this interpreter's environment
    r = subprocess.run(["bash", str(script)], capture_output=True, text=True,
                       env={**os.environ, **env, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"})
    (base / "recipe.log").write_text(r.stdout + r.stderr)
    assert r.returncode == 0, f"recipe failed (rc {r.returncode}):\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    work = Path(env["W"])
    return env, work / "data", work / "run", r.stdout + r.stderr


def test_the_recipe_is_short_and_uses_every_stage():
    lines = ns.recipe_lines()
    assert len(lines) <= 25
    stages = [ln.split()[1] for ln in lines if ln.startswith("drivever ")]
    assert stages == ["import-navsim-cache", "dataset", "cache-tokens", "train", "export", "calibrate", "plan",
                      "verify", "score", "score"]


def test_recipe_names_the_drivor_layout_and_reads_navsim_folders(run):
    env, data, out, text = run
    sha = hashlib.sha256(Path(env["DRIVOR_CKPT"]).read_bytes()).hexdigest()
    assert f"encoder weights drivor.ckpt (DrivoR checkpoint, sha256 {sha[:12]}" in text
    assert "24 cache files: 24 imported" in text
    doc = json.loads(next((data / "scene_filters" / "navtrain").glob("navsim-navtrain-*.json")).read_text())
    assert doc["missing"]["logs_dir"] == str(data / "navsim_logs" / "trainval")  # navtrain's data split folder
    test_doc = json.loads(next((data / "scene_filters" / "navtest").glob("navsim-navtest-*.json")).read_text())
    assert test_doc["missing"]["logs_dir"] == str(data / "navsim_logs" / "test")
    assert test_doc["missing"]["logs"] == [ns.NOT_DOWNLOADED]  # reported, with counts, and the rest still runs
    assert test_doc["missing"]["tokens"] == ["00000000deadbeef"]
    assert "navtest.yaml lists 7 logs and 7 tokens; 1 logs and 1 tokens are not in" in text


def _csv_tokens(path: Path) -> list[str]:
    with open(path, newline="") as f:
        return sorted({row["token"] for row in csv.DictReader(f)})


def test_the_filters_tokens_are_exactly_the_scenes_used(run):
    from dataset import TokenCache, load_dataset

    env, data, out, _ = run
    want = ns.expected_tokens()
    assert len(want["navtrain"]) == 18 and len(want["navtest"]) == 6
    assert sorted(str(t) for t in load_dataset(out / "ds")["tokens"]) == want["navtrain"]
    (cache_dir,) = (out / "ds" / "token_cache").iterdir()
    cache = TokenCache(out / "ds", cache_dir.name)
    assert sorted(cache.tokens) == want["navtrain"]
    plans = np.load(out / "plans.npz")
    refined = np.load(out / "refined.npz")
    assert sorted(plans["tokens"]) == sorted(refined["tokens"]) == want["navtest"]
    assert _csv_tokens(out / "pdms.csv") == _csv_tokens(out / "pdms-drivever.csv") == want["navtest"]


def _scene_images(data: Path, token: str, log: str, cameras) -> dict:
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader

    loader = SceneLoader(data, "navtrain", SceneFilter(frame_interval=1, log_names=(log,)))
    return loader.get_scene(token, camera_names=cameras).current_frame.cameras.images(cameras)


def test_the_drivor_weights_reached_the_tokens(run):
    from dataset import TokenCache
    from models.encoder import SceneEncoder
    from models.planners import preprocessing

    env, data, out, _ = run
    cfg = tiny()
    state = torch.load(env["DRIVOR_CKPT"], map_location="cpu", weights_only=True)["state_dict"]
    direct = ns.drivor_encoder_by_hand(cfg, state)
    torch.manual_seed(0)
    scratch = SceneEncoder(cfg).eval()  # the encoder the weights were loaded into, had they not been
    (cache_dir,) = (out / "ds" / "token_cache").iterdir()
    cache = TokenCache(out / "ds", cache_dir.name)
    pre = preprocessing(cfg)
    logs = {t: lg for lg, ts in ns.cached_scenes().items() for t in ts}
    worst, apart = 0.0, []
    for token in ns.expected_tokens()["navtrain"]:
        images = _scene_images(data, token, logs[token], tuple(cfg.camera_order))
        x = torch.from_numpy(pre(images))[None]
        with torch.no_grad():
            want, other = direct(x)[0].numpy(), scratch(x)[0].numpy()
        got = cache[token].astype(np.float32)
        scale = float(np.abs(want).max())
        worst = max(worst, float(np.abs(got - want).max()) / scale)
        apart.append(float(np.abs(other - want).max()) / scale)
    assert worst < 1e-3  # float16 storage (rounding <= 2^-11 of a value) and the BLAS summation order
    assert min(apart) > 0.1  # an encoder without the file's weights gives other tokens


def test_the_weights_provenance_reaches_the_manifest(run):
    from models.checkpoint import load_checkpoint
    from runtime.manifest import read_manifest

    env, data, out, _ = run
    sha = hashlib.sha256(Path(env["DRIVOR_CKPT"]).read_bytes()).hexdigest()
    (cache_dir,) = (out / "ds" / "token_cache").iterdir()
    record = json.loads((cache_dir / "index.json").read_text())["encoder_weights"]
    assert (record["file"], record["sha256"], record["layout"]) == ("drivor.ckpt", sha, "drivor")
    assert record["prefix"] == ns.PREFIX and not record["missing"] and not record["unexpected"]
    assert load_checkpoint(out / "V.pt").extra["encoder_weights"] == record
    for onnx_dir in (out / "onnx", out / "int8"):
        assert read_manifest(onnx_dir).raw["encoder_weights"] == record


def test_pdms_without_and_with_drivever(run):
    env, data, out, text = run
    assert text.count("pdms-v1.1: 6 scenes scored, 0 failed") == 2
    assert "verified 6 scenes x 1 candidates" in text


def _dataset_copy(src: Path, dst: Path) -> Path:
    """A verification dataset folder with the same manifest and shards, no token cache."""
    (dst / "shards").mkdir(parents=True)
    (dst / "manifest.json").write_bytes((src / "manifest.json").read_bytes())
    for p in (src / "shards").iterdir():
        (dst / "shards" / p.name).write_bytes(p.read_bytes())
    return dst


def test_a_partial_drivor_checkpoint_is_refused_unless_asked(run, tmp_path):
    env, data, out, _ = run
    state = torch.load(env["DRIVOR_CKPT"], map_location="cpu", weights_only=True)["state_dict"]
    del state[ns.PREFIX + "image_backbone.neck.bias"]
    state[ns.PREFIX + "image_backbone.compress_fc_layer.weight"] = torch.zeros(16, 8)
    bad = tmp_path / "drivor-partial.ckpt"
    ns.write_drivor_checkpoint(bad, tiny(), state=state)
    ds = _dataset_copy(out / "ds", tmp_path / "ds")
    args = ["cache-tokens", "--data", str(data), "--split", "navtrain", "--out", str(ds), "--encoder", str(bad),
            "--encoder-config", "tiny", "--quiet"]
    r = _drivever(*args)
    assert r.returncode == 2, r.stderr
    assert "(DrivoR checkpoint, prefix 'agent._drivor_model.') does not match the encoder" in r.stderr
    assert "missing keys ['neck.bias']" in r.stderr
    assert f"unexpected keys ['{ns.PREFIX}image_backbone.compress_fc_layer.weight']" in r.stderr
    assert "refusing a partial load (--allow-partial-weights loads the 81 tensors that fit" in r.stderr
    assert not (ds / "token_cache").exists()
    r = _drivever(*args, "--allow-partial-weights")
    assert r.returncode == 0, r.stderr
    assert "PARTIAL: 1 missing, 1 unexpected, 0 mis-shaped" in r.stdout and "missing ['neck.bias']" in r.stdout
    (cache_dir,) = (ds / "token_cache").iterdir()
    record = json.loads((cache_dir / "index.json").read_text())["encoder_weights"]
    assert record["missing"] == ["neck.bias"]
    assert record["unexpected"] == [f"{ns.PREFIX}image_backbone.compress_fc_layer.weight"]


def test_a_navsim_yaml_with_an_unsupported_key_is_refused_by_name(run, tmp_path):
    import yaml

    env, data, out, _ = run
    good = Path(env["NAVSIM_DEVKIT_ROOT"]) / ns.FILTERS_SUBDIR / "navtrain.yaml"
    doc = yaml.safe_load(good.read_text())
    doc["frame_stride"] = 2
    bad = tmp_path / "navtrain-bad.yaml"
    bad.write_text(yaml.safe_dump(doc, sort_keys=False))
    r = _drivever("dataset", "--data", str(data), "--split", "navtrain", "--scene-filter", str(bad), "--out",
                  str(tmp_path / "ds"))
    assert r.returncode == 2
    assert "navtrain-bad.yaml: unsupported key(s) ['frame_stride']" in r.stderr
    assert not (tmp_path / "ds").exists()
    r = _drivever("scene-filter", "--data", str(data), "--split", "navtrain", "--from-navsim", str(bad))
    assert r.returncode == 2 and "unsupported key(s) ['frame_stride']" in r.stderr
