"""sensiplan: robust quadrotor motion planning with closed-loop sensitivity tubes.

Importing the package has no side effects. Call ``sensiplan.configure_jax()`` once before the
first computation (float64, XLA flags, compilation cache); the command line does it itself.
"""

from sensiplan.jax_config import configure_jax

__version__ = "0.1.0"

__all__ = ["__version__", "configure_jax"]
