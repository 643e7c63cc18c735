"""Closed-loop sensitivity (eq. 3) against finite differences, chaining, padding, batching,
parameter schedules and tube radii (eq. 4) (issue 2)."""

import dataclasses
import itertools

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from test_dynamics import MANOEUVRE, QUAD, TINY

from sensiplan.dynamics.system import REF_DIM
from sensiplan.sensitivity import (
    batched_closed_loop_rollout,
    closed_loop_rollout,
    compute_tubes,
    dense_reference,
    initial_rollout_state,
    pad_reference,
    parameter_batch_rollout,
    sample_references,
    stack_rollout_states,
    tube_radii,
)

# A 1 s edge (21 samples) in the middle of the manoeuvre, where it moves fastest.
EDGE = MANOEUVRE.slice(30, 51)


def _fd_check(system, ref, intervals, init, rel_step, tol, what):
    """Pi, Pi_xi and Theta of the rollout against central differences in each parameter, all
    2 np perturbed runs in one batched call. The relative error is measured per block (state
    group x parameter; all inputs; all controller states): max |FD - AD| / max |AD| over the
    block and all samples. (Entries far below their block's scale are dominated by the
    differences' rounding, ~1e-9 absolute, and cannot be compared one by one.)"""
    out = closed_loop_rollout(system, ref, intervals, init)
    npar = system.param_dim
    steps = rel_step * system.delta_p
    params = np.repeat(system.nominal_params[None], 2 * npar, axis=0)
    for j in range(npar):
        params[2 * j, j] += steps[j]
        params[2 * j + 1, j] -= steps[j]
    runs = parameter_batch_rollout(system, ref, intervals, init, params)
    groups = list(system.state_groups.items())
    worst = 0.0
    for name, ad, fd_of, blocks in (
        ("Pi", out.Pi, runs.q, groups),
        ("Pi_xi", out.Pi_xi, runs.xi, [("xi", tuple(range(system.controller_state_dim)))]),
        ("Theta", out.Theta, runs.u, [("u", tuple(range(system.input_dim)))]),
    ):
        ad = np.asarray(ad)
        if ad.size == 0:
            continue
        fd_of = np.asarray(fd_of)
        for j in range(npar):
            fd = (fd_of[2 * j] - fd_of[2 * j + 1]) / (2 * steps[j])
            for block, idx in blocks:
                idx = list(idx)
                scale = np.max(np.abs(ad[:, idx, j]))
                err = np.max(np.abs(fd[:, idx] - ad[:, idx, j])) / scale
                worst = max(worst, err)
                assert err < tol, (
                    f"{what}: {name} {block} / {system.param_names[j]}: rel. error {err:.2e}"
                )
    print(f"{what}: worst relative error of Pi/Pi_xi/Theta vs central differences {worst:.2e}")
    assert np.max(np.abs(np.asarray(out.Pi))) > 1e-3
    return out


def test_quadrotor_sensitivity_matches_central_differences():
    ref = EDGE.reference_samples()
    init = initial_rollout_state(QUAD, ref[0])
    _fd_check(QUAD, ref, EDGE.intervals_s(), init, 1e-3, 1e-5, "quadrotor")


def test_tiny_system_sensitivity_matches_central_differences():
    t = np.arange(21) * 0.05
    ref = np.zeros((21, REF_DIM))
    ref[:, 0] = np.sin(2 * t)
    ref[:, 3] = 2 * np.cos(2 * t)
    ref[:, 6] = -4 * np.sin(2 * t)
    init = initial_rollout_state(TINY, ref[0])._replace(
        q=jnp.array([0.1, -0.2]), xi=jnp.array([0.05])
    )
    _fd_check(TINY, ref, np.full(20, 0.05), init, 1e-3, 1e-5, "double integrator")


