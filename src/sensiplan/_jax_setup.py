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
