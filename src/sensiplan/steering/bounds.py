"""Velocity, acceleration and jerk bounds of the four flat degrees of freedom x, y, z, yaw."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Degree-of-freedom order used by every bound and by the flat state.
DOF_NAMES: tuple[str, str, str, str] = ("x", "y", "z", "yaw")
NUM_DOFS = 4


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
    j_max (4,) [m/s^3; rad/s^3]. Every entry must be positive and finite; the arrays are
    stored read-only.
    """

    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray

    def __post_init__(self) -> None:
        for name in ("v_max", "a_max", "j_max"):
            object.__setattr__(self, name, _as_positive_dof_vector(name, getattr(self, name)))

    @classmethod
    def default(cls) -> SteeringBounds:
        """The authors' bounds (reference.md).

        x, y, z: v 5.0, a 1.5, j 15; yaw: v 0.5, a 0.25, j 8.
        """
        return cls(
            v_max=np.array([5.0, 5.0, 5.0, 0.5]),
            a_max=np.array([1.5, 1.5, 1.5, 0.25]),
            j_max=np.array([15.0, 15.0, 15.0, 8.0]),
        )

    def to_dict(self) -> dict[str, list[float]]:
        """Plain lists, for JSON / TOML reports."""
        return {
            "v_max": self.v_max.tolist(),
            "a_max": self.a_max.tolist(),
            "j_max": self.j_max.tolist(),
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SteeringBounds):
            return NotImplemented
        return (
            np.array_equal(self.v_max, other.v_max)
            and np.array_equal(self.a_max, other.a_max)
            and np.array_equal(self.j_max, other.j_max)
        )

    def __hash__(self) -> int:
        return hash((tuple(self.v_max), tuple(self.a_max), tuple(self.j_max)))
