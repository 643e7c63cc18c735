"""The generic robot/controller pair of paper eq. (1)-(2).

A system is plain JAX functions; nothing downstream (sensitivity, tubes, Monte Carlo, planners)
may know which robot it is. All Jacobians of eq. (3) come from autodiff of these functions.

Reference vector (one time instant, produced by interpolating a DesiredTrajectory):
    ref = [x_d (3), v_d (3), a_d (3), j_d (3), yaw_d, yaw_rate_d, yaw_acc_d, s_d (3)]
    (REF_DIM = 18; units m, m/s, m/s^2, m/s^3, rad, rad/s, rad/s^2, m/s^4). The snap s_d was
    appended last, so the indices of the other components are those of the earlier 15-vector.
Systems with fewer flat outputs simply ignore the components they do not use.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import jax
import numpy as np

REF_DIM = 18
REF_POSITION = slice(0, 3)
REF_VELOCITY = slice(3, 6)
REF_ACCELERATION = slice(6, 9)
REF_JERK = slice(9, 12)
REF_YAW = 12
REF_YAW_RATE = 13
REF_YAW_ACC = 14
REF_SNAP = slice(15, 18)


@dataclass(frozen=True, eq=False)
class ClosedLoopSystem:
    """A robot f(q, u, p) tracked by a controller (g, h) that only knows p_c.

    dynamics(q, u, p) -> dq/dt                                   (f, paper eq. 1)
    controller_dynamics(xi, q, ref, p_c, k_c) -> dxi/dt          (g, paper eq. 2)
    controller_output(xi, q, ref, p_c, k_c) -> u                 (h, paper eq. 2)
    initial_state(ref0, p_c) -> (q0, xi0): the state the robot starts in when a desired
        trajectory is given on its own (on its first desired state, at rest in attitude rate).
    pose(q) -> (position (3,) [m], rotation (3, 3)): where the robot's body frame is in a
        state, for collision checks and Monte Carlo verdicts.
    reference_pose(ref) -> (position (3,), rotation (3, 3)): the body pose a reference sample
        asks for (the nominal check of desired states; e.g. the quadrotor's attitude implied by
        the desired acceleration and yaw).
    reference_features(ref, p_c, k_c) -> extra (optional): state-independent quantities the
        controller derives from the reference alone (e.g. the Lee controller's yaw-only or
        flatness feed-forward body rate). The rollout evaluates it once per integration stage
        time, vectorised over the whole trajectory, and passes concatenate([ref, extra]) to g
        and h; g and h must also accept the plain (REF_DIM,) ref and then compute those
        quantities themselves. None (e.g. the Lee controller's default feed-forward, which
        depends on the state): g and h get the plain ref and compute everything themselves.
    param_lower_bounds (param_dim,) or None: exclusive physical lower bounds of the true
        parameters (e.g. a mass must stay > 0); -inf for a parameter with no bound, None for
        none at all. ``parameter_bound_violation`` checks an uncertainty box and parameter
        changes against them, so a caller can refuse what the dynamics cannot represent.
    param_upper_bounds (param_dim,) or None: exclusive physical upper bounds of the true
        parameters (e.g. the quadrotor's centre of mass must stay within its hover limit); inf
        for a parameter with no bound, None for none at all; checked with the lower ones.
    input_lower_bounds (input_dim,) or None: the lowest inputs the actuators can produce (e.g.
        the quadrotor's squared rotor speeds >= 0); input bounds below them are refused
        (``EstimatorContext.from_scene``), since the robust check and the verdict would then
        accept inputs the robot cannot make.

    Hashing is by identity (eq=False) so a system can be a static argument of jax.jit;
    p, p_c and k_c are traced arrays, so changing gains never recompiles.
    """

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    param_names: tuple[str, ...]
    controller_state_dim: int
    dynamics: Callable
    controller_dynamics: Callable
    controller_output: Callable
    initial_state: Callable
    pose: Callable
    reference_pose: Callable
    nominal_params: np.ndarray
    default_gains: np.ndarray
    delta_p: np.ndarray
    input_min: np.ndarray
    input_max: np.ndarray
    # State index groups used for tubes and reports ("position", "orientation", ...).
    state_groups: dict[str, tuple[int, ...]] = field(default_factory=dict)
    gain_names: tuple[str, ...] = ()
    reference_features: Callable | None = None
    param_lower_bounds: np.ndarray | None = None
    input_lower_bounds: np.ndarray | None = None
    param_upper_bounds: np.ndarray | None = None

    def __post_init__(self) -> None:
        # a size that disagrees with the names would be broadcast or indexed silently by JAX
        # (one gain where the controller reads two: both read the first)
        sizes = {
            "nominal_params": (self.nominal_params, len(self.param_names), "param_names"),
            "delta_p": (self.delta_p, len(self.param_names), "param_names"),
            "input_min": (self.input_min, len(self.input_names), "input_names"),
            "input_max": (self.input_max, len(self.input_names), "input_names"),
            "param_lower_bounds": (self.param_lower_bounds, len(self.param_names),
                                   "param_names"),
            "param_upper_bounds": (self.param_upper_bounds, len(self.param_names),
                                   "param_names"),
            "input_lower_bounds": (self.input_lower_bounds, len(self.input_names),
                                   "input_names"),
        }
        if self.gain_names:
            sizes["default_gains"] = (self.default_gains, len(self.gain_names), "gain_names")
        for field_name, (value, length, names) in sizes.items():
            if value is None:
                continue
            shape = np.shape(value)
            if shape != (length,):
                raise ValueError(f"ClosedLoopSystem {self.name!r}: {field_name} has shape "
                                 f"{shape}, but {names} names {length}")
        for group, indices in self.state_groups.items():
            bad = [i for i in indices if not 0 <= int(i) < len(self.state_names)]
            if bad:
                raise ValueError(f"ClosedLoopSystem {self.name!r}: state_groups[{group!r}] has "
                                 f"indices {bad} outside the {len(self.state_names)} states")

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def input_dim(self) -> int:
        return len(self.input_names)

    @property
    def param_dim(self) -> int:
        return len(self.param_names)

    @property
    def position_indices(self) -> tuple[int, ...]:
        """State indices of the body origin's world position (state_groups["position"]); the
        planners and verdicts need three (x, y, z)."""
        return tuple(self.state_groups["position"])

    def parameter_bound_violation(
        self, delta_p: np.ndarray, deltas: Sequence[np.ndarray] = ()
    ) -> tuple[int, int, float] | None:
        """The first place where the lowest true parameters reach a lower bound or the
        highest an upper bound, or None.

        The lowest parameters are the box corner nominal_params - delta_p (the Monte Carlo draws
        reach it), then that corner plus the decreases (negative parts) of deltas[0], of
        deltas[0] and deltas[1], ...: the parameter changes can fire in any order (events at
        times in any list order, ring events when a ring is caught), so a later increase never
        excuses a decrease; the highest likewise from nominal_params + delta_p with the
        increases. Returns (step, index, value): step -1 for the corner itself, k after the
        changes of deltas[0..k]; index of the parameter; the value it reaches
        (``parameter_bound_text`` says which bound)."""
        nominal, box = np.asarray(self.nominal_params, float), np.asarray(delta_p, float)
        lowest, highest = nominal - box, nominal + box
        for step, delta in enumerate([np.zeros_like(lowest), *deltas]):
            delta = np.asarray(delta, dtype=float)
            lowest = lowest + np.minimum(delta, 0.0)
            highest = highest + np.maximum(delta, 0.0)
            found = self.parameter_range_violation(lowest, highest)
            if found is not None:
                return step - 1, *found
        return None

    def parameter_range_violation(
        self, lowest: np.ndarray, highest: np.ndarray
    ) -> tuple[int, float] | None:
        """(index, value) of the first of the lowest (param_dim,) parameters at or below its
        lower bound, else of the highest at or above its upper bound (NaN counts as either);
        None when both lie within the physical bounds (or the system declares none)."""
        n = len(self.param_names)
        lower = np.full(n, -np.inf) if self.param_lower_bounds is None else np.asarray(
            self.param_lower_bounds, dtype=float)  # fmt: skip
        upper = np.full(n, np.inf) if self.param_upper_bounds is None else np.asarray(
            self.param_upper_bounds, dtype=float)  # fmt: skip
        lowest, highest = np.asarray(lowest, float), np.asarray(highest, float)
        for values, bad in ((lowest, ~(lowest > lower)), (highest, ~(highest < upper))):
            if bad.any():
                index = int(np.argmax(bad))
                return index, float(values[index])
        return None

    def parameter_bound_text(self, index: int, value: float) -> tuple[str, str]:
        """For a violation of ``parameter_bound_violation``: (the box corner it is at,
        "nominal - delta_p" or "nominal + delta_p"; the bound, "it must stay above 0" or
        "it must stay below 0.115")."""
        lower = -np.inf if self.param_lower_bounds is None else float(
            np.asarray(self.param_lower_bounds)[index])  # fmt: skip
        upper = np.inf if self.param_upper_bounds is None else float(
            np.asarray(self.param_upper_bounds)[index])  # fmt: skip
        if math.isnan(value):
            return "nominal +- delta_p", f"it must be a number between {lower:g} and {upper:g}"
        if not value < upper:
            return "nominal + delta_p", f"it must stay below {upper:g}"
        return "nominal - delta_p", f"it must stay above {lower:g}"

    def poses(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Positions (..., 3) and rotations (..., 3, 3) of states q (..., nq) (vmapped pose)."""
        flat = q.reshape(-1, q.shape[-1])
        positions, rotations = jax.vmap(self.pose)(flat)
        return positions.reshape(q.shape[:-1] + (3,)), rotations.reshape(q.shape[:-1] + (3, 3))

    def reference_poses(self, ref: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Positions (..., 3) and rotations (..., 3, 3) asked for by reference samples
        (..., REF_DIM) (vmapped reference_pose)."""
        flat = ref.reshape(-1, ref.shape[-1])
        positions, rotations = jax.vmap(self.reference_pose)(flat)
        shape = ref.shape[:-1]
        return positions.reshape(shape + (3,)), rotations.reshape(shape + (3, 3))
