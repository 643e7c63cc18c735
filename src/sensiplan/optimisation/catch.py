"""Ring catching (paper Sect. VI-C, Fig. 9): straight passes, the perch-tip tube and catch rates.

- ``tip_sensitivity`` / ``tip_tube_radius``: the task point's sensitivity (the position rows of
  Pi plus the attitude rows times the lever, via the Jacobian of the system's ``pose``) and the
  radius of its tube in the plane of a ring.
- ``catch_monte_carlo``: Monte Carlo runs of a trajectory with parameters drawn from a
  distribution (``box``, ``gaussian``, ``mass-only``), the perch tip's crossings of each ring
  plane found by linear interpolation between 0.01 s samples, and the scene's ring events fired
  only in the runs that caught that ring (a catch: a crossing in the ring's direction within the
  inner radius). ``catch_curve_count`` is one radius of its catch-versus-radius curve on its
  own (a task of `optimise --executor dask`). ``wilson_interval`` gives the 95 % intervals of
  the rates.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.sensitivity.montecarlo import monte_carlo_rollouts
from sensiplan.trajectory import (
    SAMPLE_TIME_S,
    DesiredTrajectory,
    hermite5,
    hermite7,
)

DISTRIBUTIONS = ("box", "gaussian", "mass-only")
#: Sample time of the Monte Carlo runs of ``catch_monte_carlo`` [s] (one RK4 step per sample).
CATCH_SAMPLE_S = 0.01
#: Crossings of a ring plane count within this time of the nominal crossing [s].
CATCH_WINDOW_S = 1.0
WILSON_Z95 = 1.959963984540054


def resample(traj: DesiredTrajectory, factor: int) -> DesiredTrajectory:
    """The same reference on a grid ``factor`` times finer: every interval split into equal parts
    with the rollout's own interpolant (degree-7 Hermite in x, y, z, quintic in yaw), so a
    rollout of the result flies the same reference (a polynomial is fixed by its end data)."""
    if factor < 1 or int(factor) != factor:
        raise ValueError(f"resample: factor must be a positive integer, got {factor!r}")
    factor = int(factor)
    if factor == 1:
        return traj
    h = traj.intervals_s()[:, None, None]
    frac = (np.arange(factor) / factor)[None, :, None]
    s = h * frac  # (T-1, factor, 1)
    a = lambda x: x[:-1, None, :]
    b = lambda x: x[1:, None, :]
    pos, vel, acc, jerk, snap = hermite7(
        a(traj.position), a(traj.velocity), a(traj.acceleration), a(traj.jerk),
        b(traj.position), b(traj.velocity), b(traj.acceleration), b(traj.jerk),
        np.maximum(h, 1e-12), s,
    )  # fmt: skip
    y = lambda x: x[:, None]
    yaw, yaw_rate, yaw_acc, _ = hermite5(
        y(traj.yaw[:-1]), y(traj.yaw_rate[:-1]), y(traj.yaw_acceleration[:-1]),
        y(traj.yaw[1:]), y(traj.yaw_rate[1:]), y(traj.yaw_acceleration[1:]),
        np.maximum(h[:, :, 0], 1e-12), s[:, :, 0],
    )  # fmt: skip
    flat = lambda x, last: np.concatenate([x.reshape(-1, *x.shape[2:]), last[None]])
    t = (traj.t_s[:-1, None] + s[:, :, 0]).reshape(-1)
    return DesiredTrajectory(
        t_s=np.concatenate([t, traj.t_s[-1:]]),
        position=flat(pos, traj.position[-1]),
        velocity=flat(vel, traj.velocity[-1]),
        acceleration=flat(acc, traj.acceleration[-1]),
        jerk=flat(jerk, traj.jerk[-1]),
        yaw=flat(yaw, traj.yaw[-1]),
        yaw_rate=flat(yaw_rate, traj.yaw_rate[-1]),
        yaw_acceleration=flat(yaw_acc, traj.yaw_acceleration[-1]),
        snap=flat(snap, traj.snap[-1]),
    )


# ----------------------------------------------------------------------------- the tip tube
def plane_basis(axis: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal rows spanning the plane normal to ``axis`` (3,)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    first = np.cross(axis, helper)
    first /= np.linalg.norm(first)
    return np.stack([first, np.cross(axis, first)])


def tip_positions(system: ClosedLoopSystem, q: jax.Array, lever_m: jax.Array) -> jax.Array:
    """World position (..., 3) [m] of the body-frame point ``lever_m`` (3,) for states (..., nq)."""
    positions, rotations = system.poses(jnp.asarray(q))
    return positions + rotations @ jnp.asarray(lever_m)


def tip_sensitivity(
    system: ClosedLoopSystem, q: jax.Array, Pi: jax.Array, lever_m: jax.Array
) -> jax.Array:
    """d(tip)/dp (T, 3, np) [m per parameter unit] of the body point ``lever_m`` from states
    q (T, nq) and their sensitivity Pi (T, nq, np): the Jacobian of pose's p + R(q) lever times
    Pi, i.e. the position rows of Pi plus the rotation-vector sensitivity (small angle,
    dtheta = 2 E(q)^T dq, from the quaternion rows) crossed with R lever. Pure JAX."""
    lever = jnp.asarray(lever_m)

    def tip(state):
        position, rotation = system.pose(state)
        return position + rotation @ lever

    jac = jax.vmap(jax.jacfwd(tip))(jnp.asarray(q))  # (T, 3, nq)
    return jnp.einsum("tin,tnp->tip", jac, jnp.asarray(Pi))


def tip_tube_radius(plane_sensitivity: jax.Array, delta_p: jax.Array, method: str = "ellipsoid"):
    """Radius [m] of the tip tube in a ring plane from its sensitivity (..., 2, np) in an
    orthonormal basis of the plane: "ellipsoid" the largest semi-axis of {S dp : sum_j
    (dp_j / delta_p_j)^2 <= 1} (sqrt of the top eigenvalue of S W S^T, W = diag(delta_p^2));
    "box": the norm of the two box radii sum_j |S_ij| delta_p_j. Pure JAX."""
    s = jnp.asarray(plane_sensitivity) * jnp.asarray(delta_p)
    if method == "box":
        return jnp.linalg.norm(jnp.sum(jnp.abs(s), axis=-1), axis=-1)
    m = jnp.einsum("...ip,...jp->...ij", s, s)
    a, b, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 1]
    top = 0.5 * (a + d + jnp.sqrt((a - d) ** 2 + 4.0 * b * b))
    return jnp.sqrt(jnp.maximum(top, 0.0))


# ----------------------------------------------------------------------------- parameter draws
def sample_distribution(
    system: ClosedLoopSystem,
    n: int,
    seed: int,
    distribution: str,
    delta_p: np.ndarray,
    p_c: np.ndarray | None = None,
) -> np.ndarray:
    """n true-parameter vectors (n, np) around p_c, seeded: "box" p_c + dp, dp_j uniform in
    +-delta_p_j; "gaussian" dp_j ~ N(0, (delta_p_j / 3)^2) clipped to the box; "mass-only" only
    the mass (parameter 0) uniform in +-delta_p_0, the others at p_c."""
    if distribution not in DISTRIBUTIONS:
        raise ValueError(
            f"distribution must be one of {', '.join(DISTRIBUTIONS)}, got {distribution!r}"
        )
    delta_p = np.asarray(delta_p, dtype=float)
    center = np.asarray(system.nominal_params if p_c is None else p_c, dtype=float)
    rng = np.random.default_rng(seed)
    if distribution == "box":
        unit = rng.uniform(-1.0, 1.0, size=(n, delta_p.size))
    elif distribution == "gaussian":
        unit = np.clip(rng.standard_normal((n, delta_p.size)) / 3.0, -1.0, 1.0)
    else:
        unit = np.zeros((n, delta_p.size))
        unit[:, 0] = rng.uniform(-1.0, 1.0, size=n)
    return center[None] + unit * delta_p[None]


def distribution_delta_p(distribution: str, delta_p: np.ndarray) -> np.ndarray:
    """The parameter ranges a tube should cover for a distribution: delta_p for "box" and
    "gaussian" (whose support is the box), only the mass range for "mass-only"."""
    delta_p = np.asarray(delta_p, dtype=float)
    if distribution == "mass-only":
        out = np.zeros_like(delta_p)
        out[0] = delta_p[0]
        return out
    return delta_p


def wilson_interval(successes: int, runs: int, z: float = WILSON_Z95) -> tuple[float, float]:
    """Wilson score interval (lo, hi) of a binomial rate (95 % for the default z)."""
    if runs <= 0:
        return (0.0, 1.0)
    p = successes / runs
    denom = 1.0 + z * z / runs
    centre = (p + z * z / (2 * runs)) / denom
    half = z * math.sqrt(p * (1 - p) / runs + z * z / (4 * runs * runs)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == runs else min(1.0, centre + half)
    return (lo, hi)


# ----------------------------------------------------------------------------- crossings
def forward_crossings(
    t_s: np.ndarray,
    tips: np.ndarray,
    center: np.ndarray,
    axis: np.ndarray,
    t_nominal_s: float,
    window_s: float = CATCH_WINDOW_S,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crossings of the plane through ``center`` normal to ``axis`` by tip paths (N, T, 3)
    sampled at t_s (T,), in the direction of ``axis`` only (from behind the plane to in front),
    within ``window_s`` of ``t_nominal_s``. Per run the crossing nearest in time to the nominal
    one: (radial miss [m] (N,), time [s] (N,), in-plane offset from the centre [m] (N, 3));
    inf / nan where there is none. Each crossing is interpolated linearly between the two
    samples beside the plane."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    rel = np.asarray(tips, dtype=float) - np.asarray(center, dtype=float)
    axial = rel @ axis  # (N, T)
    before, after = axial[:, :-1], axial[:, 1:]
    forward = (before < 0) & (after >= 0)
    w = np.where(forward, before / np.where(forward, before - after, 1.0), 0.0)  # in [0, 1]
    t_cross = t_s[None, :-1] + w * np.diff(t_s)[None]
    forward &= np.abs(t_cross - t_nominal_s) <= window_s
    point = rel[:, :-1] + w[..., None] * (rel[:, 1:] - rel[:, :-1])
    radial = point - (point @ axis)[..., None] * axis
    miss = np.linalg.norm(radial, axis=-1)
    gap = np.where(forward, np.abs(t_cross - t_nominal_s), np.inf)
    best = np.argmin(gap, axis=1)
    rows = np.arange(rel.shape[0])
    found = np.isfinite(gap[rows, best])
    return (
        np.where(found, miss[rows, best], np.inf),
        np.where(found, t_cross[rows, best], np.nan),
        np.where(found[:, None], radial[rows, best], np.nan),
    )


# ----------------------------------------------------------------------------- Monte Carlo
@dataclass
class CatchReport:
    """Ring crossings of N Monte Carlo runs of one trajectory under one gain vector.

    miss_m (R, N): radial distance [m] of the tip from ring r's centre where it crosses the ring
    plane forwards (inf: no such crossing); cross_time_s (R, N); inner_radius_m (R,); the miss is
    computed with the ring events fired as a catch at the scene's radii decides.
    radius_curve: [(radius [m], both-caught count)] when asked for (each radius is its own
    simulation: the events depend on the catches)."""

    miss_m: np.ndarray
    cross_time_s: np.ndarray
    inner_radius_m: np.ndarray
    radius_curve: list[tuple[float, int]]
    nominal_miss_m: np.ndarray

    @property
    def runs(self) -> int:
        return int(self.miss_m.shape[1])

    @property
    def caught(self) -> np.ndarray:
        """(R, N) bool: a forward crossing within the inner radius."""
        return self.miss_m <= self.inner_radius_m[:, None]

    def to_dict(self) -> dict[str, Any]:
        caught = self.caught
        both = int(caught.all(axis=0).sum())
        out: dict[str, Any] = {f"ring_{r}": float(caught[r].mean()) for r in range(caught.shape[0])}
        n = self.runs
        out["both"] = both / n
        out["both_ci95"] = list(wilson_interval(both, n))
        for r in range(caught.shape[0]):
            out[f"ring_{r}_ci95"] = list(wilson_interval(int(caught[r].sum()), n))
        finite = np.where(np.isfinite(self.miss_m), self.miss_m, np.nan)
        with np.errstate(all="ignore"):
            out["miss_m"] = {
                "median": _nan_list(np.nanmedian(finite, axis=1)),
                "p90": _nan_list(np.nanpercentile(finite, 90, axis=1)),
                "no_forward_crossing": (~np.isfinite(self.miss_m)).sum(axis=1).tolist(),
            }
        out["nominal_miss_m"] = _nan_list(self.nominal_miss_m)
        out["runs"] = n
        return out


def _nan_list(values: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in np.asarray(values, dtype=float)]


@partial(jax.jit, static_argnames=("system",))
def _tips_jit(system: ClosedLoopSystem, q: jax.Array, lever: jax.Array) -> jax.Array:
    return tip_positions(system, q, lever)


def nominal_ring_times(
    system: ClosedLoopSystem, scene: Any, traj: DesiredTrajectory
) -> tuple[np.ndarray, np.ndarray]:
    """Per ring: the time [s] where the desired pose's perch tip crosses the ring plane forwards
    nearest to the ring, and the radial miss [m] there (inf when it never crosses forwards)."""
    lever = np.asarray(scene.robot.perch_tip, dtype=float)
    positions, rotations = system.reference_poses(jnp.asarray(traj.reference_samples()))
    tips = np.asarray(positions) + np.asarray(rotations) @ lever
    times, misses = [], []
    span = float(traj.t_s[-1] - traj.t_s[0]) + 1.0
    for ring in scene.rings:
        nearest = int(np.argmin(np.linalg.norm(tips - ring.center, axis=-1)))
        miss, t, _ = forward_crossings(
            traj.t_s, tips[None], ring.center, ring.axis, float(traj.t_s[nearest]), span
        )
        times.append(float(t[0]) if np.isfinite(miss[0]) else float(traj.t_s[nearest]))
        misses.append(float(miss[0]))
    return np.array(times), np.array(misses)


def _catch_runs(system, scene, traj, params, gains, sample_s, window_s):
    """The simulations of ``catch_monte_carlo``: (run, the scene's inner radii (R,), the nominal
    misses (R,)), where run(radii (R,)) gives (misses (R, N), times (R, N)) with the ring events
    fired by those radii."""
    if not scene.rings:
        raise ValueError(f"scene {scene.name!r} has no rings to catch")
    if scene.robot.perch_tip is None:
        raise ValueError(f"scene {scene.name!r}: robot.perch_tip is needed to catch rings")
    if gains is None and scene.gains is not None:
        gains = scene.gains
    params = np.asarray(params, dtype=float)
    intervals = traj.intervals_s()
    factor = max(1, int(round(float(np.max(intervals)) / sample_s)))
    fine = resample(traj, factor)
    lever = jnp.asarray(scene.robot.perch_tip, dtype=float)
    ring_times, nominal_miss = nominal_ring_times(system, scene, traj)
    inner = np.array([r.inner_radius for r in scene.rings])
    cache: dict[bytes, np.ndarray] = {}

    def simulate(schedule: np.ndarray) -> np.ndarray:
        key = hashlib.sha1(schedule.tobytes()).digest()
        if key not in cache:
            states, _ = monte_carlo_rollouts(
                system, fine, schedule, gains=gains, max_step_s=SAMPLE_TIME_S
            )
            cache[key] = np.asarray(_tips_jit(system, jnp.asarray(states), lever))
        return cache[key]

    def run(radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        schedule = np.repeat(params[:, None], fine.num_samples - 1, axis=1)
        for event in scene.events:
            if event.ring_index is None:
                start = int(np.searchsorted(fine.t_s - fine.t_s[0], float(event.when) - 1e-12))
                schedule[:, start:] += np.asarray(event.delta_param, float)
        misses = np.full((len(scene.rings), params.shape[0]), np.inf)
        times = np.full_like(misses, np.nan)
        for r in np.argsort(ring_times):
            ring = scene.rings[r]
            tips = simulate(schedule)
            misses[r], times[r], _ = forward_crossings(
                fine.t_s, tips, ring.center, ring.axis, float(ring_times[r]), window_s
            )
            for event in scene.events:
                if event.ring_index != r:
                    continue
                caught = misses[r] <= radii[r]
                for n in np.flatnonzero(caught):
                    start = int(np.searchsorted(fine.t_s, times[r, n], side="right"))
                    schedule[n, start:] += np.asarray(event.delta_param, float)
        return misses, times

    return run, inner, nominal_miss


def catch_monte_carlo(
    system: ClosedLoopSystem,
    scene: Any,
    traj: DesiredTrajectory,
    params: np.ndarray,
    gains: np.ndarray | None = None,
    *,
    radii_m: list[float] | None = None,
    sample_s: float = CATCH_SAMPLE_S,
    window_s: float = CATCH_WINDOW_S,
) -> CatchReport:
    """Fly ``traj`` with the true parameters params (N, np) and the controller at p_c with
    ``gains``, and find each run's ring crossings.

    The scene's events are applied per run: a time event from its time on; a ring event
    (``when = "ring:i"``) from the first 0.01 s sample after that run's perch tip crossed ring i
    forwards within its inner radius, and only in the runs that did (the others keep their
    parameters). Rings are
    processed in the order of their nominal crossings; each ring event costs one more batched
    simulation. radii_m: also count both-ring catches as if every ring had each of these inner
    radii (the events then fire by that radius; one set of simulations per radius).
    The runs are simulated on the reference resampled to ``sample_s`` (one RK4 step per sample,
    the same reference as the rollout's interpolant)."""
    run, inner, nominal_miss = _catch_runs(system, scene, traj, params, gains, sample_s, window_s)
    misses, times = run(inner)
    curve = []
    for radius in radii_m or []:
        curve_miss, _ = run(np.full(len(scene.rings), float(radius)))
        curve.append((float(radius), int((curve_miss <= radius).all(axis=0).sum())))
    return CatchReport(misses, times, inner, curve, nominal_miss)


def catch_curve_count(
    system: ClosedLoopSystem,
    scene: Any,
    traj: DesiredTrajectory,
    params: np.ndarray,
    gains: np.ndarray | None,
    radius_m: float,
    *,
    sample_s: float = CATCH_SAMPLE_S,
    window_s: float = CATCH_WINDOW_S,
) -> tuple[float, int]:
    """One point of ``catch_monte_carlo``'s radius curve on its own (one task of a distributed
    sweep): (radius [m], the runs that caught every ring as if each had inner radius
    ``radius_m``, its events fired by that radius), the same pair as in ``radius_curve``."""
    run, _, _ = _catch_runs(system, scene, traj, params, gains, sample_s, window_s)
    curve_miss, _ = run(np.full(len(scene.rings), float(radius_m)))
    return (float(radius_m), int((curve_miss <= radius_m).all(axis=0).sum()))


def accuracy_plane_normals(scene: Any) -> np.ndarray:
    """(K, 3) unit normals of the task planes of the scene's K accuracy waypoints: the axis of
    the ring nearest the perch tip of the waypoint's pose (level attitude at its yaw), or,
    in a scene without rings, the waypoint's direction of motion."""
    from sensiplan.scenes.geometry import rotation_z

    normals = []
    for i, w in enumerate(scene.waypoints):
        if not w.accuracy:
            continue
        if scene.rings and scene.robot.perch_tip is not None:
            tip = w.state[0:3] + rotation_z(w.state[3]) @ np.asarray(scene.robot.perch_tip)
            distances = [np.linalg.norm(tip - r.center) for r in scene.rings]
            normals.append(np.asarray(scene.rings[int(np.argmin(distances))].axis, float))
            continue
        velocity = np.asarray(w.state[4:7], dtype=float)
        if not np.any(velocity != 0):
            raise ValueError(
                f"waypoints[{i}]: the tip cost needs a ring or a moving accuracy waypoint to "
                "define the task plane"
            )
        normals.append(velocity / np.linalg.norm(velocity))
    return np.array(normals).reshape(-1, 3)
