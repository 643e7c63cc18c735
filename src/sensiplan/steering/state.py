"""The flat state of a tree node: x, y, z, yaw with their first two derivatives."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:  # pragma: no cover
    from sensiplan.trajectory import DesiredTrajectory

FLAT_STATE_DIM = 12
#: Slices into the 12-vector, DOF order x, y, z, yaw within each block.
DOF_POSITION = slice(0, 4)
DOF_VELOCITY = slice(4, 8)
DOF_ACCELERATION = slice(8, 12)


def _vector3(name: str, value: ArrayLike | None) -> np.ndarray:
    if value is None:
        return np.zeros(3)
    array = np.asarray(value, dtype=float)
    if array.shape != (3,):
        raise ValueError(
            f"FlatState {name} must have shape (3,), got shape {array.shape}: {value!r}"
        )
    return array


@dataclass(frozen=True, eq=False)
class FlatState:
    """A 12-vector ``[x, y, z, yaw, vx, vy, vz, yaw_rate, ax, ay, az, yaw_acc]``.

    Units: m, rad, m/s, rad/s, m/s^2, rad/s^2. Positions come first, then velocities, then
    accelerations, DOF order x, y, z, yaw. The vector is stored read-only and must be finite.
    Yaw is not wrapped: a steering segment may end at a yaw outside [-pi, pi].
    """

    vector: np.ndarray

    def __post_init__(self) -> None:
        try:
            array = np.array(self.vector, dtype=float)
        except (TypeError, ValueError) as error:
            raise ValueError(f"FlatState vector must be 12 numbers, got {self.vector!r}") from error
        if array.shape != (FLAT_STATE_DIM,):
            raise ValueError(
                "FlatState vector must have shape (12,) [x,y,z,yaw, v(4), a(4)], "
                f"got shape {array.shape}"
            )
        if not np.all(np.isfinite(array)):
            raise ValueError(f"FlatState vector must be finite, got {array.tolist()}")
        array.setflags(write=False)
        object.__setattr__(self, "vector", array)

    # ---- constructors -------------------------------------------------------------------
    @classmethod
    def from_components(
        cls,
        position: ArrayLike,
        yaw: float = 0.0,
        velocity: ArrayLike | None = None,
        yaw_rate: float = 0.0,
        acceleration: ArrayLike | None = None,
        yaw_acceleration: float = 0.0,
    ) -> FlatState:
        """Build from position (3,) [m], yaw [rad], velocity (3,) [m/s], yaw_rate [rad/s],
        acceleration (3,) [m/s^2] and yaw_acceleration [rad/s^2] (missing ones are zero)."""
        vector = np.empty(FLAT_STATE_DIM)
        vector[0:3] = _vector3("position", position)
        vector[3] = float(yaw)
        vector[4:7] = _vector3("velocity", velocity)
        vector[7] = float(yaw_rate)
        vector[8:11] = _vector3("acceleration", acceleration)
        vector[11] = float(yaw_acceleration)
        return cls(vector)

    @classmethod
    def from_position(cls, position: ArrayLike, yaw: float = 0.0) -> FlatState:
        """A rest state (zero velocity and acceleration) at position (3,) [m] and yaw [rad]."""
        return cls.from_components(position, yaw)

    @classmethod
    def from_dofs(
        cls, position: ArrayLike, velocity: ArrayLike, acceleration: ArrayLike
    ) -> FlatState:
        """Build from three (4,) per-DOF vectors (x, y, z, yaw)."""
        return cls(np.concatenate([np.ravel(position), np.ravel(velocity), np.ravel(acceleration)]))

    @classmethod
    def from_trajectory_sample(cls, trajectory: DesiredTrajectory, index: int = -1) -> FlatState:
        """The flat state at sample ``index`` of a desired trajectory (default: its end)."""
        return cls.from_components(
            trajectory.position[index],
            trajectory.yaw[index],
            trajectory.velocity[index],
            trajectory.yaw_rate[index],
            trajectory.acceleration[index],
            trajectory.yaw_acceleration[index],
        )

    # ---- accessors ----------------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        """(3,) [m]."""
        return self.vector[0:3]

    @property
    def yaw(self) -> float:
        """[rad], not wrapped."""
        return float(self.vector[3])

    @property
    def velocity(self) -> np.ndarray:
        """(3,) [m/s]."""
        return self.vector[4:7]

    @property
    def yaw_rate(self) -> float:
        """[rad/s]."""
        return float(self.vector[7])

    @property
    def acceleration(self) -> np.ndarray:
        """(3,) [m/s^2]."""
        return self.vector[8:11]

    @property
    def yaw_acceleration(self) -> float:
        """[rad/s^2]."""
        return float(self.vector[11])

    @property
    def dof_position(self) -> np.ndarray:
        """(4,) x, y, z [m], yaw [rad]."""
        return self.vector[DOF_POSITION]

    @property
    def dof_velocity(self) -> np.ndarray:
        """(4,) [m/s, rad/s]."""
        return self.vector[DOF_VELOCITY]

    @property
    def dof_acceleration(self) -> np.ndarray:
        """(4,) [m/s^2, rad/s^2]."""
        return self.vector[DOF_ACCELERATION]

    @property
    def is_rest(self) -> bool:
        """True when every velocity and acceleration is exactly zero."""
        return not np.any(self.vector[4:])

    def with_yaw(self, yaw: float) -> FlatState:
        """A copy with another yaw [rad]."""
        vector = self.vector.copy()
        vector[3] = float(yaw)
        return FlatState(vector)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FlatState):
            return NotImplemented
        return bool(np.array_equal(self.vector, other.vector))

    def __hash__(self) -> int:
        return hash(self.vector.tobytes())

    def __repr__(self) -> str:
        return (
            f"FlatState(position={self.position.tolist()}, yaw={self.yaw}, "
            f"velocity={self.velocity.tolist()}, yaw_rate={self.yaw_rate}, "
            f"acceleration={self.acceleration.tolist()}, yaw_acceleration={self.yaw_acceleration})"
        )


def as_flat_vector(state: FlatState | ArrayLike, name: str = "state") -> np.ndarray:
    """The (12,) vector of a FlatState or of anything array-like of that shape."""
    if isinstance(state, FlatState):
        return state.vector
    array = np.asarray(state, dtype=float)
    if array.shape != (FLAT_STATE_DIM,):
        raise ValueError(f"{name} must be a FlatState or a (12,) vector, got shape {array.shape}")
    return array


def as_flat_vectors(states: ArrayLike, name: str = "states") -> np.ndarray:
    """An (N, 12) array of flat-state vectors (a single (12,) vector becomes (1, 12))."""
    if isinstance(states, FlatState):
        return states.vector[None, :]
    if isinstance(states, list | tuple) and states and isinstance(states[0], FlatState):
        return np.stack([s.vector for s in states])
    array = np.asarray(states, dtype=float)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != FLAT_STATE_DIM:
        raise ValueError(f"{name} must have shape (N, 12), got shape {array.shape}")
    return array


def jerk_feasible(
    velocity: ArrayLike, acceleration: ArrayLike, v_max: ArrayLike, j_max: ArrayLike
) -> np.ndarray:
    """Per DOF: ``|v| + a^2 / (2 j_max) <= v_max``, i.e. |a| <= sqrt(2 j_max (v_max - |v|)).

    A state meeting this can be braked to zero acceleration (and reached from one) without
    exceeding v_max, whichever sign its acceleration has. Broadcasts over leading axes.
    """
    velocity = np.asarray(velocity, dtype=float)
    acceleration = np.asarray(acceleration, dtype=float)
    return np.abs(velocity) + acceleration**2 / (2.0 * np.asarray(j_max)) <= np.asarray(v_max)
