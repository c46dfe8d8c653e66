"""`drivever cache-tokens`: encode every scene of a verification dataset once with a frozen encoder (a mini-drivor
planner's, or DrivoR's / DINOv2's pretrained weights): the token cache DriveVer trains on
(models/token_encoder.py, dataset/token_cache.py)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from models.pretrained_options import PretrainedLoad
from parallel import Parallel
from parallel.threads import check_threads
from stages.encoder_flags import WEIGHTS_KINDS, partial_load_hint, pretrained_flags
from stages.flags import flag
from stages.parallel_flags import parallel_flags
from stages.stage import Stage
from stages.torch_flags import DEVICES, threads_flag


@dataclass(frozen=True)
class CacheTokensOptions:
    """Encode every dataset scene once with a frozen encoder (the token cache)."""

    data: Path = flag(help="data root the dataset was built from")
    split: str = flag(help="the dataset's split")
    encoder: Path = flag(help="a mini-drivor planner checkpoint (or an encoder file) whose frozen encoder makes the "
                              f"tokens; or {WEIGHTS_KINDS}")
    out: Path = flag(help="the verification dataset folder (DS)")
    pretrained: PretrainedLoad = pretrained_flags()
    device: str = flag("cpu", "torch device", choices=DEVICES)
    threads: int = threads_flag(training=False)
    quiet: bool = flag(False, "no progress bar", result=False)
    parallel: Parallel = parallel_flags()

    def __post_init__(self) -> None:
        if self.device not in DEVICES:
            raise ValueError(f"device {self.device!r} is not one of {DEVICES}")
        check_threads(self.threads)


def run(options: CacheTokensOptions) -> dict:
    """Encode the scenes not cached yet (per log); the cache summary (folder, scenes, encoded now, seconds,
    encoder checksum, the pretrained weights' record or None)."""
    from models.token_encoder import cache_tokens

    o = options
    with partial_load_hint():
        return cache_tokens(data=o.data, split=o.split, encoder=o.encoder, out=o.out, pretrained=o.pretrained,
                            device=o.device, threads=o.threads, parallel=o.parallel, progress=not o.quiet)


def main(options: CacheTokensOptions) -> int:
    s = run(options)
    print(f"token cache {s['dir']}: {s['scenes']} scenes ({s['scenes_encoded']} encoded now, {s['seconds']:.1f} s), "
          f"encoder checksum {s['encoder_checksum'][:16]}")
    return 0


STAGE = Stage("cache-tokens", CacheTokensOptions, run, main)
