"""JAX configuration shared by the whole package.

Sensitivities need float64 (finite-difference checks at 1e-5 relative error and radii of
1e-4 m on 10 m trajectories), so x64 is switched on before any array is made. A persistent
compilation cache keeps repeated CLI calls and the test suite from recompiling.
"""

from __future__ import annotations

import os

import jax

jax.config.update("jax_enable_x64", True)

_cache_dir = os.environ.get("SENSIPLAN_JAX_CACHE", os.path.expanduser("~/.cache/sensiplan/jax"))
if _cache_dir and _cache_dir.lower() != "off":
    try:
        os.makedirs(_cache_dir, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", _cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    except OSError:  # read-only home: run without the cache
        pass