def test_dense_outputs_are_the_controller_evaluated_afresh_at_every_substep():
    """u_dense and Theta_dense come from the first RK4 stage of each substep (no second pass
    over the controller); they, u_before and Theta_before must equal the controller and its
    Jacobian evaluated afresh at q_dense, Pi_dense with the interpolant's reference there (the
    flown one at a sample; the end of the interval before it for the "before" side), on an
    edge with padding after it."""
    import jax

    ref, dt = EDGE.reference_samples(), EDGE.intervals_s()
    n_real, n_sub = len(ref), 3
    ref, dt = pad_reference(ref, dt, n_real + 4)
    init = initial_rollout_state(QUAD, ref[0])
    out = closed_loop_rollout(QUAD, ref, dt, init, dense=True, substeps=n_sub)
    flown, before = (np.asarray(r) for r in sample_references(ref, dt))
    refs = np.array(dense_reference(ref, dt, n_sub))
    refs[::n_sub] = flown
    xi = jnp.zeros(QUAD.controller_state_dim)
    h = lambda q, r: QUAD.controller_output(xi, q, r, QUAD.nominal_params, QUAD.default_gains)
    real = (n_real - 1) * n_sub + 1  # the dense rows up to the last real sample
    q_dense, pi_dense = np.asarray(out.q_dense)[:real], np.asarray(out.Pi_dense)[:real]
    u = np.asarray(jax.vmap(h)(q_dense, refs[:real]))
    theta = np.einsum("kuq,kqp->kup", np.asarray(jax.vmap(jax.jacfwd(h))(q_dense, refs[:real])),
                      pi_dense)
    q_s, pi_s = np.asarray(out.q)[:n_real], np.asarray(out.Pi)[:n_real]
    u_b = np.asarray(jax.vmap(h)(q_s, before[:n_real]))
    theta_b = np.einsum("kuq,kqp->kup",
                        np.asarray(jax.vmap(jax.jacfwd(h))(q_s, before[:n_real])), pi_s)
    for name, got, want in (("u_dense", out.u_dense[:real], u),
                            ("Theta_dense", out.Theta_dense[:real], theta),
                            ("u_before", out.u_before[:n_real], u_b),
                            ("Theta_before", out.Theta_before[:n_real], theta_b)):
        scale = np.max(np.abs(want))
        assert_close(np.asarray(got), want, rtol=0, atol=1e-11 * scale, what=name)
    assert np.max(np.abs(theta)) > 1.0  # a sensitivity worth comparing
    # past the end, the padding repeats the last real substep's outputs exactly
    assert np.array_equal(np.asarray(out.u_dense)[real:],
                          np.repeat(np.asarray(out.u_dense)[real - 1:real], 4 * n_sub, 0))


def _halves(traj, split):
    """One-shot reference and the two halves [0, split], [split, T-1], each padded to T samples."""
    ref, dt = traj.reference_samples(), traj.intervals_s()
    t_len = len(ref)
    first = pad_reference(ref[: split + 1], dt[:split], t_len)
    second = pad_reference(ref[split:], dt[split:], t_len)
    return (ref, dt), first, second


def test_chained_equals_one_shot_and_padding_is_identity():
    (ref, dt), (ref1, dt1), (ref2, dt2) = _halves(MANOEUVRE, 40)
    init = initial_rollout_state(QUAD, ref[0])
    one = closed_loop_rollout(QUAD, ref, dt, init)
    a = closed_loop_rollout(QUAD, ref1, dt1, init)
    b = closed_loop_rollout(QUAD, ref2, dt2, a.final)
    n = len(ref)
    for name in ("q", "u", "Pi", "Theta"):
        whole = np.asarray(getattr(one, name))
        # the sample where they meet: the state of both, the output of b (the interval after
        # it, as in the one-shot rollout; a's last output is for the interval before it)
        chained = np.concatenate(
            [np.asarray(getattr(a, name))[:40], np.asarray(getattr(b, name))[0 : n - 40]]
        )
        scale = np.max(np.abs(whole))
        assert_close(chained, whole, rtol=0, atol=1e-12 * scale, what=f"chained {name}")
        # Beyond the real end, the padded samples repeat the last real one exactly.
        padded = np.asarray(getattr(a, name))[41:]
        assert np.array_equal(
            padded, np.broadcast_to(np.asarray(getattr(a, name))[40], padded.shape)
        )
    assert_close(a.final.Pi, one.Pi[40], rtol=0, atol=1e-12 * np.max(np.abs(np.asarray(one.Pi))))
    assert np.max(np.abs(np.asarray(one.Pi[-1]))) > 1e-2


