"""The options of every per-log stage (`--workers`, `--backend`, `--ray-address`, `--max-retries`,
`--ray-dashboard`): the `Parallel` dataclass of parallel/, nested into a stage's options."""
from __future__ import annotations

from parallel import BACKENDS, Parallel
from stages.argtypes import positive_int
from stages.flags import Flag, nested


def parallel_flags(workers: int = Parallel.workers):
    """A `parallel: Parallel` options field (default `Parallel(workers=workers)`); no result depends on it."""
    return nested(
        Parallel, Parallel(workers=workers),
        workers=Flag("local: worker processes; ray without --ray-address: CPUs of the Ray instance started here",
                     parse=positive_int, result=False),
        backend=Flag("local: processes on this machine; ray: Ray tasks (needs the cluster extra)", choices=BACKENDS,
                     result=False),
        ray_address=Flag("with --backend ray: the cluster's head, HOST:PORT or 'auto' (the cluster running here; "
                         "default: start a single-machine Ray instance)", metavar="ADDR", result=False),
        max_retries=Flag("extra attempts of a log whose task failed or whose worker died", result=False),
        ray_dashboard=Flag("with --backend ray and no --ray-address: also serve Ray's dashboard, on 127.0.0.1 only",
                           result=False),
    )
