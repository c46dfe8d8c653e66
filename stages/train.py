"""`drivever train`: train DriveVer on a verification dataset and its token cache (the run:
models/verifier_training.py; the loop's hyperparameters: `VerifierTrainOptions`, models/options.py).

Runs alone or under torchrun (`torchrun --nproc_per_node N -m drivever.cli train ...`; gloo on CPU, nccl on GPU);
rank 0 alone writes files and prints.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from models.config import PRESETS
from models.const import REFINE_TARGETS
from models.options import VerifierTrainOptions, check_fraction
from parallel.threads import check_threads
from stages.argtypes import fraction, positive_int
from stages.flags import Flag, flag, nested
from stages.stage import Stage
from stages.torch_flags import DEVICES, threads_flag


def verifier_loop_flags():
    """A `loop: VerifierTrainOptions` field: DriveVer's loop hyperparameters, each a flag of its own name."""
    return nested(
        VerifierTrainOptions,
        epochs=Flag("epochs over the training scenes", parse=positive_int),
        batch_size=Flag("global batch, scenes (each with its candidates)", parse=positive_int),
        lr=Flag("AdamW peak learning rate, cosine to 0"),
        weight_decay=Flag("AdamW weight decay"),
        lam=Flag("L = lam L_dir + (1 - lam) L_conf"),
        seed=Flag("random seed (initialisation, shuffling, held-out logs)"),
        warmup=Flag("fraction of the steps with a linear learning-rate warm-up", parse=fraction),
        grad_clip=Flag("clip the global gradient norm to this (0 = no clipping)"),
    )


@dataclass(frozen=True)
class TrainOptions:
    """Train DriveVer on a verification dataset and its token cache."""

    dataset: Path = flag(help="verification dataset folder with a token cache")
    out: Path = flag(help="the DriveVer checkpoint to write (V.pt)")
    config: str = flag("tiny", "DriveVer preset", choices=tuple(sorted(PRESETS)))
    encoder: Path | None = flag(None, "which token cache: the encoder file cache-tokens took (P.pt, or the DrivoR "
                                      "checkpoint / DINOv2 weights it loaded) (default: the dataset's only cache)")
    target: str = flag("direction", "refinement target: unit direction (cosine loss) or residual (L1)",
                       choices=REFINE_TARGETS)
    loop: VerifierTrainOptions = verifier_loop_flags()
    val_fraction: float = flag(0.1, "fraction of the logs held out for per-epoch AUROC / accuracy / cosine",
                               parse=fraction)
    run_dir: Path | None = flag(None, "per-epoch checkpoint + metrics.csv (default OUT.run)")
    resume: bool = flag(False, "continue RUN_DIR/last.pt")
    stop_after: int | None = flag(None, "run at most this many epochs now", parse=positive_int)
    device: str | None = flag(None, "default: cuda when available", choices=DEVICES)
    threads: int = threads_flag(training=True)

    def __post_init__(self) -> None:
        if self.target not in REFINE_TARGETS:
            raise ValueError(f"target {self.target!r} is not one of {REFINE_TARGETS}")
        if self.config not in PRESETS:
            raise ValueError(f"config {self.config!r} is not one of {sorted(PRESETS)}")
        check_fraction("val_fraction", self.val_fraction)
        check_threads(self.threads)

    def run_directory(self) -> Path:
        """The per-epoch folder: `run_dir`, or OUT.run beside the checkpoint."""
        return Path(self.run_dir) if self.run_dir else Path(str(self.out) + ".run")


def run(options: TrainOptions) -> list[dict]:
    """Train and write `options.out` once the last epoch is done; the metric rows of every epoch so far."""
    from models.verifier_training import train_verifier

    o = options
    return train_verifier(dataset=o.dataset, out=o.out, config=o.config, encoder=o.encoder, target=o.target,
                          loop=o.loop, val_fraction=o.val_fraction, run_dir=o.run_directory(), resume=o.resume,
                          stop_after=o.stop_after, device=o.device, threads=o.threads)


STAGE = Stage("train", TrainOptions, run)
