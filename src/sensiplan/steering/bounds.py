"""Velocity, acceleration, jerk and snap bounds of the four flat degrees of freedom x, y, z, yaw."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

#: Degree-of-freedom order used by every bound and by the flat state.
DOF_NAMES: tuple[str, str, str, str] = ("x", "y", "z", "yaw")
NUM_DOFS = 4
#: The authors' snap bounds (x, y, z [m/s^4], yaw [rad/s^4]).
DEFAULT_S_MAX = np.array([30.0, 30.0, 30.0, 16.0])


def _as_positive_dof_vector(name: str, value: object) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"SteeringBounds.{name} must be 4 numbers (x, y, z, yaw), got {value!r}"
        ) from error
    if array.shape != (NUM_DOFS,):
        raise ValueError(
            f"SteeringBounds.{name} must have shape (4,) in DOF order x, y, z, yaw, "
            f"got shape {array.shape}: {value!r}"
        )
    for dof, entry in zip(DOF_NAMES, array, strict=True):
        if not np.isfinite(entry) or entry <= 0.0:
            raise ValueError(
                f"SteeringBounds.{name}[{dof}] must be positive and finite, got {entry!r}"
            )
    array = array.copy()
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class SteeringBounds:
    """Symmetric per-DOF bounds, DOF order x, y, z, yaw.

    v_max (4,) [m/s for x, y, z; rad/s for yaw]; a_max (4,) [m/s^2; rad/s^2];
    j_max (4,) [m/s^3; rad/s^3]; s_max (4,) [m/s^4; rad/s^4], the snap bound of the
    Kinospline steering (None: the authors' 30, 30, 30, 16; jerk-limited steering ignores it).
    Every entry must be positive and finite; the arrays are stored read-only.
    """

    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    s_max: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.s_max is None:
            object.__setattr__(self, "s_max", DEFAULT_S_MAX)
        for name in ("v_max", "a_max", "j_max", "s_max"):
            object.__setattr__(self, name, _as_positive_dof_vector(name, getattr(self, name)))

    @classmethod
    def default(cls) -> SteeringBounds:
        """The authors' bounds (reference.md).

        x, y, z: v 5.0, a 1.5, j 15, s 30; yaw: v 0.5, a 0.25, j 8, s 16.
        """
        return cls(
            v_max=np.array([5.0, 5.0, 5.0, 0.5]),
            a_max=np.array([1.5, 1.5, 1.5, 0.25]),
            j_max=np.array([15.0, 15.0, 15.0, 8.0]),
            s_max=DEFAULT_S_MAX,
        )

    def to_dict(self) -> dict[str, list[float]]:
        """Plain lists, for JSON / TOML reports."""
        return {
            "v_max": self.v_max.tolist(),
            "a_max": self.a_max.tolist(),
            "j_max": self.j_max.tolist(),
            "s_max": self.s_max.tolist(),
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SteeringBounds):
            return NotImplemented
        return (
            np.array_equal(self.v_max, other.v_max)
            and np.array_equal(self.a_max, other.a_max)
            and np.array_equal(self.j_max, other.j_max)
            and np.array_equal(self.s_max, other.s_max)
        )

    def __hash__(self) -> int:
        return hash((tuple(self.v_max), tuple(self.a_max), tuple(self.j_max), tuple(self.s_max)))


def transition_duration(change: ArrayLike, j_max: ArrayLike, s_max: ArrayLike) -> np.ndarray:
    """Time-optimal duration [s] of acceleration changes |change| with jerk 0 at both ends,
    |jerk| <= j_max, |snap| <= s_max (elementwise, broadcasting)."""
    change = np.abs(np.asarray(change, dtype=float))
    j_max = np.asarray(j_max, dtype=float)
    s_max = np.asarray(s_max, dtype=float)
    trapezoid = change * s_max >= j_max**2
    return np.where(trapezoid, change / j_max + j_max / s_max, 2.0 * np.sqrt(change / s_max))


def stop_velocity_change(
    acceleration: ArrayLike, j_max: ArrayLike, s_max: ArrayLike
) -> np.ndarray:
    """Velocity gained while the acceleration is brought to 0 as fast as possible (elementwise):
    transition_duration(a) * a / 2."""
    acceleration = np.asarray(acceleration, dtype=float)
    return 0.5 * transition_duration(acceleration, j_max, s_max) * acceleration


def snap_feasible(
    velocity: ArrayLike, acceleration: ArrayLike, bounds: SteeringBounds
) -> np.ndarray:
    """Per DOF (last axis of size 4): |v| + |stop_velocity_change(a)| <= v_max.

    A state meeting this can be braked to zero acceleration (and reached from one) by a
    snap-bounded motion without exceeding v_max, whichever sign its acceleration has."""
    velocity = np.asarray(velocity, dtype=float)
    acceleration = np.asarray(acceleration, dtype=float)
    gain = np.abs(stop_velocity_change(acceleration, bounds.j_max, bounds.s_max))
    return np.abs(velocity) + gain <= bounds.v_max
