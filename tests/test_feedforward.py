"""The reference interpolant (degree-7 Hermite in x, y, z, quintic in yaw) and the Lee
controller's feed-forward modes: "lee" (derivatives of the commanded attitude R_d, the
default), "flatness" and "yaw"."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

from sensiplan.dynamics import lee
from sensiplan.dynamics.quadrotor import SYSTEM_NAMES, make_quadrotor_system
from sensiplan.dynamics.system import (
    REF_ACCELERATION,
    REF_DIM,
    REF_JERK,
    REF_POSITION,
    REF_SNAP,
    REF_VELOCITY,
    REF_YAW,
    REF_YAW_ACC,
    REF_YAW_RATE,
)
from sensiplan.sensitivity import closed_loop_rollout, initial_rollout_state
from sensiplan.sensitivity.rollout import interpolate_reference
from sensiplan.trajectory import DesiredTrajectory

QUAD = make_quadrotor_system()


def _poly_derivatives(coeffs: np.ndarray, t: np.ndarray, order: int) -> list[np.ndarray]:
    """Values of a polynomial (coefficients highest first, per column) and its first `order`
    derivatives at t: a list of (len(t), ncol) arrays."""
    out = []
    for _ in range(order + 1):
        out.append(np.stack([np.polyval(c, t) for c in coeffs.T], axis=1))
        coeffs = np.stack([np.polyder(c) for c in coeffs.T], axis=1)
    return out


def _ref_at(derivs_xyz: list[np.ndarray], derivs_yaw: list[np.ndarray], i: int) -> np.ndarray:
    ref = np.zeros(REF_DIM)
    ref[REF_POSITION], ref[REF_VELOCITY], ref[REF_ACCELERATION] = (d[i] for d in derivs_xyz[:3])
    ref[REF_JERK], ref[REF_SNAP] = derivs_xyz[3][i], derivs_xyz[4][i]
    ref[REF_YAW], ref[REF_YAW_RATE], ref[REF_YAW_ACC] = (d[i, 0] for d in derivs_yaw[:3])
    return ref


_interp = jax.jit(jax.vmap(interpolate_reference, in_axes=(None, None, None, 0)))


def test_interpolant_reproduces_degree_7_polynomials_exactly():
    """A degree-7 polynomial in x, y, z and a quintic in yaw are reproduced, with every
    derivative (the snap included), from p, v, a, jerk (yaw: yaw, rate, acc) at two samples."""
    rng = np.random.default_rng(4)
    h = 0.05
    xyz = rng.normal(size=(8, 3)) * np.array([1e5, 1e4, 1e3, 1e2, 10, 1, 1, 1])[:, None]
    yaw = rng.normal(size=(6, 1)) * np.array([1e4, 1e3, 1e2, 10, 1, 1])[:, None]
    t0 = 1.3
    times = t0 + np.array([0.0, h])
    inner = t0 + np.linspace(0.0, h, 7)
    ends_xyz, ends_yaw = _poly_derivatives(xyz, times, 4), _poly_derivatives(yaw, times, 2)
    ref0, ref1 = _ref_at(ends_xyz, ends_yaw, 0), _ref_at(ends_xyz, ends_yaw, 1)
    got = np.asarray(_interp(ref0, ref1, h, inner - t0))
    want_xyz, want_yaw = _poly_derivatives(xyz, inner, 4), _poly_derivatives(yaw, inner, 2)
    for name, sl, want in (
        ("position", REF_POSITION, want_xyz[0]),
        ("velocity", REF_VELOCITY, want_xyz[1]),
        ("acceleration", REF_ACCELERATION, want_xyz[2]),
        ("jerk", REF_JERK, want_xyz[3]),
        ("snap", REF_SNAP, want_xyz[4]),
        ("yaw", REF_YAW, want_yaw[0][:, 0]),
        ("yaw rate", REF_YAW_RATE, want_yaw[1][:, 0]),
        ("yaw acceleration", REF_YAW_ACC, want_yaw[2][:, 0]),
    ):
        assert_close(got[:, sl], want, rtol=1e-9, atol=1e-9 * np.abs(want).max(), what=name)


def test_interpolant_equals_solved_hermite_conditions_and_jerk_is_continuous():
    """Arbitrary end data (not from one polynomial): the interpolant equals the degree-7
    polynomial solved with numpy from its 8 end conditions per axis (the yaw quintic from 6),
    and on two consecutive intervals the jerk meets at the shared sample."""
    rng = np.random.default_rng(5)
    h = 0.04
    samples = rng.normal(size=(3, REF_DIM))
    s = np.linspace(0.0, h, 9)

    def hermite(ends0, ends1, degree):
        """Coefficients (lowest first) of the polynomial on [0, h] with the given derivatives
        (0 .. len-1) at both ends."""
        rows, rhs = [], []
        for at, ends in ((0.0, ends0), (h, ends1)):
            for k, value in enumerate(ends):
                row = np.zeros(degree + 1)
                for n in range(k, degree + 1):
                    row[n] = np.prod(np.arange(n - k + 1, n + 1)) * at ** (n - k)
                rows.append(row)
                rhs.append(value)
        return np.linalg.solve(np.array(rows), np.array(rhs))

    def evaluate(c, k):
        return sum(c[n] * np.prod(np.arange(n - k + 1, n + 1)) * s ** (n - k)
                   for n in range(k, len(c)))

    for a, b in ((0, 1), (1, 2)):
        got = np.asarray(_interp(jnp.asarray(samples[a]), jnp.asarray(samples[b]), h, s))
        for axis in range(3):
            ends = [samples[:, sl][:, axis]
                    for sl in (REF_POSITION, REF_VELOCITY, REF_ACCELERATION, REF_JERK)]
            c = hermite([e[a] for e in ends], [e[b] for e in ends], 7)
            for k, sl in enumerate(
                (REF_POSITION, REF_VELOCITY, REF_ACCELERATION, REF_JERK, REF_SNAP)
            ):
                want = evaluate(c, k)
                assert_close(got[:, sl][:, axis], want, rtol=1e-8,
                             atol=1e-9 * np.abs(want).max(), what=f"axis {axis} d^{k}")
        c = hermite(samples[a, [REF_YAW, REF_YAW_RATE, REF_YAW_ACC]],
                    samples[b, [REF_YAW, REF_YAW_RATE, REF_YAW_ACC]], 5)
        for k, index in enumerate((REF_YAW, REF_YAW_RATE, REF_YAW_ACC)):
            assert_close(got[:, index], evaluate(c, k), rtol=1e-8, atol=1e-8, what=f"yaw d^{k}")
        # the ends carry the samples' own p, v, a, jerk, so jerk is continuous across samples
        # (to rounding of the interval's terms, which are large for such arbitrary data)
        scale = np.abs(got[:, REF_JERK]).max()
        for end, sample in ((0, a), (-1, b)):
            for sl in (REF_POSITION, REF_VELOCITY, REF_ACCELERATION, REF_JERK):
                assert_close(got[end, sl], samples[sample, sl], rtol=0, atol=1e-13 * scale)


def sum_of_sines(seed: int, t: np.ndarray, v_max: float = 3.0) -> DesiredTrajectory:
    """A random smooth trajectory: three sines per axis with exact p, v, a, jerk and snap,
    scaled so that max |v| = v_max [m/s] on a dense grid of [0, 4] s; yaw a slow sine."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 2.5, (3, 3))
    phase = rng.uniform(0.0, 2 * np.pi, (3, 3))
    amp = rng.uniform(0.2, 1.0, (3, 3))

    def derivative(n, times):
        args = w[None] * times[:, None, None] + phase[None] + n * np.pi / 2
        return np.sum(amp[None] * w[None] ** n * np.sin(args), axis=1)

    dense = np.linspace(0.0, 4.0, 4001)
    scale = v_max / np.linalg.norm(derivative(1, dense), axis=1).max()
    p, v, a, j, s = (scale * derivative(n, t) for n in range(5))
    wy, yaw_amp = rng.uniform(0.3, 1.0), rng.uniform(0.2, 0.6)
    return DesiredTrajectory(
        t, p + [0.0, 0.0, 2.0], v, a, j,
        yaw_amp * np.sin(wy * t), yaw_amp * wy * np.cos(wy * t),
        -yaw_amp * wy**2 * np.sin(wy * t), snap=s,
    )  # fmt: skip