def test_batched_equals_individual_rollouts():
    # A batch is vmapped over trajectories, a single rollout is not: the same derivatives, equal
    # to rounding (dense output too).
    ref = EDGE.reference_samples()
    dt = EDGE.intervals_s()
    ref_b = np.stack([ref, ref + np.r_[np.full(3, 0.1), np.zeros(REF_DIM - 3)]])
    init0 = initial_rollout_state(QUAD, ref_b[0, 0])
    init1 = initial_rollout_state(QUAD, ref_b[1, 0])._replace(Pi=jnp.full((13, 6), 0.01))
    p_b = np.stack([QUAD.nominal_params, QUAD.nominal_params + 0.5 * QUAD.delta_p])
    gains_b = np.stack([QUAD.default_gains, 1.2 * QUAD.default_gains])
    out = batched_closed_loop_rollout(
        QUAD, ref_b, np.stack([dt, dt]), stack_rollout_states([init0, init1]), p=p_b,
        gains=gains_b, dense=True,
    )  # fmt: skip
    for i, init in enumerate((init0, init1)):
        single = closed_loop_rollout(QUAD, ref_b[i], dt, init, p=p_b[i], gains=gains_b[i],
                                     dense=True)  # fmt: skip
        for name in ("q", "u", "Pi", "Theta", "Pi_dense"):
            assert_close(
                getattr(out, name)[i], getattr(single, name), rtol=1e-10, atol=1e-10, what=name
            )


def test_parameter_schedule_equals_chained_runs_with_each_parameter():
    """A per-interval schedule that switches p at sample 40 equals running the first half with
    the first p and continuing with the second (an event such as catching a ring)."""
    (ref, dt), (ref1, dt1), (ref2, dt2) = _halves(MANOEUVRE, 40)
    init = initial_rollout_state(QUAD, ref[0])
    p_a = QUAD.nominal_params
    p_b = QUAD.nominal_params + QUAD.delta_p * np.array([1, 1, -1, 1, -1, 1])
    schedule = np.where(np.arange(80)[:, None] < 40, p_a, p_b)
    states, _ = parameter_batch_rollout(QUAD, ref, dt, init, schedule[None])[:2]
    a = closed_loop_rollout(QUAD, ref1, dt1, init, p=p_a, with_sensitivity=False)
    b = closed_loop_rollout(QUAD, ref2, dt2, a.final, p=p_b, with_sensitivity=False)
    chained = np.concatenate([np.asarray(a.q)[:41], np.asarray(b.q)[1:41]])
    assert_close(states[0], chained, rtol=0, atol=1e-12)
    # and differs from flying p_a throughout by a visible amount
    nominal = closed_loop_rollout(QUAD, ref, dt, init, with_sensitivity=False)
    assert np.max(np.abs(np.asarray(states[0])[:, :3] - np.asarray(nominal.q)[:, :3])) > 1e-3


