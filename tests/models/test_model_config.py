"""ModelConfig presets, cross-field checks and the dict round trip."""
from __future__ import annotations

import json
from dataclasses import replace

import pytest

from models.config import PRESETS, ModelConfig, paper, tiny


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_round_trips_through_json(name):
    cfg = PRESETS[name]()
    again = ModelConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and isinstance(again.image_size, tuple)


def test_paper_numbers():
    cfg = paper()
    assert cfg.image_size == (672, 1148) and cfg.grid == (48, 82) and cfg.n_scene_tokens == 64
    assert (cfg.vit_dim, cfg.vit_depth, cfg.vit_heads, cfg.vit_mlp_dim, cfg.vit_registers) == (384, 12, 6, 1536, 4)
    assert (cfg.lora_rank, cfg.d_model, cfg.ffn_dim, cfg.n_layers) == (32, 256, 1024, 4)


@pytest.mark.parametrize("change, words", [
    (dict(image_size=(100, 196)), "multiple of patch_size"),
    (dict(vit_heads=5), "vit_dim"),
    (dict(n_heads=3), "d_model"),
    (dict(camera_order=("CAM_F0", "CAM_F0", "CAM_R0", "CAM_B0")), "camera_order"),
    (dict(dropout=1.0), "dropout"),
    (dict(traj_scale=(1.0, 0.0, 1.0)), "traj_scale"),
    (dict(refine_target="offset"), "refine_target"),
    (dict(n_layers=0), "n_layers"),
    (dict(lora_rank=1.5), "lora_rank"),
])
def test_bad_fields_raise(change, words):
    with pytest.raises(ValueError, match=words):
        replace(tiny(), **change)


def test_from_dict_names_missing_and_unknown_keys():
    d = tiny().to_dict()
    del d["d_model"]
    d["colour"] = 1
    with pytest.raises(ValueError, match=r"missing keys \['d_model'\].*unknown keys \['colour'\]"):
        ModelConfig.from_dict(d)


def test_config_is_frozen():
    with pytest.raises(Exception):
        tiny().d_model = 3
