"""The Monte Carlo verdict of a desired trajectory in a scene (paper Sect. VI-B), continuous.

N closed loops with parameters drawn in the delta_p box (or ellipsoid; seeded, the same draws
whatever the check step) are simulated in fixed-size chunks of runs
(`sensitivity.montecarlo.monte_carlo_rollouts` with dense output). The robot's real
(nominal, ungrown) box is checked at every RK4 substep (``check_step_s`` <= 0.0025 s by default)
grown by a margin that covers the motion between two substeps (`evaluation.continuous.
motion_margins`: half the chord to the neighbouring substep per world axis, half the rotation
angle through `rotation_growth`, plus the second-order remainder), so a run judged
collision-free stays clear along its whole motion, not only at the samples
(``check_method = "substeps+motion-margin"``). A run succeeds when it never touches an
obstacle, never leaves the workspace and stays finite. Reported: success rate, counts, first
collision time per run, each run's minimum clearance (coal signed distance, on a stride of the
substeps refined around each run's smallest values; measured at the checked substeps, so
between two of them the true clearance can be smaller by up to the motion margin, which the
collision check adds: a run can fail with a positive clearance), input saturation counts,
and, when the nominal tubes are given, ``tube_containment``: the share of Monte Carlo samples
whose real robot box lies inside the nominal box grown by the tubes (position and orientation).

Scene events change the true parameters during the run (unknown to the controller): an event at a
time t applies ``delta_param`` to every interval starting at or after the first sample with
t_s - t_s[0] >= t; a ``"ring:i"`` event applies it from the sample where the desired trajectory's
perch tip (position + R_d perch_tip, R_d the attitude implied by the desired acceleration and
yaw) is nearest ring i's centre. The rollout then receives a per-interval schedule (N, T-1, np).

Memory is bounded by one chunk of runs (``RUN_CHUNK`` runs x the substeps of the trajectory)
and one chunk of collision queries (``CHECK_CHUNK`` poses), whatever the number of runs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.evaluation.continuous import motion_margins, rotation_growth
from sensiplan.scenes.collision import (
    CollisionChecker,
    chunked_check,
    world_inside_workspace,
    world_obstacle_free,
)
from sensiplan.scenes.scene import Scene
from sensiplan.sensitivity.montecarlo import sample_parameters
from sensiplan.sensitivity.rollout import (
    initial_rollout_state,
    parameter_batch_rollout,
    substeps_per_interval,
)
from sensiplan.sensitivity.tubes import Tubes
from sensiplan.trajectory import DesiredTrajectory

#: Default RK4 substep of the verdict's rollouts [s]: every substep is checked.
DEFAULT_CHECK_STEP_S = 0.0025
#: Runs simulated per rollout call (the last chunk is padded): bounds the states held at once.
RUN_CHUNK = 8
#: Poses per collision query call (the last chunk is padded): bounds the check's work arrays.
CHECK_CHUNK = 4096
#: Clearance (coal, one query per pose and obstacle): poses per run on the stride, then every
#: substep within one stride of the run's three smallest strided values.
CLEARANCE_POSES_PER_RUN = 400
#: How far [m] a run's box corner may lie outside the tube and still count as inside
#: (tube_containment): rounding only. The tube is centred on the nominal loop flown like the
#: runs (``monte_carlo_verdict``), not on the tubes' own nominal poses: the planners integrate
#: those with 0.025 s RK4 steps, the runs with 2.5 ms ones, and the difference (about 1e-5 m
#: at the corners on a 5.15 s plan, more on longer ones) had counted the runs of a robot with
#: no uncertainty as outside (0.98 contained on a review's 8.1 s plan).
CONTAINMENT_SLACK_M = 1e-9
CHECK_METHOD = "substeps+motion-margin"


@dataclass(frozen=True)
class Verdict:
    """Monte Carlo outcome; ``to_dict()`` gives the JSON-ready form.

    success_rate in [0, 1]; runs, successes; collisions = runs touching an obstacle (a diverged
    run counts too); workspace_exits = runs leaving the workspace; diverged = runs with
    non-finite states; first_collision_time_s per run (None = never; obstacle or workspace, from
    the trajectory start, at the substep); min_clearance_m over all runs and run_min_clearance_m
    per run [m] (coal signed distance of the real box, negative when penetrating; see
    CLEARANCE_POSES_PER_RUN); check_method and check_step_s [s] (the largest substep);
    max_motion_margin_m: the largest translation margin added between substeps;
    saturated_samples = samples (over all runs) with some u < u_min or u > u_max at a substep of
    the interval ending there or on the side before the sample (the interpolant's snap jumps
    there), saturated_runs
    = runs with any; event_samples = the sample index each scene event starts at;
    tube_containment: share of (run, sample) pairs whose real box lies in the nominal box grown
    by the tubes (None without tubes), tube_bound the tubes' radius method.
    """

    success_rate: float
    runs: int
    successes: int
    collisions: int
    workspace_exits: int
    diverged: int
    first_collision_time_s: tuple[float | None, ...]
    min_clearance_m: float
    run_min_clearance_m: tuple[float, ...]
    check_method: str
    check_step_s: float
    max_motion_margin_m: float
    saturated_runs: int
    saturated_samples: int
    seed: int
    sampling: str
    delta_p: tuple[float, ...]
    event_samples: tuple[int, ...]
    scene: str
    tube_containment: float | None = None
    tube_bound: str | None = None
    #: (runs, T, 3) [m] body-origin positions of every run at the trajectory's samples (NaN where
    #: a run diverged), kept with ``keep_positions=True`` (for figures); not in ``to_dict``.
    sample_positions: np.ndarray | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        out = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name != "sample_positions"
        }
        for key in ("first_collision_time_s", "run_min_clearance_m", "delta_p", "event_samples"):
            out[key] = list(getattr(self, key))
        return out


def event_start_samples(
    system: ClosedLoopSystem, scene: Scene, traj: DesiredTrajectory
) -> list[int]:
    """Sample index from which each scene event's parameter change applies (a ring event: the
    sample where the desired pose's perch tip is nearest the ring)."""
    starts = []
    elapsed = traj.t_s - traj.t_s[0]
    for event in scene.events:
        ring = event.ring_index
        if ring is None:
            after = np.flatnonzero(elapsed >= float(event.when) - 1e-12)
            starts.append(int(after[0]) if len(after) else traj.num_samples)
        else:
            positions, rotations = system.reference_poses(jnp.asarray(traj.reference_samples()))
            tips = np.asarray(positions) + np.asarray(rotations) @ scene.robot.perch_tip
            distance = np.linalg.norm(tips - scene.rings[ring].center, axis=-1)
            starts.append(int(np.argmin(distance)))
    return starts


