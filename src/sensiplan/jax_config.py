"""JAX configuration shared by the whole package.

Sensitivities need float64 (finite-difference checks at 1e-5 relative error and radii of
1e-4 m on 10 m trajectories), so x64 is switched on before any array is made. A persistent
compilation cache keeps repeated CLI calls and the test suite from recompiling.
"""

from __future__ import annotations

import os

# Rollouts are long chains of tiny kernels: Eigen's intra-op thread pool only adds hand-off
# cost to them (measured on 2 cores: 1 s sensitivity edge 6.4 -> 2.4 ms, 30-run Monte Carlo
# 101 -> 25 ms). Batched calls still use the cores through XLA's own parallelism. A user's own
# XLA_FLAGS take precedence.
if "XLA_FLAGS" not in os.environ:
    os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

_cache_dir = os.environ.get("SENSIPLAN_JAX_CACHE", os.path.expanduser("~/.cache/sensiplan/jax"))
if _cache_dir and _cache_dir.lower() != "off":
    try:
        os.makedirs(_cache_dir, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", _cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    except OSError:  # read-only home: run without the cache
        pass


def _idlest_core(allowed: set[int]) -> int:
    """The allowed core with the most idle time over ~30 ms (/proc/stat), else the lowest."""
    import time

    def idle() -> dict[int, int]:
        out = {}
        try:
            with open("/proc/stat") as stat:
                for line in stat:
                    name, *fields = line.split()
                    if name.startswith("cpu") and name[3:].isdigit():
                        out[int(name[3:])] = int(fields[3]) + int(fields[4])
        except OSError:
            pass
        return out

    before = idle()
    time.sleep(0.03)
    after = idle()
    scores = {c: after.get(c, 0) - before.get(c, 0) for c in allowed}
    return max(sorted(allowed), key=lambda c: (scores[c], -c))


def run_xla_on_one_core() -> None:
    """Create JAX's CPU backend with a one-thread pool pinned to the idlest core.

    XLA:CPU sizes its thread pool by the process's CPU affinity and runs each executable on it;
    with two pool threads a rollout's thousands of tiny kernels bounce between cores (measured:
    1 s sensitivity edge 3.5-4.0 ms, with one pinned pool thread 2.2-2.6 ms; 5 s trajectory
    19 -> 10 ms). Only the pool is pinned: the caller's affinity is restored afterwards. Must be
    called before the first JAX computation to have an effect (later it only initialises
    nothing new); single-process commands call it, multi-process ones (dataset) do not.
    """
    if not hasattr(os, "sched_getaffinity"):
        return
    try:
        allowed = os.sched_getaffinity(0)
        if len(allowed) > 1:
            os.sched_setaffinity(0, {_idlest_core(allowed)})
        try:
            jax.devices()
            jax.numpy.zeros(1).block_until_ready()
        finally:
            os.sched_setaffinity(0, allowed)
    except OSError:  # affinity not permitted here: run as is
        pass
