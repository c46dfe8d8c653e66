"""One `--encoder FILE` for cache-tokens, train and export (and `--init-encoder` for train-planner): a DriveVer file
(mini-drivor checkpoint, encoder file) as before, or pretrained weights (a DrivoR checkpoint, DINOv2), the kind
detected and named, and where the weights came from recorded in the token cache, the checkpoints and the ONNX
manifest (models/token_encoder.py, models/pretrained.py)."""
from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
import torch

import navsim_standin as ns
from drivever.cli import main
from models.config import tiny
from models.encoder import SceneEncoder
from models.safetensors_io import write_safetensors
from models.token_encoder import (DRIVEVER_ENCODER, DRIVEVER_PLANNER, ENCODER_FILE, drivever_kind,
                                  load_frozen_encoder)
from models.pretrained_options import PretrainedLoad


def run(*argv) -> int:
    return main([str(a) for a in argv])


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A mini-drivor checkpoint and an encoder file (untrained), a DrivoR checkpoint and a timm-layout DINOv2 file at
    the tiny preset's widths, and a file that is none of these."""
    from models.planners import build_planner, planner_config, save_encoder, save_planner

    d = tmp_path_factory.mktemp("encoder_files")
    torch.manual_seed(0)
    md = build_planner(planner_config("mini-drivor", "tiny"))
    save_planner(d / "md.pt", md)
    save_encoder(d / "encoder.pt", md.encoder)
    ns.write_drivor_checkpoint(d / "drivor.ckpt", tiny(), seed=3)
    g = torch.Generator().manual_seed(4)
    vit = {k: torch.randn(v.shape, generator=g) * 0.05 for k, v in SceneEncoder(tiny()).vit.state_dict().items()
           if ".lora_" not in k}
    write_safetensors(d / "model.safetensors", vit)
    (d / "notes.txt").write_text("not weights")
    return d


@pytest.fixture(scope="module")
def dataset(tiny_world, tmp_path_factory):
    from dataset import build_dataset
    from dataset.config import DatasetConfig

    ds = tmp_path_factory.mktemp("encoder_files_ds") / "ds"
    assert build_dataset(tiny_world, "mini", ds, DatasetConfig(n_candidates=5, n_half=2, state_clusters=1, seed=0,
                                                        exclude_same_log=False), progress=False).complete
    return ds