def test_time_chunked_parameter_batch_equals_one_rollout_and_compiles_once_for_any_length():
    """parameter_batch_rollout flies a trajectory in carried time chunks: 7-interval chunks
    (80 intervals: 12 chunks, the last padded) equal one chunk over the whole trajectory in
    every output (samples, substeps, inputs, final state), with a parameter schedule; and
    trajectories of other lengths, and other numbers of runs, reuse one compiled program."""
    from sensiplan.sensitivity.rollout import _parameter_batch_jit

    ref, dt = MANOEUVRE.reference_samples(), MANOEUVRE.intervals_s()
    init = initial_rollout_state(QUAD, ref[0])
    rng = np.random.default_rng(3)
    params = QUAD.nominal_params + QUAD.delta_p * rng.uniform(-1, 1, (3, QUAD.param_dim))
    schedule = np.repeat(params[:, None], len(dt), axis=1)
    schedule[:, 33:, 0] += 0.05  # a change inside the fifth chunk
    whole = parameter_batch_rollout(
        QUAD, ref, dt, init, schedule, dense=True, max_step_s=0.025, chunk_intervals=len(dt)
    )
    chunked = parameter_batch_rollout(
        QUAD, ref, dt, init, schedule, dense=True, max_step_s=0.025, chunk_intervals=7
    )
    for name in ("q", "xi", "u", "q_dense"):
        a, b = np.asarray(getattr(whole, name)), np.asarray(getattr(chunked, name))
        assert a.shape == b.shape, name
        assert_close(b, a, rtol=1e-12, atol=1e-12, what=name)
    assert_close(np.asarray(chunked.final.q), np.asarray(whole.q)[:, -1], rtol=0, atol=1e-12)
    # lengths 31 and 52 samples: the 7-interval program (3 runs, 0.025 s) serves both
    full = parameter_batch_rollout(QUAD, ref, dt, init, params, max_step_s=0.025,
                                   chunk_intervals=7)  # fmt: skip
    before = _parameter_batch_jit._cache_size()
    for n in (31, 52):
        out = parameter_batch_rollout(
            QUAD, ref[:n], dt[: n - 1], init, params, max_step_s=0.025, chunk_intervals=7
        )
        assert out.q.shape == (3, n, QUAD.state_dim)
        assert_close(np.asarray(out.q), np.asarray(full.q)[:, :n], rtol=0, atol=1e-12, what="q")
    assert _parameter_batch_jit._cache_size() == before, "no new program for a new length"
    # 5 runs in groups of 2 (the last padded) equal the same runs in one group of 8 (the
    # smallest run bucket); 1 and 7 runs reuse the 8-run program of `full`
    many = QUAD.nominal_params + QUAD.delta_p * rng.uniform(-1, 1, (5, QUAD.param_dim))
    grouped = parameter_batch_rollout(QUAD, ref[:31], dt[:30], init, many, max_step_s=0.025,
                                      chunk_intervals=7, run_group=2)  # fmt: skip
    before = _parameter_batch_jit._cache_size()
    one_group = parameter_batch_rollout(QUAD, ref[:31], dt[:30], init, many, max_step_s=0.025,
                                        chunk_intervals=7)  # fmt: skip
    assert grouped.q.shape == one_group.q.shape == (5, 31, QUAD.state_dim)
    assert_close(np.asarray(grouped.q), np.asarray(one_group.q), rtol=1e-12, atol=1e-12)
    for n_runs in (1, 7):
        out = parameter_batch_rollout(QUAD, ref[:31], dt[:30], init, many[:1].repeat(n_runs, 0),
                                      max_step_s=0.025, chunk_intervals=7)  # fmt: skip
        assert out.u.shape == (n_runs, 31, QUAD.input_dim)
    empty = parameter_batch_rollout(QUAD, ref[:31], dt[:30], init, many[:0], max_step_s=0.025,
                                    chunk_intervals=7)  # fmt: skip
    assert empty.q.shape == (0, 31, QUAD.state_dim) and empty.final.q.shape == (0, QUAD.state_dim)
    assert _parameter_batch_jit._cache_size() == before, "no new program for other run counts"
    with pytest.raises(ValueError, match="chunk_intervals"):
        parameter_batch_rollout(QUAD, ref, dt, init, params, chunk_intervals=0)


