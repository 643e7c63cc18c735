"""Quadrotor, Lee controller, rotations and the tiny damped-mass system (issue 2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from helpers import assert_close
from scipy.spatial.transform import Rotation

from sensiplan.dynamics import lee, quadrotor, rotations
from sensiplan.dynamics.double_integrator import make_double_integrator_system
from sensiplan.dynamics.quadrotor import make_quadrotor_system
from sensiplan.dynamics.system import REF_DIM
from sensiplan.sensitivity import closed_loop_rollout, initial_rollout_state
from sensiplan.trajectory import DesiredTrajectory

QUAD = make_quadrotor_system()
TINY = make_double_integrator_system()


def min_jerk_reference(t, start, goal, yaw0, yaw1, duration_s):
    """Reference vectors (len(t), REF_DIM) of a rest-to-rest quintic (minimum-jerk)
    point-to-point motion in x, y, z and yaw, with exact analytic derivatives (snap included);
    held at the goal after."""
    start, goal, t = np.asarray(start, float), np.asarray(goal, float), np.asarray(t, float)
    tau = np.clip(t / duration_s, 0.0, 1.0)
    moving = (t <= duration_s).astype(float)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s * moving
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration_s**2 * moving
    ddds = (60 - 360 * tau + 360 * tau**2) / duration_s**3 * moving
    dddds = (-360 + 720 * tau) / duration_s**4 * moving
    delta, dyaw = goal - start, yaw1 - yaw0
    ref = np.zeros((len(t), REF_DIM))
    ref[:, 0:3] = start + s[:, None] * delta
    ref[:, 3:6] = ds[:, None] * delta
    ref[:, 6:9] = dds[:, None] * delta
    ref[:, 9:12] = ddds[:, None] * delta
    ref[:, 12] = yaw0 + s * dyaw
    ref[:, 13] = ds * dyaw
    ref[:, 14] = dds * dyaw
    ref[:, 15:18] = dddds[:, None] * delta
    return ref


def min_jerk_trajectory(start, goal, yaw0, yaw1, duration_s, dt_s=0.05, hold_s=0.0):
    """min_jerk_reference sampled every dt_s as a DesiredTrajectory."""
    t = np.arange(0.0, duration_s + hold_s + 1e-9, dt_s)
    ref = min_jerk_reference(t, start, goal, yaw0, yaw1, duration_s)
    return DesiredTrajectory.from_reference_samples(t, ref)


MANOEUVRE_ARGS = ([0.0, 0.0, 1.0], [2.0, 2.0, 2.0], 0.0, 0.6, 4.0)
# The 3 m, 4 s manoeuvre used across the issue-2 tests (81 samples).
MANOEUVRE = min_jerk_trajectory(*MANOEUVRE_ARGS)


def test_rotation_round_trip_matches_scipy():
    rng = np.random.default_rng(0)
    for quat_xyzw in Rotation.random(20, random_state=rng).as_quat():
        rho = np.array([quat_xyzw[3], *quat_xyzw[:3]])
        rot = np.asarray(rotations.quaternion_to_rotation(jnp.asarray(rho)))
        assert_close(rot, Rotation.from_quat(quat_xyzw).as_matrix(), atol=1e-12, what="R(rho)")
        back = np.asarray(rotations.rotation_to_quaternion(jnp.asarray(rot)))
        assert_close(back * np.sign(back[0]), rho * np.sign(rho[0]), atol=1e-12, what="rho(R)")
    # Products compose like rotation matrices.
    a, b = (np.roll(q, 1) for q in Rotation.random(2, random_state=rng).as_quat())
    rab = rotations.quaternion_to_rotation(rotations.quaternion_multiply(a, b))
    ra, rb = rotations.quaternion_to_rotation(a), rotations.quaternion_to_rotation(b)
    assert_close(rab, ra @ rb, atol=1e-12, what="R(a b) = R(a) R(b)")


def test_allocation_layout_and_inverse():
    alloc = np.asarray(quadrotor.allocation_matrix(jnp.zeros(2)))
    kf, km, arm = 5.9e-4, 1e-5, 0.23
    # Rotor 1 (+x) alone: thrust kf, pitch torque -arm kf (r x F), yaw +km.
    assert_close(alloc[:, 0], [kf, 0.0, -arm * kf, km], rtol=1e-12)
    assert_close(alloc[:, 1], [kf, arm * kf, 0.0, -km], rtol=1e-12)
    assert_close(alloc[:, 2], [kf, 0.0, arm * kf, km], rtol=1e-12)
    assert_close(alloc[:, 3], [kf, -arm * kf, 0.0, -km], rtol=1e-12)
    com = np.array([0.02, -0.01])
    wrench = np.array([12.0, 0.3, -0.2, 0.05])
    u = np.asarray(quadrotor.inverse_allocation(jnp.asarray(wrench), jnp.asarray(com)))
    assert_close(np.asarray(quadrotor.allocation_matrix(com)) @ u, wrench, rtol=1e-12, atol=1e-12)
    assert_close(quadrotor.hover_input()[0], 1.113 * 9.81 / (4 * kf), rtol=1e-12)
    assert abs(quadrotor.hover_input()[0] - 4627) < 1


def _paper_wrench(q, u, p):
    """f_tot, tau_tot of paper Sect. V-A written out in numpy (with m in the gyroscopic term)."""
    mass, com, inertia = p[0], np.array([p[1], p[2], 0.0]), np.diag(p[3:6])
    w, x, y, z = q[6:10] / np.linalg.norm(q[6:10])
    rot = Rotation.from_quat([x, y, z, w]).as_matrix()
    omega = q[10:13]
    hat = lambda v: np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    kf, km, arm = 5.9e-4, 1e-5, 0.23
    thrust = kf * u.sum()
    tau = np.array(
        [arm * kf * (u[1] - u[3]), arm * kf * (u[2] - u[0]), km * (u[0] - u[1] + u[2] - u[3])]
    )
    e3 = np.array([0.0, 0.0, 1.0])
    f_tot = thrust * e3 - mass * 9.81 * rot.T @ e3 - mass * hat(omega) @ hat(omega) @ com
    j_o = inertia - mass * hat(com) @ hat(com)
    tau_tot = tau - mass * 9.81 * hat(com) @ rot.T @ e3 - hat(omega) @ j_o @ omega
    s_mat = np.block([[mass * np.eye(3), -mass * hat(com)], [mass * hat(com), j_o]])
    return rot, f_tot, tau_tot, s_mat


def test_quadrotor_dynamics_match_paper_equations():
    rng = np.random.default_rng(1)
    for _ in range(5):
        rho = rng.standard_normal(4) * 1.3  # deliberately not unit: f must normalise
        q = np.concatenate([rng.standard_normal(6), rho, rng.standard_normal(3)])
        u = rng.uniform(2000, 8000, 4)
        p = quadrotor.NOMINAL_PARAMS + rng.uniform(-1, 1, 6) * quadrotor.DELTA_P
        rot, f_tot, tau_tot, s_mat = _paper_wrench(q, u, p)
        acc = np.linalg.solve(s_mat, np.concatenate([f_tot, tau_tot]))
        assert_close(np.asarray(quadrotor.spatial_inertia(jnp.asarray(p))), s_mat, rtol=1e-12)
        qdot = np.asarray(
            quadrotor.quadrotor_dynamics(jnp.asarray(q), jnp.asarray(u), jnp.asarray(p))
        )
        assert_close(qdot[0:3], q[3:6], rtol=1e-14, what="dx/dt = v")
        assert_close(qdot[3:6], rot @ acc[:3], rtol=1e-10, atol=1e-12, what="dv/dt = R alpha")
        assert_close(qdot[10:13], acc[3:], rtol=1e-10, atol=1e-12, what="domega/dt = eta")
        # Quaternion kinematics: rho_dot = 1/2 rho (x) [0, omega] keeps |rho| constant.
        assert abs(np.dot(qdot[6:10], rho)) < 1e-12
        omega_from_rho = (
            2
            * np.asarray(
                rotations.quaternion_multiply(
                    jnp.asarray(rho * [1, -1, -1, -1]), jnp.asarray(qdot[6:10])
                )
            )
            / np.dot(rho, rho)
        )
        assert_close(
            omega_from_rho[1:], q[10:13], rtol=1e-12, atol=1e-12, what="omega from rho_dot"
        )


def test_quadrotor_free_fall_and_hover_equilibrium():
    q = np.zeros(13)
    q[6] = 1.0
    p = jnp.asarray(quadrotor.NOMINAL_PARAMS)
    qdot = np.asarray(quadrotor.quadrotor_dynamics(jnp.asarray(q), jnp.zeros(4), p))
    assert_close(qdot[3:6], [0.0, 0.0, -9.81], rtol=1e-14)
    qdot = np.asarray(
        quadrotor.quadrotor_dynamics(jnp.asarray(q), jnp.asarray(quadrotor.hover_input()), p)
    )
    assert np.max(np.abs(qdot)) < 1e-12


def test_desired_body_rate_matches_finite_differences_of_attitude():
    """omega_d (a jvp of the flat attitude) against central differences of R_ff(a_d(t), yaw_d(t))
    along the manoeuvre."""
    h = 1e-5
    for t in (0.5, 1.5, 2.5, 3.5):
        r_minus, r0, r_plus = min_jerk_reference([t - h, t, t + h], *MANOEUVRE_ARGS)
        rot_of = lambda r: np.asarray(lee.feedforward_rotation(jnp.asarray(r[6:9]), r[12]))  # noqa: E731
        rot_dot = (rot_of(r_plus) - rot_of(r_minus)) / (2 * h)
        omega_fd = np.asarray(rotations.vee(jnp.asarray(rot_of(r0).T @ rot_dot)))
        omega = lee.desired_body_rate(jnp.asarray(r0[6:9]), jnp.asarray(r0[9:12]), r0[12], r0[13])
        assert_close(omega, omega_fd, rtol=1e-6, atol=1e-9, what=f"omega_d at t={t}")
        assert np.linalg.norm(omega_fd) > 1e-3


def test_lee_controller_hovers_at_nominal_and_uses_only_p_c():
    ref = np.zeros(REF_DIM)
    ref[2] = 1.0
    init = initial_rollout_state(QUAD, ref)
    u = np.asarray(
        lee.lee_controller_output(
            jnp.zeros(0),
            init.q,
            jnp.asarray(ref),
            jnp.asarray(QUAD.nominal_params),
            jnp.asarray(QUAD.default_gains),
        )
    )
    assert_close(u, quadrotor.hover_input(), rtol=1e-12)
    # Every feed-forward, with or without the precomputed [omega_d, omegadot_d], hovers alike.
    feats = lee.lee_reference_features(jnp.asarray(ref), None, None)
    for feedforward, r in (("flatness", jnp.concatenate([jnp.asarray(ref), feats])),
                           ("flatness", jnp.asarray(ref)), ("yaw", jnp.asarray(ref))):
        u_mode = lee.lee_controller_output(
            jnp.zeros(0),
            init.q,
            r,
            jnp.asarray(QUAD.nominal_params),
            jnp.asarray(QUAD.default_gains),
            feedforward,
        )
        assert_close(u_mode, u, rtol=1e-14, what=feedforward)


def test_hover_holds_still_for_5_s():
    """Nominal hover: drift under 1e-9 m over 5 s (81 samples, 1/16 s apart: the manoeuvre's
    shape, so no extra compilation)."""
    ref = np.zeros((81, REF_DIM))
    ref[:, 0:3] = [0.3, -0.2, 1.5]
    ref[:, 12] = 0.4
    init = initial_rollout_state(QUAD, ref[0])
    out = closed_loop_rollout(QUAD, ref, np.full(80, 5.0 / 80), init, with_sensitivity=False)
    drift = np.max(np.linalg.norm(np.asarray(out.q)[:, 0:3] - ref[:, 0:3], axis=1))
    print(f"hover drift over 5 s: {drift:.2e} m")
    assert drift < 1e-9
    assert_close(np.asarray(out.u), np.tile(quadrotor.hover_input(), (81, 1)), rtol=1e-9)


@pytest.mark.parametrize("feedforward", ["lee", "yaw", "flatness"])
def test_tracks_3_m_4_s_manoeuvre_within_5_cm(feedforward):
    system = make_quadrotor_system(feedforward=feedforward)
    ref = MANOEUVRE.reference_samples()
    assert abs(np.linalg.norm(ref[-1, 0:3] - ref[0, 0:3]) - 3.0) < 1e-12
    init = initial_rollout_state(system, ref[0])
    out = closed_loop_rollout(system, ref, MANOEUVRE.intervals_s(), init, with_sensitivity=False)
    err = np.linalg.norm(np.asarray(out.q)[:, 0:3] - ref[:, 0:3], axis=1)
    print(f"{feedforward} feed-forward: max tracking error {err.max() * 100:.2f} cm")
    assert err.max() < 0.05
    if feedforward != "yaw":  # a full feed-forward tracks this smooth motion closely
        assert err.max() < 0.005
    quats = np.asarray(out.q)[:, 6:10]
    yaw = Rotation.from_quat(np.roll(quats, -1, axis=1)).as_euler("ZYX")[:, 0]
    assert np.max(np.abs(yaw - ref[:, 12])) < 0.05
    # The inputs stay well inside the limits on this gentle manoeuvre.
    assert np.all(np.asarray(out.u) > 0) and np.all(np.asarray(out.u) < 20000)


def tiny_closed_form(t_end, x0, v0, xd0, vd0, ad0, jd, params, p_c, gains):
    """State, xi, Pi, Pi_xi, Theta of the damped mass + PID at t_end by one matrix
    exponential of the hand-derived linear system (closed loop + eq. 3) at p = p_c, with the
    cubic reference x_d(t) = xd0 + vd0 t + ad0 t^2/2 + jd t^3/6 generated by integrators."""
    m, c = params
    mc, cc = p_c
    kp, kd, ki = gains
    # z = [x, v, xi, xd, vd, ad, jd, Pi_x(m, c), Pi_v(m, c), Pi_xi(m, c)]
    n = 13
    a = np.zeros((n, n))
    # u = mc (ad + kp (xd - x) + kd (vd - v) + ki xi) + cc vd  as a row over z
    u_row = np.zeros(n)
    u_row[[5, 3, 0, 4, 1, 2]] = [mc, mc * kp, -mc * kp, mc * kd + cc, -mc * kd, mc * ki]
    a[0, 1] = 1.0
    a[1] = u_row / m
    a[1, 1] -= c / m
    a[2, 3], a[2, 0] = 1.0, -1.0
    a[3, 4], a[4, 5], a[5, 6] = 1.0, 1.0, 1.0
    # Sensitivities: Pi = [[dx/dm, dx/dc], [dv/dm, dv/dc]], Pi_xi = [dxi/dm, dxi/dc]
    # dPi_x/dt = Pi_v; dPi_v/dt = (Theta - c Pi_v)/m + df_v/dp;
    # Theta = -mc kp Pi_x - mc kd Pi_v + mc ki Pi_xi
    # df_v/dm = -(u - c v)/m^2 (a linear function of z), df_v/dc = -v/m; dPi_xi/dt = -Pi_x
    for j, (px, pv, pxi) in enumerate([(7, 9, 11), (8, 10, 12)]):
        a[px, pv] = 1.0
        a[pv, px] = -mc * kp / m
        a[pv, pv] = (-mc * kd - c) / m
        a[pv, pxi] = mc * ki / m
        if j == 0:
            a[pv] += -(u_row - c * np.eye(n)[1]) / m**2
        else:
            a[pv, 1] += -1.0 / m
        a[pxi, px] = -1.0
    z0 = np.zeros(n)
    z0[[0, 1, 3, 4, 5, 6]] = [x0, v0, xd0, vd0, ad0, jd]
    z = scipy.linalg.expm(a * t_end) @ z0
    pi = np.array([[z[7], z[8]], [z[9], z[10]]])
    pi_xi = np.array([[z[11], z[12]]])
    theta = np.array([-mc * kp * pi[0] - mc * kd * pi[1] + mc * ki * pi_xi[0]])
    u = u_row @ z
    return z[0:2], z[2:3], pi, pi_xi, theta, u


@pytest.mark.parametrize("n_samples", [21])
def test_tiny_system_sensitivity_matches_matrix_exponential(n_samples):
    """Autodiff Pi, Pi_xi and Theta of the damped mass + PID (nxi = 1) against the closed form;
    the reference is a cubic (exactly represented by the quintic interpolant), and the robot
    starts off the reference so the controller works."""
    dt = 0.1
    t = np.arange(n_samples) * dt
    xd0, vd0, ad0, jd = 0.5, -0.3, 0.8, -0.6
    ref = np.zeros((n_samples, REF_DIM))
    ref[:, 0] = xd0 + vd0 * t + ad0 * t**2 / 2 + jd * t**3 / 6
    ref[:, 3] = vd0 + ad0 * t + jd * t**2 / 2
    ref[:, 6] = ad0 + jd * t
    ref[:, 9] = jd
    p_c = TINY.nominal_params
    init = initial_rollout_state(TINY, ref[0])._replace(q=jnp.array([0.2, 0.4]))
    out = closed_loop_rollout(TINY, ref, np.full(n_samples - 1, dt), init, max_step_s=0.002)
    for k in (5, n_samples - 1):
        q, xi, pi, pi_xi, theta, u = tiny_closed_form(
            t[k], 0.2, 0.4, xd0, vd0, ad0, jd, p_c, p_c, TINY.default_gains
        )
        # RK4 at 4 ms substeps against the exact exponential: agreement to ~1e-8.
        assert_close(out.q[k], q, rtol=1e-7, atol=1e-10, what="x, v")
        assert_close(out.xi[k], xi, rtol=1e-7, atol=1e-10, what="xi")
        assert_close(out.u[k], [u], rtol=1e-7, atol=1e-8, what="u")
        assert_close(out.Pi[k], pi, rtol=1e-6, atol=1e-10, what="Pi")
        assert_close(out.Pi_xi[k], pi_xi, rtol=1e-6, atol=1e-10, what="Pi_xi")
        assert_close(out.Theta[k], theta, rtol=1e-6, atol=1e-9, what="Theta")
    assert np.max(np.abs(np.asarray(out.Pi))) > 1e-2  # the check is not vacuous


def test_tiny_system_expm_solution_is_consistent_with_finite_differences():
    """The hand-derived closed form is itself checked against central differences of its own
    state in p (so the closed form and the autodiff are two independent routes)."""
    args = (1.3, 0.2, 0.4, 0.5, -0.3, 0.8, -0.6)
    base = tiny_closed_form(*args, TINY.nominal_params, TINY.nominal_params, TINY.default_gains)
    for j in range(2):
        step = np.zeros(2)
        step[j] = 1e-6
        plus = tiny_closed_form(
            *args, TINY.nominal_params + step, TINY.nominal_params, TINY.default_gains
        )
        minus = tiny_closed_form(
            *args, TINY.nominal_params - step, TINY.nominal_params, TINY.default_gains
        )
        assert_close((plus[0] - minus[0]) / 2e-6, base[2][:, j], rtol=1e-6, what=f"Pi[:, {j}]")
        assert_close((plus[1] - minus[1]) / 2e-6, base[3][:, j], rtol=1e-6, what=f"Pi_xi[:, {j}]")


def test_quadrotor_rejects_bad_configuration():
    with pytest.raises(ValueError, match="delta_p"):
        make_quadrotor_system(delta_p=[1.0, 2.0])
    with pytest.raises(ValueError, match="gains"):
        make_quadrotor_system(gains=[np.nan] * 12)


def test_initial_state_attitude_matches_desired_acceleration():
    ref = np.zeros(REF_DIM)
    ref[6:9] = [1.0, -0.5, 0.3]
    ref[12] = 0.7
    q0 = np.asarray(initial_rollout_state(QUAD, ref).q)
    rot = np.asarray(rotations.quaternion_to_rotation(jnp.asarray(q0[6:10])))
    b3 = np.array([1.0, -0.5, 9.81 + 0.3])
    assert_close(rot[:, 2], b3 / np.linalg.norm(b3), rtol=1e-12, what="body z along a_d + g e3")
    assert abs(np.arctan2(rot[1, 0], rot[0, 0]) - 0.7) < 0.05
    assert np.dot(rot[:, 0], [np.cos(0.7), np.sin(0.7), 0.0]) > 0.9
    assert abs(np.dot(rot[:, 1], [np.cos(0.7), np.sin(0.7), 0.0])) < 1e-12
    assert_close(q0[10:13], np.zeros(3))
    assert jax.numpy.isclose(np.linalg.norm(q0[6:10]), 1.0)