def _skew_vee(m: np.ndarray) -> np.ndarray:
    m = 0.5 * (m - np.swapaxes(m, -1, -2))
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], axis=-1)


def test_lee_feedforward_equals_finite_differences_of_the_commanded_attitude():
    """Along a closed loop flown at p = p_c (so the controller's predicted acceleration and jerk
    are the robot's), started 5 cm off the reference and spinning (the feedback terms of dA/dt,
    d2A/dt2 matter), R_d(t) is rebuilt from the states and references every 1 ms and
    differentiated: central differences with one Richardson step (error O(h^4)) for
    vee(R_d^T dR_d/dt) and vee(skew(R_d^T d2R_d/dt2)). Measured agreement ~6e-9 (omega_d) and
    ~3e-8 (omegadot_d) relative to the largest value; plain central differences at 1 ms are
    only ~3e-5 and ~2e-4 (their own O(h^2) error). Tolerance 1e-6."""
    h = 1e-3
    t = np.arange(1001) * h
    traj = sum_of_sines(0, t)
    ref = traj.reference_samples()
    init = initial_rollout_state(QUAD, ref[0])
    q0 = init.q.at[0:3].add(jnp.array([0.05, -0.04, 0.03])).at[10:13].set(
        jnp.array([0.3, -0.2, 0.1]))
    out = closed_loop_rollout(QUAD, ref, traj.intervals_s(), init._replace(q=q0),
                              with_sensitivity=False)
    p_c, k_c = jnp.asarray(QUAD.nominal_params), jnp.asarray(QUAD.default_gains)
    q, r = jnp.asarray(out.q), jnp.asarray(ref)
    rot_d = np.asarray(jax.vmap(lambda a, b: lee.commanded_attitude(a, b, p_c, k_c))(q, r))
    _, rot_ff, omega, omega_dot = jax.vmap(
        lambda a, b: lee.commanded_attitude_feedforward(a, b, p_c, k_c))(q, r)
    assert_close(rot_ff, rot_d, rtol=0, atol=1e-14, what="R_d of the feed-forward")
    omega, omega_dot = np.asarray(omega)[2:-2], np.asarray(omega_dot)[2:-2]
    mid = rot_d[2:-2]
    d1 = lambda k: (rot_d[2 + k : len(t) - 2 + k] - rot_d[2 - k : len(t) - 2 - k]) / (2 * k * h)
    d2 = lambda k: (rot_d[2 + k : len(t) - 2 + k] - 2 * mid
                    + rot_d[2 - k : len(t) - 2 - k]) / (k * h) ** 2
    body = lambda m: _skew_vee(np.einsum("tji,tjk->tik", mid, m))
    omega_fd = (4 * body(d1(1)) - body(d1(2))) / 3
    omega_dot_fd = (4 * body(d2(1)) - body(d2(2))) / 3
    err = np.abs(omega_fd - omega).max() / np.abs(omega).max()
    err_dot = np.abs(omega_dot_fd - omega_dot).max() / np.abs(omega_dot).max()
    print(f"lee feed-forward vs finite differences of R_d: omega_d {err:.1e}, "
          f"omegadot_d {err_dot:.1e} (relative; max |omega_d| {np.abs(omega).max():.2f} rad/s, "
          f"max |omegadot_d| {np.abs(omega_dot).max():.2f} rad/s^2)")
    assert np.abs(omega).max() > 0.3 and np.abs(omega_dot).max() > 1.0  # not vacuous
    assert err < 1e-6 and err_dot < 1e-6


