import os

# A persistent compilation cache local to the checkout keeps repeated test runs fast.
os.environ.setdefault(
    "SENSIPLAN_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")
)
os.environ.setdefault("MPLBACKEND", "Agg")

import sensiplan  # noqa: E402

sensiplan.configure_jax()  # float64 before any test builds arrays
