"""sensiplan: robust quadrotor motion planning with closed-loop sensitivity tubes."""

from sensiplan import _jax_setup  # noqa: F401  (float64 + compilation cache, before anything else)

__version__ = "0.1.0"