def parameter_schedule(
    params: np.ndarray, deltas: list[np.ndarray], starts: list[int], num_samples: int
) -> np.ndarray:
    """(N, T-1, np) per-interval parameters: params (N, np) plus each delta from its start on."""
    schedule = np.repeat(np.asarray(params, float)[:, None], num_samples - 1, axis=1)
    for delta, start in zip(deltas, starts, strict=True):
        schedule[:, start:] += np.asarray(delta, float)
    return schedule


def _padded_chunks(n: int, chunk: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(padded, real) index arrays covering range(n): padded has the fixed length ``chunk``
    (the last chunk repeats its first index), real the indices it really covers."""
    out = []
    for start in range(0, n, chunk):
        real = np.arange(start, min(n, start + chunk))
        out.append((np.concatenate([real, np.full(chunk - len(real), start)]), real))
    return out


@partial(jax.jit, static_argnames=("system",))
def _margined_poses(system: ClosedLoopSystem, q_dense, half_extents, center):
    """Poses, finite flags, world translation margins and body rotation growth of dense runs
    (n, K, nq) (non-finite states replaced by zeros for the geometry)."""
    finite = jnp.all(jnp.isfinite(q_dense), axis=-1)
    safe = jnp.where(finite[..., None], q_dense, 0.0)
    positions, rotations = system.poses(safe)
    translation, angle = motion_margins(positions, rotations)
    growth = rotation_growth(jnp.repeat(angle[..., None], 3, -1), half_extents, center)
    return positions, rotations, finite, translation, growth


def _checker(scene: Scene) -> CollisionChecker:
    """The scene's jax checker, kept per scene so that repeated verdicts reuse its compiled
    chunked checks (`chunked_check` caches per function object)."""
    kept = _CHECKERS.get(id(scene))
    if kept is None or kept[0] is not scene:
        kept = (scene, CollisionChecker(scene, "jax"))
        _CHECKERS[id(scene)] = kept
    return kept[1]


_CHECKERS: dict[int, tuple[Scene, CollisionChecker]] = {}


def dense_times(traj: DesiredTrajectory, n_sub: int) -> np.ndarray:
    """Times [s] from the trajectory start of the dense rollout rows ((T-1) n_sub + 1,)."""
    elapsed = traj.t_s - traj.t_s[0]
    steps = traj.intervals_s() / n_sub
    inner = elapsed[:-1, None] + steps[:, None] * np.arange(n_sub)[None, :]
    return np.concatenate([inner.reshape(-1), elapsed[-1:]])


def _run_clearances(
    checker: CollisionChecker, positions: np.ndarray, rotations: np.ndarray, finite: np.ndarray
) -> np.ndarray:
    """Minimum signed distance (n,) of each run's real box over its dense poses (n, K): coal on a
    stride of at most CLEARANCE_POSES_PER_RUN poses, then every pose within one stride of the
    three smallest strided values."""
    n, k = finite.shape
    stride = max(1, math.ceil(k / CLEARANCE_POSES_PER_RUN))
    out = np.full(n, np.nan)
    for run in range(n):
        idx = np.flatnonzero(finite[run])
        if not len(idx):
            continue
        coarse = idx[::stride]
        values = checker.clearance(positions[run, coarse], rotations[run, coarse])
        best = float(values.min())
        if stride > 1:
            near = set()
            for j in np.argsort(values)[:3]:
                centre = coarse[j]
                near.update(range(max(0, centre - stride), min(k, centre + stride + 1)))
            fine = np.array(sorted(i for i in near if finite[run, i]), dtype=int)
            if len(fine):
                best = min(
                    best, float(checker.clearance(positions[run, fine], rotations[run, fine]).min())
                )
        out[run] = best
    return out


def tube_containment(
    scene: Scene,
    tubes: Tubes,
    run_positions: np.ndarray,
    run_rotations: np.ndarray,
    finite: np.ndarray,
) -> float:
    """Share of (run, sample) pairs (finite ones) whose real robot box, posed at run_positions
    (n, T, 3) / run_rotations (n, T, 3, 3), lies inside the nominal box of ``tubes`` grown by its
    position and orientation radii (all 8 corners, CONTAINMENT_SLACK_M slack)."""
    if tubes.r_pos is None or tubes.r_rot is None or tubes.positions is None:
        raise ValueError("tube_containment needs tubes with r_pos, r_rot and nominal poses")
    robot = scene.robot
    e = np.asarray(robot.half_extents, float)
    c = np.asarray(robot.center, float)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners_body = c + signs * e  # (8, 3) relative to the body origin
    real = run_positions[:, :, None, :] + np.einsum("ntij,kj->ntki", run_rotations, corners_body)
    p_nom, r_nom = tubes.positions, tubes.rotations
    half = (
        e
        + np.einsum("tji,tj->ti", np.abs(r_nom), tubes.r_pos)
        + rotation_growth(np.asarray(tubes.r_rot, float), e, c)
    )
    centre = p_nom + r_nom @ c
    local = np.einsum("tji,ntkj->ntki", r_nom, real - centre[None, :, None, :])
    inside = np.all(np.abs(local) <= half[None, :, None, :] + CONTAINMENT_SLACK_M, axis=(-1, -2))
    return float(inside[finite].mean()) if finite.any() else float("nan")


def monte_carlo_verdict(
    system: ClosedLoopSystem,
    scene: Scene,
    traj: DesiredTrajectory,
    runs: int = 30,
    seed: int = 0,
    sampling: str = "box",
    gains: np.ndarray | None = None,
    delta_p: np.ndarray | None = None,
    *,
    check_step_s: float = DEFAULT_CHECK_STEP_S,
    tubes: Tubes | None = None,
    run_chunk: int = RUN_CHUNK,
    keep_positions: bool = False,
) -> Verdict:
    """Simulate ``runs`` closed loops of ``traj`` with seeded random parameters and judge them
    in continuous time (module docstring).

    delta_p (np,) overrides the half-ranges (default: the scene's override, else system.delta_p);
    gains (nk,) the controller gains (default: the scene's override, else system.default_gains);
    input limits: the scene's overrides, else the system's. ``sampling`` is passed to
    `sample_parameters` ("box": uniform in the delta_p box). check_step_s [s]: the largest RK4
    substep (every substep is checked). tubes: the nominal tubes of ``traj`` (with pose radii,
    `sensitivity.compute_tubes`) for ``tube_containment``. keep_positions: also return every
    run's positions at the samples (``Verdict.sample_positions``), the runs the verdict judged.
    """
    if runs < 1:
        raise ValueError(f"monte_carlo_verdict: runs must be at least 1, got {runs}")
    if not (check_step_s > 0 and math.isfinite(check_step_s)):
        raise ValueError(f"monte_carlo_verdict: check_step_s must be > 0, got {check_step_s!r}")
    if delta_p is None:
        delta_p = scene.delta_p if scene.delta_p is not None else system.delta_p
    delta_p = np.asarray(delta_p, dtype=float)
    if delta_p.shape != (system.param_dim,) or np.any(delta_p < 0):
        raise ValueError(
            f"monte_carlo_verdict: delta_p must be {system.param_dim} non-negative "
            f"numbers, got {delta_p.tolist()}"
        )
    if gains is None and scene.gains is not None:
        gains = scene.gains
    if tubes is not None and len(tubes.t_s) != traj.num_samples:
        raise ValueError(
            f"monte_carlo_verdict: tubes have {len(tubes.t_s)} samples, the trajectory "
            f"{traj.num_samples}"
        )
    u_min = scene.input_min if scene.input_min is not None else system.input_min
    u_max = scene.input_max if scene.input_max is not None else system.input_max

    params = np.asarray(sample_parameters(system, runs, seed, sampling, delta_p=delta_p), float)
    starts = event_start_samples(system, scene, traj)
    t_len = traj.num_samples
    if scene.events:
        schedule = parameter_schedule(params, [e.delta_param for e in scene.events], starts, t_len)
    else:
        schedule = np.repeat(params[:, None], t_len - 1, axis=1)
    ref = traj.reference_samples()
    init = initial_rollout_state(system, ref[0])
    # enough substeps that none is longer than check_step_s, however long the sample interval
    n_sub = substeps_per_interval(check_step_s, float(np.max(traj.intervals_s(), initial=0.0)))
    times = dense_times(traj, n_sub)
    half = jnp.asarray(scene.robot.half_extents, dtype=jnp.float64)
    centre = jnp.asarray(scene.robot.center, dtype=jnp.float64)
    checker = _checker(scene)
    clearance_checker = CollisionChecker(scene, "coal")

    ok_runs = np.zeros(runs, bool)
    hit_runs = np.zeros(runs, bool)
    exit_runs = np.zeros(runs, bool)
    diverged_runs = np.zeros(runs, bool)
    first: list[float | None] = [None] * runs
    run_clearance = np.full(runs, np.nan)
    saturated = np.zeros((runs, t_len), bool)
    margin_max = 0.0
    contained = 0
    contained_of = 0
    kept = np.full((runs, t_len, 3), np.nan) if keep_positions else None
    if tubes is not None:
        # the tubes' box is centred on the nominal loop flown like the runs (one chunk of the
        # same program: nothing compiles for it)
        nominal = np.broadcast_to(np.asarray(system.nominal_params, float),
                                  (min(run_chunk, runs),) + schedule.shape[1:])  # fmt: skip
        out = parameter_batch_rollout(
            system, ref, traj.intervals_s(), init, np.array(nominal), gains=gains,
            substeps=n_sub, dense=True,
        )  # fmt: skip
        positions, rotations, finite = (np.asarray(a)[0, ::n_sub] for a in
                                        _margined_poses(system, out.q_dense, half, centre)[:3])
        # where the nominal run diverged (it then has no pose), the tubes' own nominal poses
        positions = np.where(finite[:, None], positions, tubes.positions)
        rotations = np.where(finite[:, None, None], rotations, tubes.rotations)
        tubes = dataclasses.replace(tubes, positions=positions, rotations=rotations)
    for idx, rows in _padded_chunks(runs, min(run_chunk, runs)):
        count = len(rows)
        out = parameter_batch_rollout(
            system, ref, traj.intervals_s(), init, schedule[idx], gains=gains,
            substeps=n_sub, dense=True,
        )  # fmt: skip
        positions, rotations, finite, translation, growth = (
            np.asarray(a)[:count] for a in _margined_poses(system, out.q_dense, half, centre)
        )
        n, k = finite.shape
        margin_max = max(margin_max, float(np.max(translation[finite], initial=0.0)))
        # time-major (the runs' poses at one step, then the next): a chunk of poses then covers
        # a short stretch of the flight, and the broad phase gives it only the obstacles there
        poses = tuple(np.swapaxes(a, 0, 1).reshape((n * k,) + a.shape[2:])
                      for a in (positions, rotations, translation, growth))  # fmt: skip
        world = checker.world  # an argument: every scene of the same sizes shares the program
        free = chunked_check(world_obstacle_free, *poses, chunk=CHECK_CHUNK, world=world)
        inside = chunked_check(world_inside_workspace, *poses, chunk=CHECK_CHUNK, world=world,
                               broad_phase=False)  # fmt: skip
        free, inside = free.reshape(k, n).T & finite, inside.reshape(k, n).T & finite
        good = free & inside
        ok_runs[rows] = good.all(axis=1)
        hit_runs[rows] = (~free).any(axis=1)
        exit_runs[rows] = (~inside).any(axis=1)
        diverged_runs[rows] = (~finite).any(axis=1)
        for row, run in enumerate(rows):
            if not ok_runs[run]:
                first[run] = float(times[int(np.argmin(good[row]))])
        run_clearance[rows] = _run_clearances(clearance_checker, positions, rotations, finite)
        if kept is not None:
            at = positions[:, ::n_sub]
            kept[rows] = np.where(finite[:, ::n_sub, None], at, np.nan)
        # at every substep (the check step) and on the side before each sample (the input
        # jumps there with the interpolant's snap); sample k counts the substeps after k - 1
        u_dense = np.asarray(out.u_dense)[:count]
        u_before = np.asarray(out.u_before)[:count]
        out_dense = np.any((u_dense < u_min) | (u_dense > u_max), axis=-1)
        per_sample = np.concatenate(
            [out_dense[:, :1], out_dense[:, 1:].reshape(count, t_len - 1, n_sub).any(-1)], axis=1
        ) if t_len > 1 else out_dense[:, :1]
        saturated[rows] = per_sample | np.any((u_before < u_min) | (u_before > u_max), axis=-1)
        if tubes is not None:
            at_samples = slice(0, None, n_sub)
            sample_finite = finite[:, at_samples]
            share = tube_containment(
                scene, tubes, positions[:, at_samples], rotations[:, at_samples], sample_finite
            )
            if sample_finite.any():
                contained += share * int(sample_finite.sum())
                contained_of += int(sample_finite.sum())

    finite_clearance = run_clearance[np.isfinite(run_clearance)]
    step = float(np.max(traj.intervals_s(), initial=0.0)) / n_sub
    return Verdict(
        success_rate=float(ok_runs.mean()),
        runs=int(runs),
        successes=int(ok_runs.sum()),
        collisions=int(hit_runs.sum()),
        workspace_exits=int(exit_runs.sum()),
        diverged=int(diverged_runs.sum()),
        first_collision_time_s=tuple(first),
        min_clearance_m=float(finite_clearance.min()) if len(finite_clearance) else float("nan"),
        run_min_clearance_m=tuple(float(x) for x in run_clearance),
        check_method=CHECK_METHOD,
        check_step_s=round(step, 12),
        max_motion_margin_m=margin_max,
        saturated_runs=int(saturated.any(axis=1).sum()),
        saturated_samples=int(saturated.sum()),
        seed=int(seed),
        sampling=str(sampling),
        delta_p=tuple(float(x) for x in delta_p),
        event_samples=tuple(starts),
        scene=scene.name,
        tube_containment=(contained / contained_of) if tubes is not None and contained_of else None,
        tube_bound=None if tubes is None else tubes.method,
        sample_positions=kept,
    )
