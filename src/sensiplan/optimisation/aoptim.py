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

where lambda_k is, by ``AOptimParameters.accuracy_cost``: "lambda" (the paper's) the p-norm
(p = 8) of the radii of interest (position, orientation and angular velocity by default) at the
k-th accuracy waypoint; "position" that of the position radii alone; "tip" the radius of the
tube of a task point (the perch tip, ``task_point_m`` in the body frame) in the plane of the
task (the ring, normal ``task_normals[k]``): position radii plus attitude radii times the lever
(``catch.tip_sensitivity``), the largest semi-axis of its ellipse in that plane.

Candidates are scored in batches of ``batch_size``: each batch is drawn from the current best,
simulated in one vmapped rollout, and the cheapest robust candidate that lowers the cost is
kept. Candidates are padded to the length of the incoming trajectory (a time-optimal shortcut is
never longer than the section it replaces), so the jitted evaluation compiles once per
optimisation. Sections in ``frozen_ranges`` (the straight passes through rings) are never
shortcut.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.evaluation.robustness import continuous_robust_flags
from sensiplan.optimisation.catch import plane_basis, tip_sensitivity, tip_tube_radius
from sensiplan.sensitivity.rollout import (
    RolloutState,
    batched_closed_loop_rollout,
    closed_loop_rollout,
    initial_rollout_state,
    pad_reference,
    stack_rollout_states,
)
from sensiplan.sensitivity.tubes import tube_radii
from sensiplan.steering.state import FlatState
from sensiplan.trajectory import DesiredTrajectory

DEFAULT_ACCURACY_GROUPS = ("position", "orientation", "angular_velocity")
ACCURACY_COSTS = ("lambda", "tip", "position")


class AOptimNotRobust(ValueError):
    """Neither the incoming trajectory (under the initial gains) nor any candidate is robust."""


@dataclass(frozen=True)
class AOptimParameters:
    """Settings of A-Optim.

    iterations: shortcut attempts; min_shortcut_s [s]: least time between the two shortcut
    samples; gain_scale_range: gains drawn uniformly in [lo, hi] x initial gains (per gain);
    w_mean, w_variance: the weights w1, w2 of eq. 5; norm_order: p of the p-norm lambda_k;
    accuracy_groups: state groups (ClosedLoopSystem.state_groups) whose radii enter lambda_k;
    optimise_gains / optimise_trajectory: switch either search dimension off (paper Fig. 8);
    tube_method: "ellipsoid" (eq. 4) or "box"; max_step_s [s]: RK4 step;
    accuracy_cost: "lambda" (eq. 5 over the p-norms of accuracy_groups), "position" (the same
    over the position radii) or "tip" (the task point's tube radius in the task plane [m]);
    batch_size: candidates scored per vmapped rollout.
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
    accuracy_cost: str = "lambda"
    batch_size: int = 8

    def __post_init__(self) -> None:
        if self.accuracy_cost not in ACCURACY_COSTS:
            raise ValueError(
                f"AOptimParameters.accuracy_cost must be one of {ACCURACY_COSTS}, "
                f"got {self.accuracy_cost!r}"
            )
        if self.batch_size < 1:
            raise ValueError(f"AOptimParameters.batch_size must be >= 1, got {self.batch_size}")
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
    lambdas (K,): lambda_k at the accuracy waypoints; radii (K, n): the radii of interest there
    (for the tip cost: the tip tube's radii [m] along the two axes of ``plane_basis``).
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
    delta_p (np,): parameter ranges of the robust check (default system.delta_p);
    input_min/max (nu,); cost_delta_p (np,): the ranges the accuracy cost's tubes cover
    (default delta_p; e.g. only the mass for a mass-only uncertainty); task_point_m (3,) [m]
    and task_normals (K, 3): the body-frame task point and, per accuracy waypoint (in sample
    order), the normal of its task plane (both needed by the "tip" cost).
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
        *,
        cost_delta_p: np.ndarray | None = None,
        task_point_m: np.ndarray | None = None,
        task_normals: np.ndarray | None = None,
    ) -> None:
        self.system = system
        self._position = np.asarray(system.position_indices)
        self.checker = checker
        self.steering = steering
        self.parameters = parameters or AOptimParameters()
        self.delta_p = np.asarray(system.delta_p if delta_p is None else delta_p, dtype=float)
        self.input_min = np.asarray(system.input_min if input_min is None else input_min, float)
        self.input_max = np.asarray(system.input_max if input_max is None else input_max, float)
        self.cost_delta_p = np.asarray(
            self.delta_p if cost_delta_p is None else cost_delta_p, dtype=float
        )
        groups = self.parameters.accuracy_groups
        if self.parameters.accuracy_cost == "position":
            groups = ("position",)
        self._task_point = None if task_point_m is None else np.asarray(task_point_m, float)
        self._task_basis = None
        if self.parameters.accuracy_cost == "tip":
            if self._task_point is None or task_normals is None:
                raise ValueError("the tip accuracy cost needs task_point_m and task_normals")
            normals = np.asarray(task_normals, dtype=float).reshape(-1, 3)
            self._task_basis = np.stack([plane_basis(n) for n in normals])
        missing = [g for g in groups if g not in system.state_groups]
        if missing:
            raise ValueError(
                f"AOptim accuracy_groups {missing} are not state groups of system "
                f"{system.name!r} (it has {sorted(system.state_groups)})"
            )
        self._accuracy_indices = np.array([i for g in groups for i in system.state_groups[g]])
        self._score_jit = jax.jit(self._score_arrays)
        self._score_batch_jit = jax.jit(jax.vmap(self._score_arrays))

    # ---- scoring --------------------------------------------------------------------------
    def _score_arrays(self, out, mask, waypoint_indices):
        """Pure JAX: (robust, lambdas (K,), radii (K, n)) of one padded dense rollout. Robust:
        the planners' continuous-time check (every RK4 substep, pose and input tubes with the
        motion margins, ``continuous_robust_flags``) at every real sample (mask)."""
        method = self.parameters.tube_method
        world = self.checker.world
        pose_ok, inputs_ok, _, _ = continuous_robust_flags(
            self.system, out, jnp.asarray(self.delta_p), method,
            self.checker.jax_collision_free, world.robot_half_extents, world.robot_center,
            jnp.asarray(self.input_min), jnp.asarray(self.input_max),
        )  # fmt: skip
        robust = jnp.all(pose_ok & inputs_ok | ~mask)
        q, Pi = out.q, out.Pi
        if self._task_basis is not None:
            sens = tip_sensitivity(
                self.system, q[waypoint_indices], Pi[waypoint_indices], self._task_point
            )
            plane = jnp.einsum("kij,kjp->kip", jnp.asarray(self._task_basis), sens)
            dp = jnp.asarray(self.cost_delta_p)
            lambdas = tip_tube_radius(plane, dp, method)
            radii = tube_radii(plane, dp, method=method)
            return robust, lambdas, radii
        r_cost = tube_radii(Pi[waypoint_indices], self.cost_delta_p, method=method)
        radii = r_cost[:, self._accuracy_indices]
        lambdas = jnp.linalg.norm(radii, ord=self.parameters.norm_order, axis=-1)
        return robust, lambdas, radii

    def _as_score(self, robust, lambdas, radii) -> TrajectoryScore:
        lambdas = np.asarray(lambdas)
        robust = bool(robust)
        cost = (
            accuracy_cost(lambdas, self.parameters.w_mean, self.parameters.w_variance)
            if robust
            else float("inf")
        )
        return TrajectoryScore(robust, cost, lambdas, np.asarray(radii))

    def score_batch(
        self,
        trajs: list[DesiredTrajectory],
        waypoint_indices: list[np.ndarray],
        gains: list[np.ndarray],
        padded_length: int,
    ) -> list[TrajectoryScore]:
        """Score several candidates (trajectory, accuracy samples, gains) in one vmapped
        rollout; the batch is filled up to ``batch_size`` with copies of the last candidate so
        that every batch has one shape (one compilation)."""
        count = len(trajs)
        size = max(count, self.parameters.batch_size)
        fill = lambda items: list(items) + [items[-1]] * (size - count)
        trajs, waypoint_indices, gains = fill(trajs), fill(waypoint_indices), fill(gains)
        refs, dts, masks, inits = [], [], [], []
        for traj in trajs:
            ref = traj.reference_samples()
            ref_p, dt_p = pad_reference(ref, traj.intervals_s(), padded_length)
            refs.append(ref_p)
            dts.append(dt_p)
            masks.append(np.arange(padded_length) < traj.num_samples)
            inits.append(initial_rollout_state(self.system, ref[0]))
        out = batched_closed_loop_rollout(
            self.system,
            np.stack(refs),
            np.stack(dts),
            stack_rollout_states(inits),
            gains=np.stack([np.asarray(g, dtype=float) for g in gains]),
            max_step_s=self.parameters.max_step_s,
            dense=True,
        )
        robust, lambdas, radii = self._score_batch_jit(
            out, np.stack(masks), np.stack([np.asarray(w) for w in waypoint_indices])
        )
        robust, lambdas, radii = np.asarray(robust), np.asarray(lambdas), np.asarray(radii)
        return [self._as_score(robust[b], lambdas[b], radii[b]) for b in range(count)]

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
            dense=True,
        )
        mask = np.arange(length) < traj.num_samples
        robust, lambdas, radii = self._score_jit(out, mask, np.asarray(waypoint_indices))
        return self._as_score(robust, lambdas, radii)

    # ---- search ---------------------------------------------------------------------------
    def optimise(
        self,
        traj: DesiredTrajectory,
        accuracy_indices: list[int] | np.ndarray,
        gains: np.ndarray | None = None,
        section_indices: list[int] | np.ndarray | None = None,
        seed: int = 0,
        progress=None,
        frozen_ranges: list[tuple[int, int]] | None = None,
    ) -> AOptimResult:
        """Optimise accuracy at the samples `accuracy_indices` of `traj` (the list_d states).

        section_indices: samples that shortcuts may not cross (default: the accuracy samples);
        the first and last samples always bound a section. frozen_ranges: (i, j) sample pairs
        (e.g. straight passes) whose samples no shortcut touches. gains (nk,): k_c^init (default
        the system's). progress: optional callable(iteration, best_cost).
        Raises AOptimNotRobust when neither `traj` under `gains` nor any candidate is robust:
        the result is always robust.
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
        if self._task_basis is not None and len(self._task_basis) != accuracy_indices.size:
            raise ValueError(
                f"the tip cost has {len(self._task_basis)} task planes for "
                f"{accuracy_indices.size} accuracy waypoints"
            )
        fixed = set(accuracy_indices.tolist())
        if section_indices is not None:
            fixed |= {int(i) for i in section_indices}
        for i, j in frozen_ranges or []:
            fixed |= {int(i), int(j)}
        fixed |= {0, traj.num_samples - 1}
        fixed_arr = np.array(sorted(fixed))
        # Sections are numbered by their position in the fixed-sample list, which every
        # shortcut keeps (it shifts the later samples, never reorders them).
        frozen = np.zeros(max(len(fixed_arr) - 1, 0), dtype=bool)
        for i, j in frozen_ranges or []:
            frozen |= (fixed_arr[:-1] >= int(i)) & (fixed_arr[1:] <= int(j))
        padded = traj.num_samples
        started = time.perf_counter()

        best_traj, best_gains, best_fixed = traj, gains0, fixed_arr
        best_acc = accuracy_indices
        initial = self.score_batch([best_traj], [best_acc], [best_gains], padded)[0]
        best = initial
        history = [(0, initial.cost)]
        accepted = 0
        iteration = 0
        while iteration < params.iterations:
            batch = []
            for _ in range(min(params.batch_size, params.iterations - iteration)):
                iteration += 1
                candidate_gains = best_gains
                if params.optimise_gains:
                    lo, hi = params.gain_scale_range
                    candidate_gains = gains0 * rng.uniform(lo, hi, size=gains0.shape)
                candidate, cand_fixed, cand_acc = best_traj, best_fixed, best_acc
                if params.optimise_trajectory:
                    shortcut = self._random_shortcut(best_traj, best_fixed, rng, frozen)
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
                batch.append((iteration, candidate, candidate_gains, cand_fixed, cand_acc))
            if batch:
                scores = self.score_batch(
                    [b[1] for b in batch], [b[4] for b in batch], [b[2] for b in batch], padded
                )
                costs = [sc.cost if sc.robust else np.inf for sc in scores]
                k = int(np.argmin(costs))
                if scores[k].robust and scores[k].cost < best.cost:
                    it, best_traj, best_gains, best_fixed, best_acc = batch[k]
                    best = scores[k]
                    accepted += 1
                    history.append((it, best.cost))
            if progress is not None:
                progress(iteration, best.cost)
        if not best.robust:
            raise AOptimNotRobust(
                "A-Optim: the incoming trajectory is not robust under the initial gains and no "
                f"robust candidate was found in {params.iterations} iterations"
            )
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

    def _random_shortcut(
        self, traj: DesiredTrajectory, fixed: np.ndarray, rng, frozen: np.ndarray | None = None
    ):
        """(i, j, segment) for a random shortcut inside one section that is not frozen, or
        None."""
        t = traj.t_s
        lengths = t[fixed[1:]] - t[fixed[:-1]]
        ok = lengths >= self.parameters.min_shortcut_s
        if frozen is not None:
            ok &= ~frozen
        usable = np.flatnonzero(ok)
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