def test_long_sample_intervals_are_integrated_in_steps_no_longer_than_max_step():
    """A trajectory sampled every 1 s (the manoeuvre's samples at 0, 1, ..., 4 s) flies as its
    0.05 s resampling, the same reference (optimisation.catch.resample): tubes, and Monte Carlo
    states at the samples and between them. Each 1 s interval used to get the 5 RK4 steps of a
    0.05 s one (0.2 s steps: the attitude loop diverged, radii of 4,000 km on a hover)."""
    from sensiplan.optimisation.catch import resample
    from sensiplan.sensitivity import monte_carlo_rollouts
    from sensiplan.trajectory import DesiredTrajectory

    coarse = DesiredTrajectory.from_reference_samples(
        MANOEUVRE.t_s[::20], MANOEUVRE.reference_samples()[::20]
    )
    fine = resample(coarse, 20)
    assert coarse.num_samples == 5 and fine.num_samples == 81
    a, b = compute_tubes(QUAD, coarse), compute_tubes(QUAD, fine)
    assert_close(a.q, b.q[::20], rtol=0, atol=1e-9, what="q")
    assert_close(a.r_q, b.r_q[::20], rtol=1e-7, atol=1e-10, what="r_q")
    assert np.max(b.r_q[:, :3]) < 0.2, "sane radii"
    params = QUAD.nominal_params + QUAD.delta_p * np.array([[1, -1, 1, -1, 1, -1.0]])
    states, _ = monte_carlo_rollouts(QUAD, coarse, params)
    fine_states, _ = monte_carlo_rollouts(QUAD, fine, params)
    assert_close(states, fine_states[:, ::20], rtol=0, atol=1e-9, what="Monte Carlo states")
    between, _ = monte_carlo_rollouts(QUAD, coarse, params, substeps=4)  # every 0.25 s
    assert between.shape == (1, 17, QUAD.state_dim)
    assert_close(between, fine_states[:, ::5], rtol=0, atol=1e-9, what="states every 0.25 s")


def test_run_groups_cover_the_runs_from_the_buckets_and_pad_only_the_last_group():
    from sensiplan.sensitivity.rollout import PARAMETER_BATCH_RUN_BUCKETS, run_groups

    assert run_groups(30) == [32] and run_groups(200) == [256]
    assert run_groups(300) == [256, 32, 16] and run_groups(1) == [8]
    for n in range(1, 1500):
        sizes = run_groups(n)
        assert set(sizes) <= set(PARAMETER_BATCH_RUN_BUCKETS), (n, sizes)
        assert sum(sizes[:-1]) < n <= sum(sizes), (n, sizes)
        padded = sum(sizes) - n
        assert padded * 4 <= sizes[-1] or n < 8 or padded < 8, (n, sizes)


def test_halving_the_step_changes_radii_by_under_1_percent():
    tubes = compute_tubes(QUAD, MANOEUVRE)
    fine = compute_tubes(QUAD, MANOEUVRE, max_step_s=0.005)
    for name, coarse_r, fine_r in (("r_q", tubes.r_q, fine.r_q), ("r_u", tubes.r_u, fine.r_u)):
        # relative to each component's largest radius over the trajectory
        change = np.max(np.abs(coarse_r - fine_r), axis=0) / np.max(fine_r, axis=0)
        print(f"{name}: largest change from halving the step {change.max():.2e}")
        assert change.max() < 0.01
    assert tubes.r_q[-1, 0:3].min() > 1e-3  # tubes are not trivially zero


def test_the_planners_coarser_step_changes_radii_by_under_half_a_percent():
    from sensiplan.planners.estimators import PLANNING_MAX_STEP_S

    assert PLANNING_MAX_STEP_S > 0.01  # coarser than the default of sensiplan tubes
    fine = compute_tubes(QUAD, MANOEUVRE, max_step_s=0.005)
    coarse = compute_tubes(QUAD, MANOEUVRE, max_step_s=PLANNING_MAX_STEP_S)
    for coarse_r, fine_r in ((coarse.r_q, fine.r_q), (coarse.r_u, fine.r_u)):
        change = np.max(np.abs(coarse_r - fine_r), axis=0) / np.max(fine_r, axis=0)
        assert change.max() < 0.005
    assert np.max(np.abs(coarse.q[:, 0:3] - fine.q[:, 0:3])) < 1e-6  # m