def test_flatness_feedforward_includes_snap():
    """omegadot_d of the flatness mode is the time derivative of omega_d along the reference,
    snap included: central differences of omega_d(a_d(t), j_d(t), yaw(t), yaw_rate(t))."""
    t0, h = 1.1, 1e-5
    traj = sum_of_sines(2, np.array([t0 - h, t0, t0 + h]))
    ref = traj.reference_samples()
    omegas = [np.asarray(lee.desired_body_rate(
        jnp.asarray(r[REF_ACCELERATION]), jnp.asarray(r[REF_JERK]), r[REF_YAW], r[REF_YAW_RATE]))
        for r in ref]
    omega, omega_dot = lee.desired_body_rate_and_acceleration(jnp.asarray(ref[1]))
    assert_close(omega, omegas[1], rtol=1e-12, what="omega_d")
    assert_close(omega_dot, (omegas[2] - omegas[0]) / (2 * h), rtol=1e-6, atol=1e-8,
                 what="omegadot_d")
    without_snap = ref[1].copy()
    without_snap[REF_SNAP] = 0.0
    _, omega_dot_0 = lee.desired_body_rate_and_acceleration(jnp.asarray(without_snap))
    assert np.abs(np.asarray(omega_dot_0) - np.asarray(omega_dot)).max() > 0.05


