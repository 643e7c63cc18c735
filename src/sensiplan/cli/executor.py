"""`--executor local|dask` and `--scheduler ADDRESS` of `dataset`, `benchmark` and `optimise`.

``local`` (the default) keeps each command's own way: a process pool for `dataset`, one
process for `benchmark` and `optimise`. ``dask`` runs the same tasks on a Dask distributed
cluster: the one at ``--scheduler ADDRESS`` (e.g. tcp://10.0.0.5:8786, started with `dask
scheduler` and `dask worker`), or with no address an embedded ``LocalCluster`` of ``--workers``
single-threaded worker processes on this machine's loopback interface (127.0.0.1, no
dashboard). Every task is seeded by itself (a dataset shard by the trajectory indices, a plan
by seed + index, an `optimise` Monte Carlo sweep by --seed), so the results equal a local
run's; the parent process writes every output, in the local run's order, so the output folder
is resumable as before.

Workers get sensiplan's JAX settings (float64, XLA flags, compilation cache) before any task
runs: a worker plugin calls ``sensiplan.configure_jax()`` when it starts (for a LocalCluster the
XLA flags and this process's compilation cache folder are also in the worker processes'
environment, so they hold before JAX loads and the workers load the programs this process
compiled: JAX's cache key includes the XLA flags and the cache folder's name).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager

from sensiplan.cli import CliError
from sensiplan.cli.common import positive_int

EXECUTORS = ("local", "dask")


def add_executor_arguments(parser: argparse.ArgumentParser, workers: bool = False) -> None:
    """--executor and --scheduler; with ``workers`` also --workers (the embedded
    LocalCluster's processes, default 2), for commands with no --workers of their own."""
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help="local (this machine's processes, the default) or dask (a Dask "
                        "distributed cluster: --scheduler, else a LocalCluster here)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="--executor dask: address of a running Dask scheduler (default: "
                        "an embedded LocalCluster of --workers processes on 127.0.0.1)")
    if workers:
        parser.add_argument("--workers", type=positive_int, default=2, metavar="N",
                            help="--executor dask without --scheduler: worker processes of the "
                            "LocalCluster (default 2)")


def check_executor_arguments(args: argparse.Namespace) -> None:
    if args.scheduler is not None and args.executor != "dask":
        raise CliError("--scheduler is only used with --executor dask")


def _jax_settings_plugin():
    """A Dask worker plugin that applies sensiplan's JAX settings in each worker before its
    first task (made here so that importing this module needs no dask)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class SensiplanJaxSettings(WorkerPlugin):
        name = "sensiplan-jax-settings"

        def setup(self, worker) -> None:
            import sensiplan

            sensiplan.configure_jax()

    return SensiplanJaxSettings()


def _compilation_cache_dir() -> str | None:
    """The compilation cache folder this process uses (its real path, "off" for none), for
    the embedded cluster's workers: they then compute the same cache keys and load the
    programs this process compiled. None when this process has not configured JAX (the workers
    then read $SENSIPLAN_JAX_CACHE like any process)."""
    import sys

    jax = sys.modules.get("jax")
    if jax is not None and jax.config.jax_enable_x64:  # configure_jax() has run here
        return jax.config.jax_compilation_cache_dir or "off"
    if "SENSIPLAN_JAX_CACHE" in os.environ:
        cache = os.environ["SENSIPLAN_JAX_CACHE"]
        return cache if cache.lower() == "off" else os.path.realpath(os.path.expanduser(cache))
    return None


@contextmanager
def dask_executor(scheduler: str | None, workers: int) -> Iterator[Executor]:
    """A ``concurrent.futures.Executor`` running on Dask workers (module docstring); the
    cluster (embedded or remote client) is closed on exit."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as error:
        raise CliError(
            f"--executor dask needs the dask distributed package ({error}); install it with "
            "pip install 'dask[distributed]'"
        ) from error
    from sensiplan.jax_config import XLA_FLAGS_DEFAULT

    cluster = None
    try:
        if scheduler is None:
            env = {"XLA_FLAGS": os.environ.get("XLA_FLAGS", XLA_FLAGS_DEFAULT)}
            cache = _compilation_cache_dir()
            if cache is not None:
                env["SENSIPLAN_JAX_CACHE"] = cache
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, env=env, silence_logs=40,
            )  # fmt: skip
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="20s")
    except OSError as error:
        if cluster is not None:
            cluster.close()
        where = scheduler or "a LocalCluster on 127.0.0.1"
        raise CliError(f"--executor dask: cannot reach {where} ({error})") from error
    try:
        client.register_plugin(_jax_settings_plugin())
        yield client.get_executor(pure=False)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
