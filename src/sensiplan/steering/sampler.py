"""Random flat states from which (and to which) a bounded Kinospline exists."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from sensiplan.steering.bounds import NUM_DOFS, SteeringBounds, stop_velocity_change
from sensiplan.steering.state import FLAT_STATE_DIM, FlatState


def _workspace_corner(name: str, value: ArrayLike) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"StateSampler {name} must be 3 numbers, got {value!r}") from error
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"StateSampler {name} must be 3 finite numbers (x, y, z), got {value!r}")
    return array


class StateSampler:
    """Uniform random flat states in a workspace box (seeded numpy Generator).

    Position uniform in [workspace_min, workspace_max] (3,) [m]; yaw uniform in [-pi, pi]; per
    DOF (x, y, z, yaw) velocity uniform in +-v_max and acceleration uniform in +-a_max, kept
    only when |v| + |dv_stop(a)| <= v_max, dv_stop(a) the velocity gained while a is brought to
    0 within the jerk and snap bounds (``snap_feasible``; rejection sampling, so the (v, a)
    pair is uniform over the feasible region). With ``rest=True`` velocity and acceleration are
    zero. Such states can start and end a bounded motion, snap-bounded or jerk-limited (the
    snap-limited stop gain is the larger).
    """

    def __init__(
        self,
        workspace_min: ArrayLike,
        workspace_max: ArrayLike,
        bounds: SteeringBounds | None = None,
        seed: int | None = 0,
        rest: bool = False,
    ):
        self.workspace_min = _workspace_corner("workspace_min", workspace_min)
        self.workspace_max = _workspace_corner("workspace_max", workspace_max)
        for axis, low, high in zip("xyz", self.workspace_min, self.workspace_max, strict=True):
            if not low < high:
                raise ValueError(
                    f"StateSampler workspace_min[{axis}] = {low} must be below "
                    f"workspace_max[{axis}] = {high}"
                )
        self.bounds = SteeringBounds.default() if bounds is None else bounds
        if not isinstance(self.bounds, SteeringBounds):
            raise TypeError(
                f"StateSampler bounds must be a SteeringBounds, got {type(bounds).__name__}"
            )
        self.rest = bool(rest)
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def _velocity_acceleration(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        v_max, a_max = self.bounds.v_max, self.bounds.a_max
        j_max, s_max = self.bounds.j_max, self.bounds.s_max
        velocity = np.empty((n, NUM_DOFS))
        acceleration = np.empty((n, NUM_DOFS))
        missing = np.ones((n, NUM_DOFS), dtype=bool)
        while np.any(missing):
            count = int(missing.sum())
            rows, dofs = np.nonzero(missing)
            v = self._rng.uniform(-1.0, 1.0, count) * v_max[dofs]
            a = self._rng.uniform(-1.0, 1.0, count) * a_max[dofs]
            gain = np.abs(stop_velocity_change(a, j_max[dofs], s_max[dofs]))
            accepted = np.abs(v) + gain <= v_max[dofs]
            velocity[rows[accepted], dofs[accepted]] = v[accepted]
            acceleration[rows[accepted], dofs[accepted]] = a[accepted]
            missing[rows[accepted], dofs[accepted]] = False
        return velocity, acceleration

    def sample_many(self, n: int, rest: bool | None = None) -> np.ndarray:
        """n random flat-state vectors, shape (n, 12); ``rest`` overrides the sampler's."""
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(
                f"StateSampler.sample_many n must be a non-negative integer, got {n!r}"
            )
        rest = self.rest if rest is None else rest
        states = np.zeros((int(n), FLAT_STATE_DIM))
        states[:, 0:3] = self._rng.uniform(self.workspace_min, self.workspace_max, (n, 3))
        states[:, 3] = self._rng.uniform(-math.pi, math.pi, n)
        if not rest:
            states[:, 4:8], states[:, 8:12] = self._velocity_acceleration(int(n))
        return states

    def sample(self, rest: bool | None = None) -> FlatState:
        """One random FlatState."""
        return FlatState(self.sample_many(1, rest=rest)[0])
