"""The provenance of pretrained encoder weights (models.pretrained.EncoderWeights) in the token cache's index."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "dataset"))

from fake_world import write_fake_split  # noqa: E402

from dataset.config import DATASET_FORMAT, DatasetConfig  # noqa: E402
from dataset.token_cache import TokenCache, build_token_cache, cache_dir  # noqa: E402
from models.config import tiny  # noqa: E402
from models.encoder import SceneEncoder  # noqa: E402
from models.pretrained import load_encoder_weights  # noqa: E402
from models.safetensors_io import write_safetensors  # noqa: E402
from runtime.contract import CAMERA_ORDER  # noqa: E402
from scenes.atomic import str_array, write_json, write_npz  # noqa: E402
from scenes.loader import SceneLoader  # noqa: E402

SHAPE = (64, 128)


@pytest.fixture()
def dataset(tmp_path):
    """(data root, dataset folder): a 2-log fake split and a dataset whose shards hold only their tokens."""
    root = tmp_path / "data"
    logs = write_fake_split(root, "mini", num_logs=2, scenes_per_log=1)
    config = DatasetConfig()
    ds = tmp_path / "ds"
    shards = []
    for log in logs:
        tokens = SceneLoader(root, "mini", config.scene_filter((log,))).tokens
        write_npz(ds / "shards" / f"{log}.npz", {"tokens": str_array(tokens)})
        shards.append({"file": f"shards/{log}.npz", "log_name": log})
    write_json(ds / "manifest.json", {"format": DATASET_FORMAT, "config": config.to_dict(), "shards": shards})
    return root, ds


def _encoder(images):
    assert tuple(images) == CAMERA_ORDER
    return np.full(SHAPE, float(np.mean([images[c].mean() for c in CAMERA_ORDER])) / 255.0)


def _provenance(tmp_path) -> dict:
    """What loading DINOv2 (timm layout, tiny widths) into an encoder reports."""
    torch.manual_seed(0)
    enc = SceneEncoder(tiny())
    sd = {k: v.clone().normal_() for k, v in enc.vit.state_dict().items() if ".lora_" not in k}
    write_safetensors(tmp_path / "model.safetensors", sd)
    return load_encoder_weights(SceneEncoder(tiny()), tmp_path / "model.safetensors", allow_partial=False).to_dict()


def test_token_cache_records_the_weights_provenance(dataset, tmp_path):
    root, ds = dataset
    weights = _provenance(tmp_path)
    assert weights["layout"] == "dinov2-timm" and weights["file"] == "model.safetensors"
    build_token_cache(ds, root, "mini", _encoder, "enc-a", token_shape=SHAPE, progress=False, encoder_weights=weights)
    index = json.loads((cache_dir(ds, "enc-a") / "index.json").read_text())
    assert index["encoder_weights"] == weights
    assert TokenCache(ds, "enc-a").encoder_weights == weights
    # a resumed build that does not pass it keeps it (same checksum, same weights)
    build_token_cache(ds, root, "mini", _encoder, "enc-a", token_shape=SHAPE, progress=False)
    assert TokenCache(ds, "enc-a").encoder_weights == weights


def test_cache_without_provenance_has_no_such_key(dataset):
    root, ds = dataset
    build_token_cache(ds, root, "mini", _encoder, "enc-b", token_shape=SHAPE, progress=False)
    index = json.loads((cache_dir(ds, "enc-b") / "index.json").read_text())
    assert "encoder_weights" not in index  # the index of a cache built as before is unchanged
    assert TokenCache(ds, "enc-b").encoder_weights is None
    with pytest.raises(ValueError, match="encoder_weights must be a dict"):
        build_token_cache(ds, root, "mini", _encoder, "enc-b", token_shape=SHAPE, progress=False,
                          encoder_weights="model.safetensors")
