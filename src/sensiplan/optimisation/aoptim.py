"""A-Optim (paper Sect. IV-C, VI-C): accuracy optimisation of a robust trajectory and its gains.

A robust random shortcut: at each iteration a section between two consecutive waypoints is
picked, two of its samples at least ``min_shortcut_s`` apart are joined by a new steering
segment, and a new gain vector is drawn uniformly in [0.5, 1.5] x the initial gains. The whole
candidate trajectory is re-simulated from the start with integrated sensitivity (the GRU is
trained for nominal gains only, so it cannot score other gains), under the candidate's own gains
(the authors' code scores candidates with the old gains, a defect we do not copy). A candidate is
kept when it is robust along its whole length (grown robot collision-free and inside the
workspace, inputs with their tubes inside the bounds) and lowers the cost of paper eq. 5,

    c = w1 E[L] + w2 V[L],   L = [lambda_0 .. lambda_n],

where lambda_k is the p-norm (p = 8) of the radii of interest (position, orientation and angular
velocity by default) at the k-th accuracy waypoint.

Candidates are padded to the length of the incoming trajectory (a time-optimal shortcut is never
longer than the section it replaces), so the jitted evaluation compiles once per optimisation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.evaluation.robustness import poses_from_states, robust_samples_ok
from sensiplan.sensitivity.rollout import (
    RolloutState,
    closed_loop_rollout,
    initial_rollout_state,
    pad_reference,
)
from sensiplan.sensitivity.tubes import tube_radii
from sensiplan.steering.state import FlatState
from sensiplan.trajectory import DesiredTrajectory

DEFAULT_ACCURACY_GROUPS = ("position", "orientation", "angular_velocity")


@dataclass(frozen=True)
class AOptimParameters:
    """Settings of A-Optim.

    iterations: shortcut attempts; min_shortcut_s [s]: least time between the two shortcut
    samples; gain_scale_range: gains drawn uniformly in [lo, hi] x initial gains (per gain);
    w_mean, w_variance: the weights w1, w2 of eq. 5; norm_order: p of the p-norm lambda_k;
    accuracy_groups: state groups (ClosedLoopSystem.state_groups) whose radii enter lambda_k;
    optimise_gains / optimise_trajectory: switch either search dimension off (paper Fig. 8);
    tube_method: "ellipsoid" (eq. 4) or "box"; max_step_s [s]: RK4 step.
    """

    iterations: int = 200
    min_shortcut_s: float = 0.3
    gain_scale_range: tuple[float, float] = (0.5, 1.5)
    w_mean: float = 0.5
    w_variance: float = 0.5
    norm_order: float = 8.0
    accuracy_groups: tuple[str, ...] = DEFAULT_ACCURACY_GROUPS
    optimise_gains: bool = True
    optimise_trajectory: bool = True
    tube_method: str = "ellipsoid"
    max_step_s: float = 0.01

    def __post_init__(self) -> None:
        lo, hi = self.gain_scale_range
        if not (0.0 < lo <= hi):
            raise ValueError(
                "AOptimParameters.gain_scale_range must satisfy 0 < lo <= hi, "
                f"got {self.gain_scale_range}"
            )
        if self.iterations < 0:
            raise ValueError(f"AOptimParameters.iterations must be >= 0, got {self.iterations}")
        if self.min_shortcut_s <= 0:
            raise ValueError(
                f"AOptimParameters.min_shortcut_s must be > 0, got {self.min_shortcut_s}"
            )
        if self.norm_order < 1:
            raise ValueError(f"AOptimParameters.norm_order must be >= 1, got {self.norm_order}")


@dataclass
class TrajectoryScore:
    """Evaluation of one trajectory under one gain vector.

    robust: IsRobust along the whole trajectory; cost: eq. 5 (inf when not robust);
    lambdas (K,): lambda_k at the accuracy waypoints; radii (K, n): the radii of interest there.
    """

    robust: bool
    cost: float
    lambdas: np.ndarray
    radii: np.ndarray


@dataclass
class AOptimResult:
    """Outcome: the optimised trajectory and gains, the waypoint sample indices in it, the
    initial and final scores, and the accepted-cost history [(iteration, cost)]."""

    trajectory: DesiredTrajectory
    gains: np.ndarray
    waypoint_indices: np.ndarray
    initial: TrajectoryScore
    final: TrajectoryScore
    history: list[tuple[int, float]] = field(default_factory=list)
    iterations: int = 0
    accepted: int = 0
    time_s: float = 0.0


def accuracy_cost(lambdas: np.ndarray, w_mean: float = 0.5, w_variance: float = 0.5) -> float:
    """Paper eq. 5: w1 E[L] + w2 V[L] over the waypoint accuracies L (population variance)."""
    lambdas = np.asarray(lambdas, dtype=float)
    if lambdas.size == 0:
        raise ValueError("accuracy_cost needs at least one accuracy waypoint")
    return float(w_mean * lambdas.mean() + w_variance * lambdas.var())


def splice_segment(
    traj: DesiredTrajectory, i: int, j: int, segment: DesiredTrajectory
) -> DesiredTrajectory:
    """Replace samples i..j of `traj` by `segment` (which runs from sample i's state to sample
    j's); later samples are shifted in time by the change of duration."""
    t = traj.t_s
    seg_t = segment.t_s - segment.t_s[0] + t[i]
    shift = seg_t[-1] - t[j]
    times = np.concatenate([t[:i], seg_t, t[j + 1 :] + shift])
    ref = np.concatenate(
        [
            traj.reference_samples()[:i],
            segment.reference_samples(),
            traj.reference_samples()[j + 1 :],
        ]
    )
    return DesiredTrajectory.from_reference_samples(times, ref)


def shifted_indices(indices: np.ndarray, j: int, removed: int) -> np.ndarray:
    """Sample indices after ``splice_segment(traj, i, j, segment)`` removed ``removed`` samples:
    sample j itself (the segment's end, often a waypoint) and every later one move back."""
    indices = np.asarray(indices)
    return np.where(indices >= j, indices - removed, indices)


class AOptim:
    """Robust random-shortcut accuracy optimisation (paper Sect. IV-C).

    system: the closed loop; checker: a `sensiplan.scenes.CollisionChecker`; steering: a
    `sensiplan.steering.SteeringMethod` (with snap-bounded steering, shortcuts join samples
    whose x, y, z jerk is 0, so the reference keeps a continuous jerk);
    delta_p (np,): parameter ranges (default system.delta_p); input_min/max (nu,).
    """

    def __init__(
        self,
        system: ClosedLoopSystem,
        checker,
        steering,
        parameters: AOptimParameters | None = None,
        delta_p: np.ndarray | None = None,
        input_min: np.ndarray | None = None,
        input_max: np.ndarray | None = None,
    ) -> None:
        self.system = system
        self._position = np.asarray(system.position_indices)
        self.checker = checker
        self.steering = steering
        self.parameters = parameters or AOptimParameters()
        self.delta_p = np.asarray(system.delta_p if delta_p is None else delta_p, dtype=float)
        self.input_min = np.asarray(system.input_min if input_min is None else input_min, float)
        self.input_max = np.asarray(system.input_max if input_max is None else input_max, float)
        missing = [g for g in self.parameters.accuracy_groups if g not in system.state_groups]
        if missing:
            raise ValueError(
                f"AOptim accuracy_groups {missing} are not state groups of system "
                f"{system.name!r} (it has {sorted(system.state_groups)})"
            )
        self._accuracy_indices = np.array(
            [i for g in self.parameters.accuracy_groups for i in system.state_groups[g]]
        )
        self._score_jit = jax.jit(self._score_arrays)

    # ---- scoring --------------------------------------------------------------------------
    def _score_arrays(self, q, u, Pi, Theta, mask, waypoint_indices):
        """Pure JAX: (robust, lambdas (K,), radii (K, n)) of one padded rollout."""
        method = self.parameters.tube_method
        r_q = tube_radii(Pi, self.delta_p, method=method)
        r_u = tube_radii(Theta, self.delta_p, method=method)
        positions, rotations = poses_from_states(self.system, q)
        robust = robust_samples_ok(
            self.checker.jax_collision_free,
            None,
            positions,
            rotations,
            r_q[:, self._position],
            u,
            r_u,
            jnp.asarray(self.input_min),
            jnp.asarray(self.input_max),
            mask,
        )
        radii = r_q[waypoint_indices][:, self._accuracy_indices]
        lambdas = jnp.linalg.norm(radii, ord=self.parameters.norm_order, axis=-1)
        return robust, lambdas, radii

    def score(
        self,
        traj: DesiredTrajectory,
        waypoint_indices: np.ndarray,
        gains: np.ndarray,
        padded_length: int | None = None,
        init: RolloutState | None = None,
    ) -> TrajectoryScore:
        """Simulate `traj` from its first sample with sensitivity under `gains` and score it."""
        ref = traj.reference_samples()
        length = traj.num_samples if padded_length is None else padded_length
        ref_p, dt_p = pad_reference(ref, traj.intervals_s(), length)
        if init is None:
            init = initial_rollout_state(self.system, ref[0])
        out = closed_loop_rollout(
            self.system,
            ref_p,
            dt_p,
            init,
            gains=np.asarray(gains, dtype=float),
            max_step_s=self.parameters.max_step_s,
        )
        mask = np.arange(length) < traj.num_samples
        robust, lambdas, radii = self._score_jit(
            out.q, out.u, out.Pi, out.Theta, mask, np.asarray(waypoint_indices)
        )
        lambdas = np.asarray(lambdas)
        robust = bool(robust)
        cost = (
            accuracy_cost(lambdas, self.parameters.w_mean, self.parameters.w_variance)
            if robust
            else float("inf")
        )
        return TrajectoryScore(robust, cost, lambdas, np.asarray(radii))

    # ---- search ---------------------------------------------------------------------------
    def optimise(
        self,
        traj: DesiredTrajectory,
        accuracy_indices: list[int] | np.ndarray,
        gains: np.ndarray | None = None,
        section_indices: list[int] | np.ndarray | None = None,
        seed: int = 0,
        progress=None,
    ) -> AOptimResult:
        """Optimise accuracy at the samples `accuracy_indices` of `traj` (the list_d states).

        section_indices: samples that shortcuts may not cross (default: the accuracy samples);
        the first and last samples always bound a section. gains (nk,): k_c^init (default the
        system's). progress: optional callable(iteration, best_cost).
        """
        params = self.parameters
        rng = np.random.default_rng(seed)
        gains0 = np.asarray(self.system.default_gains if gains is None else gains, dtype=float)
        accuracy_indices = np.asarray(sorted(int(i) for i in accuracy_indices))
        if accuracy_indices.size == 0:
            raise ValueError("A-Optim needs at least one accuracy waypoint index")
        if accuracy_indices.min() < 0 or accuracy_indices.max() >= traj.num_samples:
            raise ValueError(
                f"accuracy waypoint indices {accuracy_indices.tolist()} outside the trajectory's "
                f"{traj.num_samples} samples"
            )
        fixed = set(accuracy_indices.tolist())
        if section_indices is not None:
            fixed |= {int(i) for i in section_indices}
        fixed |= {0, traj.num_samples - 1}
        padded = traj.num_samples
        started = time.perf_counter()

        best_traj, best_gains, best_fixed = traj, gains0, np.array(sorted(fixed))
        best_acc = accuracy_indices
        initial = self.score(best_traj, best_acc, best_gains, padded)
        best = initial
        history = [(0, initial.cost)]
        accepted = 0
        for iteration in range(1, params.iterations + 1):
            candidate_gains = best_gains
            if params.optimise_gains:
                lo, hi = params.gain_scale_range
                candidate_gains = gains0 * rng.uniform(lo, hi, size=gains0.shape)
            candidate, cand_fixed, cand_acc = best_traj, best_fixed, best_acc
            if params.optimise_trajectory:
                shortcut = self._random_shortcut(best_traj, best_fixed, rng)
                if shortcut is not None:
                    i, j, segment = shortcut
                    candidate = splice_segment(best_traj, i, j, segment)
                    removed = (j - i + 1) - segment.num_samples
                    cand_fixed = shifted_indices(best_fixed, j, removed)
                    cand_acc = shifted_indices(best_acc, j, removed)
            if candidate.num_samples > padded:
                continue  # longer than the incoming trajectory: never cheaper in practice
            if candidate is best_traj and candidate_gains is best_gains:
                continue
            score = self.score(candidate, cand_acc, candidate_gains, padded)
            if score.robust and score.cost < best.cost:
                best_traj, best_gains, best_fixed, best_acc = (
                    candidate,
                    candidate_gains,
                    cand_fixed,
                    cand_acc,
                )
                best = score
                accepted += 1
                history.append((iteration, score.cost))
            if progress is not None:
                progress(iteration, best.cost)
        return AOptimResult(
            trajectory=best_traj,
            gains=best_gains,
            waypoint_indices=best_acc,
            initial=initial,
            final=best,
            history=history,
            iterations=params.iterations,
            accepted=accepted,
            time_s=time.perf_counter() - started,
        )

    def _random_shortcut(self, traj: DesiredTrajectory, fixed: np.ndarray, rng):
        """(i, j, segment) for a random shortcut inside one section, or None."""
        t = traj.t_s
        lengths = t[fixed[1:]] - t[fixed[:-1]]
        usable = np.flatnonzero(lengths >= self.parameters.min_shortcut_s)
        if usable.size == 0:
            return None
        k = int(rng.choice(usable))
        lo, hi = int(fixed[k]), int(fixed[k + 1])
        # A snap-bounded segment starts and ends with jerk 0: join samples where the jerk is
        # 0 (and the steering can start / end there), so that the reference stays continuous.
        startable = self.steering.cut_points(traj, as_goal=False)
        reachable = self.steering.cut_points(traj, as_goal=True)
        starts = lo + np.flatnonzero(startable[lo:hi])
        if starts.size == 0:
            return None
        i = int(rng.choice(starts))
        later = np.flatnonzero(
            (t[i + 1 : hi + 1] - t[i] >= self.parameters.min_shortcut_s) & reachable[i + 1 : hi + 1]
        )
        if later.size == 0:
            return None
        j = int(i + 1 + rng.choice(later))
        segment = self.steering.steer(
            FlatState.from_trajectory_sample(traj, i), FlatState.from_trajectory_sample(traj, j)
        )
        if segment is None:
            return None
        return i, j, segment
