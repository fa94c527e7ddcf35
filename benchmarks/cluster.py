"""Ray for the jobs (``pour sweep``, ``pour compare --address``): connecting, numba in the workers, and calls
spread over the cluster.

``address`` is Ray's: ``"auto"`` or ``HOST:PORT`` a running cluster (``ray start --head`` prints it), ``None``
the one in $RAY_ADDRESS if set (as in a Ray job), else a new local Ray with the machine's CPUs. A connection already open in this process
(``ray.init`` by a caller, e.g. a test with 2 CPUs) is used as it is.
"""

# Imported by Ray's workers to find the functions they run: nothing here imports pour_env or numba at module
# level (numba reads its cache folder and thread count when it loads).
from __future__ import annotations

import os
import pathlib
import tempfile


def numba_cache_dir() -> str:
    """The numba cache folder the workers of a node share: $NUMBA_CACHE_DIR, else <tmp>/pour-env-numba (each
    worker would otherwise compile every kernel it uses, ~20-35 s, where the package's own folder is read-only or
    not the same path in every worker)."""
    return os.environ.get("NUMBA_CACHE_DIR") or str(pathlib.Path(tempfile.gettempdir()) / "pour-env-numba")


def connect(address: str | None, cpus: int | None = None) -> bool:
    """Connect to Ray at ``address`` (module docstring), a local Ray with ``cpus`` CPUs (default: the machine's)
    if none; True if this call started the connection (the caller shuts it down). A UserError if no cluster
    answers there."""
    from pour_env.cli import UserError

    try:
        import ray
    except ImportError:
        raise UserError("Ray is not installed: pip install 'pour-env[scale]'") from None
    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or "local"
    if cpus is not None and address != "local":
        raise UserError(f"--cpus sets a local Ray's CPUs; the cluster at {address} has its own")
    try:
        ray.init(address=address, num_cpus=cpus, log_to_driver=False, include_dashboard=False, configure_logging=False)
    except ConnectionError as e:
        raise UserError(f"--address {address}: no Ray cluster there ({' '.join(str(e).split())})") from None
    return True


def set_numba_threads(cpus: int) -> int:
    """numba's threads in this worker: its CPU share (numba ignores OMP_NUM_THREADS); returns the count."""
    import numba

    numba.set_num_threads(max(1, min(cpus, numba.config.NUMBA_NUM_THREADS)))
    return numba.get_num_threads()


def _call(fn, args: tuple, cpus: int):
    set_numba_threads(cpus)
    return fn(*args)


def map_remote(fn, calls: list[tuple], address: str | None = None, cpus: int = 1) -> list:
    """``[fn(*args) for args in calls]``, each call a Ray task with ``cpus`` CPUs (numba's threads set to them)
    and the shared numba cache, in the order of ``calls``."""
    started = connect(address)
    import ray

    try:
        env = {"NUMBA_CACHE_DIR": numba_cache_dir(), "NUMBA_NUM_THREADS": str(cpus)}
        task = ray.remote(_call).options(num_cpus=cpus, runtime_env={"env_vars": env})
        return ray.get([task.remote(fn, args, cpus) for args in calls])
    finally:
        if started:
            ray.shutdown()
