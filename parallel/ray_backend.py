"""The Ray backend: one Ray task per item on a cluster, or on a Ray instance started here (the `cluster` extra;
Ray is imported only when this backend runs).

A Ray instance started here (no `ray_address`) listens on 127.0.0.1 only: every port Ray opens (GCS, raylet,
object manager, workers, agents, metrics, the dashboard when asked for) binds to the node's address, and Ray's
single-machine mode (`RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`, its default on macOS and Windows) makes that address
127.0.0.1 on Linux too. Ray reads that variable once, when it is imported, so it is set before the import; a
process that imported Ray earlier without it gets BackendUnavailable instead of a Ray listening on the network.
Without it Ray binds to all interfaces even when given `_node_ip_address="127.0.0.1"` (it swaps a loopback
address for the machine's own). Its processes end with the driver (Ray's own fate sharing), and so do the tasks
of a driver connected to a cluster (Ray ends a job's workers when its driver goes).
"""
from __future__ import annotations

import ipaddress
import os
import socket
import sys

from parallel.core import CLUSTER_EXTRA, BackendUnavailable, Parallel, error_text, run_attempt

LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": Ray's single-machine mode, node address 127.0.0.1


def import_ray(local: bool = False):
    """The `ray` module, or BackendUnavailable naming the extra to install. `local`: for a Ray instance started
    here, so Ray's single-machine mode is set before Ray is imported."""
    if local:
        if "ray" in sys.modules and os.environ.get(LOCAL_ONLY_ENV) != "0":
            raise BackendUnavailable(f"Ray was imported before this run could set {LOCAL_ONLY_ENV}=0, so a Ray "
                                     "instance started here would listen on every network interface; set it in "
                                     "the environment (or import ray after this run starts), or pass the address "
                                     "of a running cluster")
        os.environ[LOCAL_ONLY_ENV] = "0"  # Ray's own processes inherit it
    try:
        import ray
    except ImportError as e:
        raise BackendUnavailable(f"--backend ray needs Ray, which is not installed ({e}); install the cluster "
                                 f"extra: {CLUSTER_EXTRA}") from None
    return ray


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast, with the address in the message, when nothing listens at HOST:PORT (Ray itself waits long)."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise BackendUnavailable(f"Ray address {address!r} is not 'auto', 'HOST:PORT' or 'ray://HOST:PORT'")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise BackendUnavailable(f"cannot reach the Ray cluster at {address} ({e}); start one with "
                                 f"`ray start --head --port {port}` or pass the head node's address") from None


def connect(parallel: Parallel):
    """The `ray` module connected to the cluster at `parallel.ray_address`, or to a Ray instance started here
    (loopback only), unless this process is connected already. The connection stays open for the next map of the
    same command (a dataset build maps twice) and is closed by Ray's own exit handler."""
    import logging

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():  # the caller's own connection, whatever it is
        return ray
    ray = import_ray(local=parallel.ray_address is None)
    kwargs = dict(logging_level=logging.WARNING, log_to_driver=True)
    if parallel.ray_address is None:
        context = ray.init(address="local", num_cpus=parallel.workers, include_dashboard=parallel.ray_dashboard,
                           dashboard_host="127.0.0.1", **kwargs)
        node_ip = ray.util.get_node_ip_address()
        if not ipaddress.ip_address(node_ip).is_loopback:
            ray.shutdown()
            raise BackendUnavailable(f"the Ray instance started here took the node address {node_ip}, not "
                                     f"127.0.0.1, so it would listen on the network ({LOCAL_ONLY_ENV}=0 did not "
                                     f"take effect); stopped it")
        if parallel.ray_dashboard:
            print(f"Ray dashboard: http://{context.dashboard_url} (this machine only; its token: "
                  f"`ray get-auth-token`)", file=sys.stderr)
        return ray
    check_reachable(parallel.ray_address)
    try:
        ray.init(address=parallel.ray_address, include_dashboard=False, **kwargs)
    except ConnectionError as e:
        raise BackendUnavailable(f"cannot connect to the Ray cluster at {parallel.ray_address}: {e}") from None
    return ray


def _ray_attempt(fn, item, key, counter, fault):
    """Body of one Ray task: count the attempt on the driver's counter actor, then run it."""
    import ray

    attempt = ray.get(counter.begin.remote(key))
    try:
        return run_attempt(fn, item, key, attempt, fault)
    except Exception as e:
        ray.get(counter.error.remote(key, error_text(e)))
        raise


class _AttemptCounter:
    """Ray actor: attempts and errors per key (Ray retries tasks itself, so the driver cannot count them)."""

    def __init__(self):
        self.attempts: dict[str, int] = {}
        self.errors: dict[str, list[str]] = {}

    def begin(self, key: str) -> int:
        n = self.attempts.get(key, 0)
        self.attempts[key] = n + 1
        return n

    def error(self, key: str, text: str) -> None:
        self.errors.setdefault(key, []).append(text)

    def of(self, key: str) -> tuple[int, list[str]]:
        return max(1, self.attempts.get(key, 0)), self.errors.get(key, [])


def ray_map(fn, items, keys, parallel: Parallel, fault, record) -> None:
    ray = connect(parallel)
    counter = ray.remote(num_cpus=0)(_AttemptCounter).remote()
    try:
        pending: list = []
        task = ray.remote(_ray_attempt).options(num_cpus=1, max_retries=parallel.max_retries, retry_exceptions=True)
        fn_ref = ray.put(fn)
        refs = {task.remote(fn_ref, item, key, counter, fault): i for i, (item, key) in enumerate(zip(items, keys))}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                i = refs[ref]
                try:
                    status, payload = "ok", ray.get(ref)
                except Exception as e:  # RayTaskError (the cause inside) or a lost worker / node
                    cause = getattr(e, "cause", None)
                    status, payload = "error", (error_text(cause) if isinstance(cause, BaseException)
                                                else f"{type(e).__name__}: {str(e).splitlines()[0]}")
                n, raised = ray.get(counter.of.remote(keys[i]))
                failed_attempts = n - (status == "ok")  # the rest died without raising (worker or node lost)
                errs = raised + ["worker process died"] * max(0, failed_attempts - len(raised))
                for k, text in enumerate(errs[: n - 1]):
                    record(i, k + 1, error=text, final=False)
                if status == "ok":
                    record(i, n, result=payload)
                else:
                    record(i, n, error=payload, final=True)
    finally:
        for ref in pending:  # only left when the driver stops early (bad input, interrupt)
            ray.cancel(ref)
        ray.kill(counter)
