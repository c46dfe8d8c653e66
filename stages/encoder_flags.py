"""The options of the stages that take an encoder's weights from a file (cache-tokens, train-planner, export): the
file's kinds, and the switch that lets a file that does not fully match the encoder load partially
(models/token_encoder.py, models/pretrained.py)."""
from __future__ import annotations

import contextlib
from typing import Iterator

from models.config import PRESETS
from models.pretrained_options import PretrainedLoad
from stages.flags import Flag, flag, nested

WEIGHTS_KINDS = ("a DrivoR checkpoint, or DINOv2 ViT-S/14-reg4 weights (timm model.safetensors, Meta .pth); the "
                 "layout is detected and printed")
PARTIAL_HELP = ("load a weights file that does not fully match the encoder: the tensors that fit are loaded, the rest "
                "keep the encoder's own values, and every missing, unexpected and mis-shaped key is printed and "
                "recorded (default: refused, with those keys listed)")


def allow_partial_flag():
    """An `allow_partial_weights: bool` options field (default False: a partial load is an error)."""
    return flag(False, PARTIAL_HELP)


def pretrained_flags():
    """A `pretrained: PretrainedLoad` options field: --encoder-config, --encoder-seed, --allow-partial-weights."""
    return nested(
        PretrainedLoad,
        config=Flag("for a DrivoR checkpoint or DINOv2 weights: the encoder preset they load into (paper: DrivoR's "
                    "ViT-S/14-reg4 at 672x1148, LoRA rank 32); a DriveVer file carries its own",
                    name="--encoder-config", choices=tuple(sorted(PRESETS))),
        seed=Flag("for DINOv2 weights: seed of the encoder parts the file lacks (the per-camera scene registers, "
                  "the neck)", name="--encoder-seed"),
        allow_partial=Flag(PARTIAL_HELP, name="--allow-partial-weights"),
    )


@contextlib.contextmanager
def partial_load_hint() -> Iterator[None]:
    """Re-raise a refused partial load (models.pretrained.PartialLoadError) naming the flag that allows it rather
    than the library's argument."""
    from models.pretrained import PartialLoadError

    try:
        yield
    except PartialLoadError as e:
        raise PartialLoadError(str(e).replace("allow_partial=True", "--allow-partial-weights")) from None