def test_tube_radii_ellipsoid_and_box_match_brute_force():
    rng = np.random.default_rng(3)
    pi = rng.standard_normal((4, 5, 3))
    dp = np.array([0.1, 0.02, 0.5])
    w = np.diag(dp**2)
    ell = np.asarray(tube_radii(pi, dp, "ellipsoid"))
    assert_close(ell, np.sqrt(np.einsum("tij,jk,tik->ti", pi, w, pi)), rtol=1e-12)
    corners = np.array(list(itertools.product([-1.0, 1.0], repeat=3))) * dp
    box = np.asarray(tube_radii(pi, dp, "box"))
    assert_close(box, np.max(np.abs(np.einsum("tij,cj->tic", pi, corners)), axis=-1), rtol=1e-12)
    # The ellipsoid radius is the maximum over the ellipsoid (Cauchy-Schwarz, attained).
    unit = rng.standard_normal((20000, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    reach = np.max(np.abs(np.einsum("tij,cj->tic", pi, unit * dp)), axis=-1)
    assert np.all(reach <= ell + 1e-12) and np.all(reach > 0.99 * ell)
    with pytest.raises(ValueError, match="method"):
        tube_radii(pi, dp, "sphere")
    with pytest.raises(ValueError, match="delta_p"):
        tube_radii(pi, dp[:2])


def test_rollout_rejects_bad_shapes():
    ref = EDGE.reference_samples()
    init = initial_rollout_state(QUAD, ref[0])
    with pytest.raises(ValueError, match="intervals_s"):
        closed_loop_rollout(QUAD, ref, np.full(5, 0.05), init)
    with pytest.raises(ValueError, match="intervals_s must be >= 0"):
        closed_loop_rollout(QUAD, ref, np.full(20, -0.05), init)
    with pytest.raises(ValueError, match=r"p must have shape"):
        closed_loop_rollout(QUAD, ref, np.full(20, 0.05), init, p=np.ones(5))
    with pytest.raises(ValueError, match=r"init.Pi"):
        closed_loop_rollout(QUAD, ref, np.full(20, 0.05), init._replace(Pi=jnp.zeros((13, 5))))
    with pytest.raises(ValueError, match="max_step_s"):
        closed_loop_rollout(QUAD, ref, np.full(20, 0.05), init, max_step_s=0.0)
    with pytest.raises(ValueError, match="delta_p"):
        compute_tubes(QUAD, EDGE, delta_p=[0.1, -1, 0, 0, 0, 0])


def test_hover_sensitivity_settles_to_the_static_closed_form():
    """At hover the loop settles where forces and torques balance, which gives Pi in closed form:
    a mass error dm leaves a height error -g dm / Kz; a CoM offset dc_x needs a tilt
    K_R,y theta = m g dc_x, whose horizontal thrust m g theta is held by Kx e_x:
    dx/dx_cx = (m g)^2 / (K_R,y Kx,x) (and the same in y)."""
    ref = np.zeros((81, REF_DIM))
    ref[:, 2] = 1.0
    out = closed_loop_rollout(QUAD, ref, np.full(80, 8.0 / 80), initial_rollout_state(QUAD, ref[0]))
    pi = np.asarray(out.Pi[-1])
    m, g = QUAD.nominal_params[0], 9.81
    kx, kr = QUAD.default_gains[0:3], QUAD.default_gains[6:9]
    assert_close(pi[2, 0], -g / kx[2], rtol=1e-6, what="dz/dm")
    assert_close(pi[0, 1], (m * g) ** 2 / (kr[1] * kx[0]), rtol=1e-3, what="dx/dx_cx")
    assert_close(pi[1, 2], (m * g) ** 2 / (kr[0] * kx[1]), rtol=1e-3, what="dy/dx_cy")
    # inertia errors leave no static offset
    assert np.max(np.abs(pi[0:3, 3:6])) < 1e-9


def test_sample_outputs_are_those_of_the_flown_interpolant_on_both_sides():
    """The closed loop is integrated against the interpolant, whose snap (used by the Lee
    feed-forward) jumps at samples: u and Theta at a sample are the controller's output for the
    interval that starts there (the last sample: the one that ends there), u_before and
    Theta_before for the interval that ends there. Recomputed here directly from the states
    and interpolate_reference; a steered edge (bang-bang snap) makes the two sides differ."""
    from sensiplan.scenes import load_scene
    from sensiplan.sensitivity.rollout import interpolate_reference
    from sensiplan.steering import KinosplineSteering

    steering = KinosplineSteering(load_scene("window").bounds)
    edge = steering.steer(np.zeros(12) + np.r_[0, 0, 1, 0, np.zeros(8)],
                          np.r_[1.2, 0.4, 1.3, 0.3, 0.8, 0.2, 0.0, 0.0, np.zeros(4)])
    ref, dt = edge.reference_samples(), edge.intervals_s()
    out = closed_loop_rollout(QUAD, ref, dt, initial_rollout_state(QUAD, ref[0]), dense=True)
    p_c, gains = QUAD.nominal_params, QUAD.default_gains
    u_of = lambda q, r: np.asarray(QUAD.controller_output(jnp.zeros(0), q, r, p_c, gains))
    n = len(ref)
    jumps = []
    for k in range(n):
        after = interpolate_reference(ref[k], ref[k + 1], dt[k], 0.0) if k < n - 1 else None
        before = interpolate_reference(ref[k - 1], ref[k], dt[k - 1], dt[k - 1]) if k else None
        q = np.asarray(out.q[k])
        expected = u_of(q, after if after is not None else before)
        assert_close(out.u[k], expected, rtol=1e-12, what=f"u at sample {k}")
        expected_before = u_of(q, before) if before is not None else expected
        assert_close(out.u_before[k], expected_before, rtol=1e-12, what=f"u_before {k}")
        jumps.append(np.max(np.abs(expected_before - expected)))
    assert max(jumps) > 1.0, "a steered edge: the input jumps at some sample"
    # Theta_before against central differences of u_before in each parameter
    steps = 1e-3 * QUAD.delta_p
    params = np.repeat(QUAD.nominal_params[None], 12, axis=0)
    for j in range(6):
        params[2 * j, j] += steps[j]
        params[2 * j + 1, j] -= steps[j]
    init = initial_rollout_state(QUAD, ref[0])
    runs = [closed_loop_rollout(QUAD, ref, dt, init, p=p, dense=True) for p in params]
    for j in range(6):
        fd = (np.asarray(runs[2 * j].u_before) - np.asarray(runs[2 * j + 1].u_before)) / (
            2 * steps[j])
        ad = np.asarray(out.Theta_before)[:, :, j]
        assert np.max(np.abs(fd - ad)) <= 1e-5 * np.max(np.abs(ad)), j


def test_the_exact_check_refuses_an_input_bound_crossed_just_before_a_sample():
    """An input limit between the two sides of a sample: the exact edge check refuses the edge
    for its input bounds (it checked only the output for the interval after a sample before)."""
    from sensiplan.planners import EstimatorContext, make_estimator
    from sensiplan.scenes import load_scene
    from sensiplan.sensitivity import tube_radii as radii
    from sensiplan.steering import KinosplineSteering

    scene = load_scene("window")
    steering = KinosplineSteering(scene.bounds)
    start = np.r_[-2.0, -1.0, 1.5, 0.0, np.zeros(8)]
    edge = steering.steer(start, np.r_[-1.0, -0.6, 1.6, 0.3, 0.9, 0.3, 0.0, 0.0, np.zeros(4)])
    context = EstimatorContext.from_scene(scene, system=QUAD, seed=0)
    exact = make_estimator("exact", context)
    root = exact.root(start)
    (ok,) = exact.evaluate([root], [edge])
    assert ok.valid
    tubes = exact.tubes(edge)
    # the largest right-side top of u + r_u, and the left sides from the rollout itself
    ref, dt = edge.reference_samples(), edge.intervals_s()
    from sensiplan.planners.estimators import PLANNING_MAX_STEP_S

    out = closed_loop_rollout(QUAD, ref, dt, initial_rollout_state(QUAD, ref[0]), dense=True,
                              max_step_s=PLANNING_MAX_STEP_S)  # fmt: skip
    delta = context.planning_delta_p
    u_after, r_after = np.asarray(out.u), np.asarray(radii(out.Theta, delta))
    u_before, r_before = np.asarray(out.u_before), np.asarray(radii(out.Theta_before, delta))
    assert_close(tubes.u + tubes.r_u, u_after + r_after, rtol=1e-9, what="tubes: right sides")
    # a rotor whose tube reaches further on the side before some sample than on any side after
    top_after, top_before = (u_after + r_after).max(0), (u_before + r_before).max(0)
    low_after, low_before = (u_after - r_after).min(0), (u_before - r_before).min(0)
    u_min, u_max = np.array(context.input_min, float), np.array(context.input_max, float)
    if np.max(top_before - top_after) > np.max(low_after - low_before):
        i = int(np.argmax(top_before - top_after))
        u_max[i] = 0.5 * (top_before[i] + top_after[i])
        gap = top_before[i] - top_after[i]
    else:
        i = int(np.argmax(low_after - low_before))
        u_min[i] = 0.5 * (low_before[i] + low_after[i])
        gap = low_after[i] - low_before[i]
    assert gap > 1.0, gap
    tight = dataclasses.replace(context, input_min=u_min, input_max=u_max)
    (refused,) = make_estimator("exact", tight).evaluate([root], [edge])
    assert not refused.valid and refused.reason == "input bounds", refused


def test_the_exact_check_refuses_an_input_bound_crossed_between_samples():
    """With a small uncertainty box the input tube is narrow while the input swings inside a
    0.05 s interval (a review found accepted plans whose nominal loop left [u_min, u_max]
    between samples by up to 94 (rad/s)^2): a limit between the samples' extremes (both sides,
    with the tube) and the extreme of the nominal loop flown at 1 ms is refused now."""
    from sensiplan.planners import EstimatorContext, make_estimator
    from sensiplan.scenes import load_scene
    from sensiplan.sensitivity import tube_radii as radii
    from sensiplan.steering import KinosplineSteering

    scene = load_scene("window")
    steering = KinosplineSteering(scene.bounds)
    start = np.r_[-2.0, -1.0, 1.5, 0.0, np.zeros(8)]
    edge = steering.steer(start, np.r_[-1.0, -0.6, 1.6, 0.3, 0.9, 0.3, 0.0, 0.0, np.zeros(4)])
    small = QUAD.delta_p / 40.0
    context = EstimatorContext.from_scene(scene, system=QUAD, delta_p=small, seed=0)
    root = make_estimator("exact", context).root(start)
    ref, dt = edge.reference_samples(), edge.intervals_s()
    init = initial_rollout_state(QUAD, ref[0])
    out = closed_loop_rollout(QUAD, ref, dt, init, dense=True, max_step_s=0.025)
    sides = [np.asarray(out.u) - np.asarray(radii(out.Theta, small)),
             np.asarray(out.u_before) - np.asarray(radii(out.Theta_before, small))]
    low_samples = np.minimum(*sides).min(0)  # per rotor
    fine = closed_loop_rollout(QUAD, ref, dt, init, dense=True, max_step_s=0.001,
                               with_sensitivity=False)  # fmt: skip
    low_flown = np.asarray(fine.u_dense).min(0)
    i = int(np.argmax(low_samples - low_flown))
    assert low_samples[i] - low_flown[i] > 5.0, (low_samples, low_flown)
    u_min = np.array(context.input_min, float)
    u_min[i] = 0.5 * (low_samples[i] + low_flown[i])
    (refused,) = make_estimator("exact", dataclasses.replace(context, input_min=u_min)).evaluate(
        [root], [edge])
    assert not refused.valid and refused.reason == "input bounds", refused
    (ok,) = make_estimator("exact", context).evaluate([root], [edge])
    assert ok.valid