def test_default_feedforward_tracks_random_smooth_trajectories_within_10_mm():
    """Sums of sines (|v| <= 3 m/s, 4 s, sampled every 0.05 s with exact p, v, a, jerk, snap),
    flown at nominal parameters from the first desired state (attitude of a_d, the flatness
    body rate of the reference). The printed maxima are the measurement (yaw-only: tens of mm;
    with a zero initial body rate "lee" had a 0.4-2.8 mm start transient)."""
    t = np.arange(81) * 0.05
    worst = {}
    for mode in ("lee", "flatness", "yaw"):
        system = make_quadrotor_system(feedforward=mode)
        errors = []
        for seed in range(3):
            traj = sum_of_sines(seed, t)
            assert np.linalg.norm(traj.velocity, axis=1).max() <= 3.0 + 1e-9
            ref = traj.reference_samples()
            out = closed_loop_rollout(system, ref, traj.intervals_s(),
                                      initial_rollout_state(system, ref[0]),
                                      with_sensitivity=False)
            errors.append(np.linalg.norm(np.asarray(out.q)[:, 0:3] - ref[:, 0:3], axis=1).max())
        worst[mode] = max(errors)
        print(f"{mode} feed-forward: max tracking error per seed "
              + ", ".join(f"{1e6 * e:.2f}" for e in errors) + " um")
    assert worst["lee"] < 0.010
    assert worst["lee"] < 1e-3 and worst["flatness"] < 1e-3 < 0.01 < worst["yaw"]


def test_feedforward_modes_have_their_own_names_and_features():
    systems = {mode: make_quadrotor_system(feedforward=mode) for mode in lee.FEEDFORWARD_MODES}
    assert make_quadrotor_system() is systems["lee"]
    assert len({s.name for s in systems.values()}) == len(systems)
    assert {m: s.name for m, s in systems.items()} == SYSTEM_NAMES
    assert systems["lee"].name == "quadrotor-lee-ff" and systems["yaw"].name == "quadrotor"
    assert systems["lee"].reference_features is None  # state-dependent: inside the controller
    assert systems["flatness"].reference_features is lee.lee_reference_features
    with pytest.raises(ValueError, match="feedforward"):
        make_quadrotor_system(feedforward="snap")


def _attitude_rate_and_acceleration_jvp(thrust_dir, thrust_dir_dot, thrust_dir_ddot, yaw,
                                         yaw_rate, yaw_acc):
    """The reference: R, omega, omegadot by nested jax.jvp of rotation_from_thrust_and_yaw."""
    (rot, omega), (_, omega_dot) = jax.jvp(
        lee._attitude_and_rate,
        (thrust_dir, yaw, thrust_dir_dot, yaw_rate),
        (thrust_dir_dot, yaw_rate, thrust_dir_ddot, yaw_acc),
    )
    return rot, omega, omega_dot


def test_closed_form_attitude_derivatives_equal_the_nested_jvp():
    # attitude_rate_and_acceleration differentiates the columns of R_d by hand; the nested jvp
    # of rotation_from_thrust_and_yaw is the independent reference, on random thrust directions
    # (tilted up to ~80 deg), jerks, snaps and yaws in and beyond [-pi, pi)
    rng = np.random.default_rng(11)
    for _ in range(100):
        thrust = rng.normal(size=3) * [4.0, 4.0, 1.0] + [0.0, 0.0, 9.81 * rng.uniform(0.2, 2.0)]
        dot, ddot = rng.normal(size=3) * 8.0, rng.normal(size=3) * 40.0
        yaw, yaw_rate, yaw_acc = rng.uniform(-7.0, 7.0), rng.normal() * 2.0, rng.normal() * 5.0
        args = (jnp.asarray(thrust), jnp.asarray(dot), jnp.asarray(ddot), yaw, yaw_rate, yaw_acc)
        closed = lee.attitude_rate_and_acceleration(*args)
        nested = _attitude_rate_and_acceleration_jvp(*args)
        for name, a, b in zip(("R", "omega", "omegadot"), closed, nested, strict=True):
            scale = 1.0 + float(np.max(np.abs(np.asarray(b))))
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12 * scale,
                                       err_msg=name)  # fmt: skip