def _fresh_dataset(src, dst):
    """The dataset's manifest and shards, without its token caches."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("token_cache"))
    return dst


def test_each_file_kind_is_detected_and_named(files):
    assert drivever_kind(files / "md.pt") == DRIVEVER_PLANNER
    assert drivever_kind(files / "encoder.pt") == DRIVEVER_ENCODER
    for name in ("drivor.ckpt", "model.safetensors", "notes.txt"):
        assert drivever_kind(files / name) is None
    with pytest.raises(FileNotFoundError, match="encoder file not found"):
        drivever_kind(files / "nope.pt")
    assert "DriveVer mini-drivor planner checkpoint" in load_frozen_encoder(files / "md.pt").describe()
    drivor = load_frozen_encoder(files / "drivor.ckpt", PretrainedLoad(config="tiny"))
    assert drivor.kind == "drivor" and "(DrivoR checkpoint, sha256" in drivor.describe()
    dinov2 = load_frozen_encoder(files / "model.safetensors", PretrainedLoad(config="tiny"))
    assert dinov2.kind == "dinov2-timm" and "(DINOv2, timm layout," in dinov2.describe()
    assert not any(p.requires_grad for p in dinov2.encoder.parameters()) and not dinov2.encoder.training
    with pytest.raises(ValueError, match="notes.txt: not a weights file: neither .safetensors nor a torch file"):
        load_frozen_encoder(files / "notes.txt", PretrainedLoad(config="tiny"))
    with pytest.raises(ValueError, match="shape mismatches"):  # tiny widths into the paper preset
        load_frozen_encoder(files / "drivor.ckpt", PretrainedLoad(config="paper"))


def test_dinov2_tokens_are_seeded_recorded_and_found_by_train(files, dataset, tiny_world, tmp_path, capsys):
    from models.checkpoint import load_checkpoint
    from models.planners import load_encoder

    ds = _fresh_dataset(dataset, tmp_path / "ds")
    args = ["cache-tokens", "--data", tiny_world, "--split", "mini", "--out", ds, "--encoder",
            files / "model.safetensors", "--encoder-config", "tiny", "--quiet"]
    assert run(*args) == 0
    assert "encoder weights model.safetensors (DINOv2, timm layout" in capsys.readouterr().out
    (first,) = (ds / "token_cache").iterdir()
    index = json.loads((first / "index.json").read_text())
    w = index["encoder_weights"]
    assert (w["file"], w["sha256"], w["layout"]) == ("model.safetensors", _sha(files / "model.safetensors"),
                                                     "dinov2-timm")
    assert any("scene registers and neck are not in DINOv2" in n for n in w["notes"])
    stored = torch.load(first / ENCODER_FILE, map_location="cpu", weights_only=True)
    assert stored["encoder_weights"] == w and load_encoder(first / ENCODER_FILE)[1] == first.name
    # what the file lacks is seeded: the same checksum in another dataset, another one with another seed
    other = _fresh_dataset(dataset, tmp_path / "other")
    assert run(*[str(a).replace(str(ds), str(other)) for a in args]) == 0
    assert [p.name for p in (other / "token_cache").iterdir()] == [first.name]
    assert run(*args, "--encoder-seed", "1") == 0
    assert len(list((ds / "token_cache").iterdir())) == 2
    # train finds a cache by the weights file's sha256; two caches of one file need the cache's encoder.pt
    train = ["train", "--dataset", ds, "--config", "tiny", "--epochs", "1", "--batch-size", "2", "--val-fraction",
             "0.5"]
    assert run(*train, "--encoder", files / "model.safetensors", "--out", tmp_path / "v.pt") == 2
    assert "token caches made from" in capsys.readouterr().err
    assert run(*train, "--encoder", first / ENCODER_FILE, "--out", tmp_path / "v.pt") == 0
    assert load_checkpoint(tmp_path / "v.pt").extra["encoder_weights"] == w
    assert run(*train, "--encoder", files / "drivor.ckpt", "--out", tmp_path / "x.pt") == 2
    assert "has no token cache made from" in capsys.readouterr().err
    # with one cache of that file, --encoder FILE picks it
    one = _fresh_dataset(dataset, tmp_path / "one")
    assert run(*[str(a).replace(str(ds), str(one)) for a in args]) == 0
    assert run(*[str(a).replace(str(ds), str(one)) for a in train], "--encoder", files / "model.safetensors",
               "--out", tmp_path / "one.pt") == 0


def test_a_drivever_encoder_file_writes_the_cache_as_before(files, dataset, tiny_world, tmp_path):
    ds = _fresh_dataset(dataset, tmp_path / "ds")
    assert run("cache-tokens", "--data", tiny_world, "--split", "mini", "--out", ds, "--encoder", files / "md.pt",
               "--quiet") == 0
    (cache,) = (ds / "token_cache").iterdir()
    assert "encoder_weights" not in json.loads((cache / "index.json").read_text())
    assert "encoder_weights" not in torch.load(cache / ENCODER_FILE, map_location="cpu", weights_only=True)


def test_train_planner_starts_mini_drivor_from_drivor_weights(files, tiny_world, tmp_path, capsys):
    from models.planners import load_planner

    out = tmp_path / "md.pt"
    base = ["train-planner", "--data", tiny_world, "--split", "mini", "--config", "tiny", "--epochs", "1",
            "--batch-size", "2", "--quiet", "--init-encoder", files / "drivor.ckpt"]
    assert run(*base, "--planner", "mini-drivor", "--out", out, "--lr", "1e-9", "--weight-decay", "0") == 0
    assert "encoder starts from encoder weights drivor.ckpt (DrivoR checkpoint" in capsys.readouterr().out
    ck = load_planner(out)
    assert ck.extra["encoder_weights"]["layout"] == "drivor"
    assert ck.extra["encoder_weights"]["sha256"] == _sha(files / "drivor.ckpt")
    state = torch.load(files / "drivor.ckpt", map_location="cpu", weights_only=True)["state_dict"]
    want = ns.drivor_encoder_by_hand(tiny(), state).state_dict()
    for k, v in ck.model.encoder.state_dict().items():  # one step at lr 1e-9 moves no weight by 1e-6
        torch.testing.assert_close(v, want[k], rtol=0, atol=1e-6, msg=k)
    assert run(*base, "--planner", "ego-mlp", "--out", tmp_path / "e.pt") == 2
    assert "init_encoder is a mini-drivor option" in capsys.readouterr().err


def test_export_random_weights_with_an_encoder_file(files, tmp_path, capsys):
    import onnxruntime as ort

    from runtime.contract import IMAGES
    from runtime.manifest import MANIFEST_NAME, read_manifest

    out = tmp_path / "onnx"
    assert run("export", "--random-weights", "--profile", "tiny", "--encoder", files / "drivor.ckpt", "--out",
               out) == 0
    m = read_manifest(out)
    assert m.raw["encoder_weights"]["layout"] == "drivor" and m.raw["trained"] is False
    state = torch.load(files / "drivor.ckpt", map_location="cpu", weights_only=True)["state_dict"]
    enc = ns.drivor_encoder_by_hand(tiny(), state)
    x = torch.randn(1, 4, 3, *tiny().image_size, generator=torch.Generator().manual_seed(1))
    got = ort.InferenceSession(str(out / "encoder.onnx"), providers=["CPUExecutionProvider"]).run(
        None, {IMAGES: x.numpy()})[0]
    with torch.no_grad():
        np.testing.assert_allclose(got, enc(x).numpy(), rtol=0, atol=1e-4)
    # the record is checked when the runtime reads the manifest
    raw = json.loads((out / MANIFEST_NAME).read_text())
    del raw["encoder_weights"]["sha256"]
    (out / MANIFEST_NAME).write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"encoder_weights: missing keys \['sha256'\]"):
        read_manifest(out)
    # a DriveVer encoder file of another architecture does not fit; --encoder with --checkpoint is refused
    assert run("export", "--random-weights", "--profile", "paper", "--encoder", files / "encoder.pt", "--out",
               tmp_path / "p") == 2
    assert "does not fit the model: image_size" in capsys.readouterr().err
    assert run("export", "--checkpoint", tmp_path / "V.pt", "--encoder", files / "drivor.ckpt", "--out",
               tmp_path / "c") == 2
    assert "goes with --random-weights" in capsys.readouterr().err
