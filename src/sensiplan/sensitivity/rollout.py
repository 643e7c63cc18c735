"""Closed-loop rollout with the closed-loop sensitivity of paper eq. (3), for any ClosedLoopSystem.

Between two reference samples the desired flat outputs are interpolated (degree-7 Hermite in
x, y, z from position, velocity, acceleration and jerk at both ends, which also gives the snap;
quintic Hermite in yaw from yaw, yaw rate and yaw acceleration), and each interval is
integrated with `ceil(0.05 / max_step_s)` equal RK4 substeps (fixed step, inside
`jax.lax.scan`). With sensitivity, the tangent system

    dPi/dt    = df/dq Pi + df/du Theta + df/dp,    Theta = dh/dq Pi + dh/dxi Pi_xi
    dPi_xi/dt = dg/dq Pi + dg/dxi Pi_xi

is integrated by the same RK4 stages: at each stage one `jax.linearize` of the closed-loop
right-hand side (q, xi, p) -> (f(q, h(xi, q, r), p), g(xi, q, r)) is applied, `vmap`ped, to the
np tangent columns (Pi[:, j], Pi_xi[:, j], e_j). The controller only sees p_c, so dh/dp = 0.
Because the tangents ride on the same stages, Pi is the exact derivative of the discrete
rollout: it equals finite differences of the nominal rollout to rounding.

Zero-length intervals are exact identities (substep 0 s; the interpolant divides by a guarded
length), so trajectories can be padded to a few bucket lengths to limit recompilation.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import (
    REF_ACCELERATION,
    REF_DIM,
    REF_JERK,
    REF_POSITION,
    REF_VELOCITY,
    REF_YAW,
    REF_YAW_ACC,
    REF_YAW_RATE,
    ClosedLoopSystem,
)
from sensiplan.jax_config import require_float64
from sensiplan.trajectory import hermite5, hermite7

DEFAULT_MAX_STEP_S = 0.01
NOMINAL_SAMPLE_TIME_S = 0.05


class RolloutState(NamedTuple):
    """Everything a rollout carries from one sample to the next.

    q (nq,) state; xi (nxi,) controller state; Pi (nq, np) = dq/dp; Pi_xi (nxi, np) = dxi/dp.
    """

    q: jax.Array
    xi: jax.Array
    Pi: jax.Array
    Pi_xi: jax.Array


class RolloutOutput(NamedTuple):
    """Rollout samples; index 0 is the initial state. With with_sensitivity=False, Pi, Pi_xi and
    Theta are zeros (the carried Pi is not propagated).

    u and Theta at a sample are the controller's output for the reference the closed loop was
    integrated against from that sample on: the interpolant of the interval that starts there
    (the last real sample: of the interval that ends there). The interpolant's snap, which the
    feed-forward uses, jumps at samples (only jerk is continuous), and so does u: with
    ``dense=True``, u_before (T, nu) (and with sensitivity Theta_before (T, nu, np)) is the
    output for the interval that ends at each sample (row 0, and a sample without a real
    interval before it: u and Theta), so that a check of both covers both sides of every
    sample.

    With ``dense=True`` the rollout also returns the state (and, with sensitivity, Pi) at every
    RK4 substep: q_dense ((T-1) n_sub + 1, nq), Pi_dense ((T-1) n_sub + 1, nq, np), row
    k n_sub being sample k (row 0 the initial state); None otherwise. They cost no extra
    integration (the substep states are computed anyway). u_dense (and with sensitivity
    Theta_dense) is the output at every substep for the interpolant there (at a sample: u, the
    interval after it)."""

    q: jax.Array  # (T, nq)
    xi: jax.Array  # (T, nxi)
    u: jax.Array  # (T, nu)
    Pi: jax.Array  # (T, nq, np)
    Pi_xi: jax.Array  # (T, nxi, np)
    Theta: jax.Array  # (T, nu, np)
    final: RolloutState  # state at the last sample
    q_dense: jax.Array | None = None  # ((T-1) n_sub + 1, nq), with dense=True
    Pi_dense: jax.Array | None = None  # ((T-1) n_sub + 1, nq, np), dense and with sensitivity
    u_before: jax.Array | None = None  # (T, nu), dense
    Theta_before: jax.Array | None = None  # (T, nu, np), dense and with sensitivity
    u_dense: jax.Array | None = None  # ((T-1) n_sub + 1, nu), dense
    Theta_dense: jax.Array | None = None  # ((T-1) n_sub + 1, nu, np), dense and sensitivity


def substeps_per_interval(
    max_step_s: float, longest_interval_s: float = NOMINAL_SAMPLE_TIME_S
) -> int:
    """Number of RK4 substeps per sample interval: ceil(max(longest_interval_s, 0.05 s) /
    max_step_s), so that no substep of an interval up to longest_interval_s [s] is longer than
    max_step_s (shorter intervals get as many, shorter, substeps)."""
    if not (max_step_s > 0 and math.isfinite(max_step_s)):
        raise ValueError(f"max_step_s must be a positive number of seconds, got {max_step_s!r}")
    longest = max(float(longest_interval_s), NOMINAL_SAMPLE_TIME_S)
    if not math.isfinite(longest):
        raise ValueError(f"rollout: the longest interval must be finite, got {longest_interval_s}")
    return max(1, math.ceil(longest / max_step_s - 1e-9))


def _substeps_for(intervals_s, max_step_s: float, substeps: int | None) -> int:
    """The rollout's substeps per interval: ``substeps`` when given, else enough for the
    longest of ``intervals_s`` (a traced array counts as 0.05 s intervals: the planners')."""
    if substeps is not None:
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"rollout: substeps must be a positive integer, got {substeps!r}")
        return int(substeps)
    if isinstance(intervals_s, jax.core.Tracer):
        return substeps_per_interval(max_step_s)
    return substeps_per_interval(max_step_s, float(np.max(np.asarray(intervals_s), initial=0.0)))


def interpolate_reference(
    ref0: jax.Array, ref1: jax.Array, duration_s: jax.Array, t_s: jax.Array
) -> jax.Array:
    """Reference vector (REF_DIM,) at time t_s [s] after sample ref0, ref1 being duration_s later.

    x, y, z: the degree-7 Hermite polynomial through position, velocity, acceleration and jerk
    at both ends (so jerk is continuous across samples; the snap is the interpolant's); yaw: the
    quintic through yaw, yaw rate and yaw acceleration at both ends. Every component of the
    result (jerk and snap included) is the interpolant's. duration_s must be > 0 (callers
    guard zero intervals).
    """
    h, s = duration_s, t_s
    pos, vel, acc, jerk, snap = hermite7(
        ref0[REF_POSITION], ref0[REF_VELOCITY], ref0[REF_ACCELERATION], ref0[REF_JERK],
        ref1[REF_POSITION], ref1[REF_VELOCITY], ref1[REF_ACCELERATION], ref1[REF_JERK],
        h, s,
    )  # fmt: skip
    yaw, yaw_rate, yaw_acc, _ = hermite5(
        ref0[REF_YAW], ref0[REF_YAW_RATE], ref0[REF_YAW_ACC],
        ref1[REF_YAW], ref1[REF_YAW_RATE], ref1[REF_YAW_ACC],
        h, s,
    )  # fmt: skip
    return jnp.concatenate([pos, vel, acc, jerk, jnp.stack([yaw, yaw_rate, yaw_acc]), snap])


def sample_references(ref: jax.Array, intervals_s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(flown (T, REF_DIM), before (T, REF_DIM)) at the samples of ref (T, REF_DIM) with
    intervals_s (T-1,) [s] (0 = padding), pure JAX: the interpolant's reference at each sample
    as the closed loop is integrated against it (the start of the interval that begins there;
    the last real sample: the end of the one that ends there; no real interval: the sample),
    and the end of the interval that ends there (else the flown one). They differ in the snap
    only, which the interpolant does not keep continuous (``RolloutOutput``)."""
    t_len = ref.shape[0]
    if t_len == 1:
        return ref, ref
    h_safe = jnp.where(intervals_s > 0, intervals_s, 1.0)
    after = jax.vmap(interpolate_reference)(ref[:-1], ref[1:], h_safe, jnp.zeros_like(h_safe))
    ends = jax.vmap(interpolate_reference)(ref[:-1], ref[1:], h_safe, h_safe)
    real = intervals_s > 0
    after_ok = jnp.concatenate([real, jnp.zeros(1, bool)])
    before_ok = jnp.concatenate([jnp.zeros(1, bool), real])
    after = jnp.concatenate([after, ends[-1:]], axis=0)
    before = jnp.concatenate([after[:1], ends], axis=0)
    pick = lambda ok, a, b: jnp.where(ok[:, None], a, b)
    flown = pick(after_ok, after, pick(before_ok, before, ref))
    before = pick(before_ok, before, flown)
    # padding (a zero interval repeating the sample before) is that sample, bit for bit
    repeat = (intervals_s == 0) & jnp.all(ref[1:] == ref[:-1], axis=1)
    idx = jnp.arange(t_len)
    src = jax.lax.cummax(jnp.where(jnp.concatenate([jnp.zeros(1, bool), repeat]), 0, idx))
    return flown[src], before[src]


def dense_reference(ref: jax.Array, intervals_s: jax.Array, n_sub: int) -> jax.Array:
    """The interpolated reference at every RK4 substep of a rollout, pure JAX.

    ref (..., T, REF_DIM) samples, intervals_s (..., T-1) [s] (0 = padding: the sample is
    repeated); returns (..., (T-1) n_sub + 1, REF_DIM), row k n_sub being sample k (the rows
    `RolloutOutput.q_dense` has; as everywhere in `interpolate_reference`, the snap component
    is the interpolant's)."""
    frac = jnp.arange(n_sub) / n_sub
    h_safe = jnp.where(intervals_s > 0, intervals_s, 1.0)
    times = intervals_s[..., None] * frac  # (..., T-1, n_sub)
    one = jax.vmap(interpolate_reference, in_axes=(None, None, None, 0))
    inner = jnp.vectorize(one, signature="(r),(r),(),(n)->(n,r)")(
        ref[..., :-1, :], ref[..., 1:, :], h_safe, times
    )
    lead = inner.shape[:-3]
    flat = inner.reshape(lead + (-1, ref.shape[-1]))
    return jnp.concatenate([flat, ref[..., -1:, :]], axis=-2)


def initial_rollout_state(
    system: ClosedLoopSystem, ref0: np.ndarray | jax.Array, p_c: np.ndarray | None = None
) -> RolloutState:
    """The robot on its first desired state (system.initial_state), with Pi = 0, Pi_xi = 0.

    For the quadrotor: desired position and velocity, the attitude implied by the desired
    acceleration and yaw, at that attitude's body rate (zero for a reference at rest)."""
    require_float64("initial_rollout_state")
    ref0 = jnp.asarray(ref0, dtype=jnp.float64)
    if ref0.shape != (REF_DIM,):
        raise ValueError(
            f"initial_rollout_state: ref0 must have shape ({REF_DIM},), got {ref0.shape}"
        )
    p_c = jnp.asarray(system.nominal_params if p_c is None else p_c, dtype=jnp.float64)
    return _initial_rollout_state_jit(system, ref0, p_c)


@partial(jax.jit, static_argnames=("system",))
def _initial_rollout_state_jit(system: ClosedLoopSystem, ref0: jax.Array, p_c: jax.Array):
    # One compiled program instead of a dozen eager operations compiled one by one.
    q0, xi0 = system.initial_state(ref0, p_c)
    nq, npar = system.state_dim, system.param_dim
    return RolloutState(
        q=jnp.asarray(q0, dtype=jnp.float64).reshape(nq),
        xi=jnp.asarray(xi0, dtype=jnp.float64).reshape(system.controller_state_dim),
        Pi=jnp.zeros((nq, npar)),
        Pi_xi=jnp.zeros((system.controller_state_dim, npar)),
    )


def _stage_references(system, n_sub, ref, intervals_s, p_c, gains):
    """Controller references at every RK4 stage time, (T-1, 2 n_sub + 1, nr): interpolated,
    then extended by system.reference_features, all vectorised outside the time loop."""
    h_safe = jnp.where(intervals_s > 0, intervals_s, 1.0)
    frac = jnp.arange(2 * n_sub + 1) / (2.0 * n_sub)
    stage_t = intervals_s[:, None] * frac[None, :]
    interp = jax.vmap(interpolate_reference, in_axes=(None, None, None, 0))
    stage_refs = jax.vmap(interp)(ref[:-1], ref[1:], h_safe, stage_t)
    if system.reference_features is not None:
        feats = lambda r: jnp.concatenate([r, system.reference_features(r, p_c, gains)])
        stage_refs = jax.vmap(jax.vmap(feats))(stage_refs)
    return stage_refs


def _rollout_single(
    system: ClosedLoopSystem,
    n_sub: int,
    with_sensitivity: bool,
    dense: bool,
    ref: jax.Array,
    intervals_s: jax.Array,
    init: RolloutState,
    p_schedule: jax.Array,
    gains: jax.Array,
    p_c: jax.Array,
) -> RolloutOutput:
    npar = system.param_dim
    eye_p = jnp.eye(npar)
    stage_refs = _stage_references(system, n_sub, ref, intervals_s, p_c, gains)

    # Inside the loop the sensitivities are carried transposed, (np, nq) and (np, nxi), so the
    # vmapped tangent axis is the leading one and no transposes are needed per stage. All
    # parameters ride in one vmap: groups of 3 (each buffer <= 512 bytes, which lets XLA's CPU
    # runtime run a loop body sequentially) were 13-20 % faster with the yaw-only feed-forward,
    # but with the Lee feed-forward's larger stage they run 2 % faster at most and take 25-50 %
    # longer to compile (one copy of the tangent code per group; sensitivity/README.md).
    # The right-hand side also returns the controller's output (and with sensitivity its
    # tangents, Theta^T (np, nu)) at the stage's state: stage 0 of a substep is the output at
    # the substep's start, so the dense outputs come from the integration itself instead of a
    # second linearisation of the controller at every substep (a third of the edge's work).
    if with_sensitivity:

        def rhs(zz, r, p):
            q, xi, pi_t, pi_xi_t = zz

            def fn(a, b, c):
                u_ = system.controller_output(b, a, r, p_c, gains)
                dxi_ = system.controller_dynamics(b, a, r, p_c, gains)
                return system.dynamics(a, u_, c), dxi_, u_

            (dq, dxi, u_), lin = jax.linearize(fn, q, xi, p)
            d_pi_t, d_pi_xi_t, theta_t = jax.vmap(lin)(pi_t, pi_xi_t, eye_p)
            return (dq, dxi, d_pi_t, d_pi_xi_t), (u_, theta_t)

        z0 = (init.q, init.xi, init.Pi.T, init.Pi_xi.T)
        aux0 = (jnp.zeros(system.input_dim), jnp.zeros((npar, system.input_dim)))
    else:

        def rhs(zz, r, p):
            u_ = system.controller_output(zz[1], zz[0], r, p_c, gains)
            dxi = system.controller_dynamics(zz[1], zz[0], r, p_c, gains)
            return (system.dynamics(zz[0], u_, p), dxi), u_

        z0 = (init.q, init.xi)
        aux0 = jnp.zeros(system.input_dim)

    # One flat scan over all RK4 substeps; the state is kept at the end of every interval.
    n_int = intervals_s.shape[0]
    sub_dt = jnp.repeat(intervals_s / n_sub, n_sub)
    sub_p = jnp.repeat(p_schedule, n_sub, axis=0)
    # The reference at each sample as the integration saw it (sample_references), with the
    # system's reference features. The first stage of an interval that is not real (zero
    # length: no integration) takes the sample's flown reference, so that its stage-0 output
    # is the sample's (for a real interval the two are the same interpolant at 0).
    flown_refs, before_refs = sample_references(ref, intervals_s)
    if system.reference_features is not None:
        feats = lambda r: jnp.concatenate([r, system.reference_features(r, p_c, gains)])
        flown_refs, before_refs = jax.vmap(feats)(flown_refs), jax.vmap(feats)(before_refs)
    real = (intervals_s > 0)[:, None]
    stage_refs = stage_refs.at[:, 0].set(jnp.where(real, stage_refs[:, 0], flown_refs[:-1]))
    # Stage references of substep i of interval k: stage times 2i, 2i+1, 2i+2, kept as three
    # separate (nr,) rows per substep rather than one (3, nr) block: XLA's CPU runtime runs a
    # loop body sequentially (without its concurrent scheduler's per-thunk overhead) only when
    # every buffer in it is <= 512 bytes, and (3, nr) f64 crosses that once nr > 21.
    sub_refs = tuple(
        stage_refs[:, 2 * jnp.arange(n_sub) + j].reshape(n_int * n_sub, stage_refs.shape[-1])
        for j in range(3)
    )

    # RK4 (stages c = 0, 1/2, 1/2, 1; weights 1/6, 1/3, 1/3, 1/6) with the four stages in a
    # fori_loop: one copy of the stage in the compiled program instead of four. The output of
    # stage 0 (at the substep's start) is kept.
    def substep(zz, inputs):
        refs, dt, p = inputs
        c = jnp.array([0.0, 0.5, 0.5, 1.0])
        b = jnp.array([1.0, 2.0, 2.0, 1.0]) / 6.0
        r_idx = jnp.array([0, 1, 1, 2])
        ref_of = lambda i: jax.lax.select_n(r_idx[i], *refs)

        def stage(i, carry):
            k, acc, aux = carry
            y = jax.tree_util.tree_map(lambda x, kk: x + c[i] * dt * kk, zz, k)
            k, aux_i = rhs(y, ref_of(i), p)
            acc = jax.tree_util.tree_map(lambda a, kk: a + b[i] * kk, acc, k)
            aux = jax.tree_util.tree_map(lambda o, n: jnp.where(i == 0, n, o), aux, aux_i)
            return k, acc, aux

        zero = jax.tree_util.tree_map(jnp.zeros_like, zz)
        _, acc, aux = jax.lax.fori_loop(0, 4, stage, (zero, zero, aux0))
        out = jax.tree_util.tree_map(lambda x, a: x + dt * a, zz, acc)
        return out, (out, aux)

    z_final, (z_sub, aux_sub) = jax.lax.scan(substep, z0, (sub_refs, sub_dt, sub_p))
    zs = jax.tree_util.tree_map(lambda a: a[n_sub - 1 :: n_sub], z_sub)
    stack = lambda first, rest: jnp.concatenate([first[None], rest], axis=0)
    states = jax.tree_util.tree_map(stack, z0, zs)
    q_dense = pi_dense = None
    if dense:
        q_dense = stack(z0[0], z_sub[0])
        if with_sensitivity:
            pi_dense = jnp.swapaxes(stack(z0[2], z_sub[2]), 1, 2)
    q, xi = states[0], states[1]
    t_len = ref.shape[0]
    nq, nxi, nu = system.state_dim, system.controller_state_dim, system.input_dim
    h_out = lambda q_, xi_, r: system.controller_output(xi_, q_, r, p_c, gains)
    # The outputs the integration did not give: the last sample (no substep starts there) and,
    # dense, every sample's "before" side (the end of the interval that ends there), in one
    # vmapped call (one copy of the controller in the program).
    last = lambda a: a[-1:]
    side = lambda a, b: jnp.concatenate([last(a), b]) if dense else last(a)
    u_before = theta_before = u_dense = theta_dense = None
    if with_sensitivity:
        pi = jnp.swapaxes(states[2], 1, 2)
        pi_xi = jnp.swapaxes(states[3], 1, 2)

        def output(q_, xi_, pi_t, pi_xi_t, r):
            u_, lin = jax.linearize(lambda a, b: h_out(a, b, r), q_, xi_)
            return u_, jax.vmap(lin)(pi_t, pi_xi_t).T

        u_rest, theta_rest = jax.vmap(output)(
            side(q, q), side(xi, xi), side(states[2], states[2]), side(states[3], states[3]),
            side(flown_refs, before_refs),
        )
        u_dense = jnp.concatenate([aux_sub[0], u_rest[:1]])
        theta_dense = jnp.concatenate([jnp.swapaxes(aux_sub[1], 1, 2), theta_rest[:1]])
        u, theta = u_dense[::n_sub], theta_dense[::n_sub]
        if dense:
            u_before, theta_before = u_rest[1:], theta_rest[1:]
        else:
            u_dense = theta_dense = None
        final = RolloutState(z_final[0], z_final[1], z_final[2].T, z_final[3].T)
    else:
        u_rest = jax.vmap(h_out)(side(q, q), side(xi, xi), side(flown_refs, before_refs))
        u_dense = jnp.concatenate([aux_sub, u_rest[:1]])
        u = u_dense[::n_sub]
        if dense:
            u_before = u_rest[1:]
        else:
            u_dense = None
        pi = jnp.zeros((t_len, nq, npar))
        pi_xi = jnp.zeros((t_len, nxi, npar))
        theta = jnp.zeros((t_len, nu, npar))
        final = RolloutState(z_final[0], z_final[1], init.Pi, init.Pi_xi)
    # A padded sample (zero-length interval, same reference as the sample before) has the same
    # state as that sample; its outputs are copied from it rather than recomputed, so they are
    # equal bit for bit (a vectorised recomputation may round differently at another index).
    repeat = (intervals_s == 0) & jnp.all(ref[1:] == ref[:-1], axis=1)
    idx = jnp.arange(t_len)
    src = jax.lax.cummax(jnp.where(jnp.concatenate([jnp.zeros(1, bool), repeat]), 0, idx))
    u, theta = u[src], theta[src]
    if u_before is not None:
        u_before = u_before[src]
    if theta_before is not None:
        theta_before = theta_before[src]
    if u_dense is not None and t_len > 1:
        # substeps of padding (zero intervals after the end) repeat the last real substep, as
        # the samples do: their interpolant is not a motion, and a margin between neighbouring
        # substeps must not see it
        sample_pad = jnp.concatenate([jnp.zeros(1, bool), repeat])
        interval_pad = sample_pad[1:]
        j = jnp.arange(n_sub)[None, :]
        point_pad = jnp.where(j == 0, sample_pad[:-1, None], interval_pad[:, None])
        point_pad = jnp.concatenate([point_pad.reshape(-1), sample_pad[-1:]])
        dense_idx = jnp.arange(point_pad.shape[0])
        dense_src = jax.lax.cummax(jnp.where(point_pad, 0, dense_idx))
        u_dense = u_dense[dense_src]
        if theta_dense is not None:
            theta_dense = theta_dense[dense_src]
    return RolloutOutput(
        q=q, xi=xi, u=u, Pi=pi, Pi_xi=pi_xi, Theta=theta, final=final,
        q_dense=q_dense, Pi_dense=pi_dense, u_before=u_before, Theta_before=theta_before,
        u_dense=u_dense, Theta_dense=theta_dense,
    )  # fmt: skip


_STATIC = ("system", "n_sub", "with_sensitivity", "dense")
_rollout_jit = jax.jit(_rollout_single, static_argnames=_STATIC)


@partial(jax.jit, static_argnames=_STATIC)
def _batched_rollout_jit(
    system, n_sub, with_sensitivity, dense, ref, intervals_s, init, p_sched, gains, p_c
):
    fn = lambda r, dt, z0, ps, k: _rollout_single(
        system, n_sub, with_sensitivity, dense, r, dt, z0, ps, k, p_c
    )
    args = (ref, intervals_s, init, p_sched, gains)
    if ref.shape[0] == 1:
        # One trajectory: no vmap (batching the scan re-traces its body, doubling trace time)
        out = fn(*jax.tree_util.tree_map(lambda x: x[0], args))
        return jax.tree_util.tree_map(lambda x: x[None], out)
    return jax.vmap(fn)(*args)


def _check_init(
    system: ClosedLoopSystem, init: RolloutState, batch: tuple[int, ...]
) -> RolloutState:
    nq, nxi, npar = system.state_dim, system.controller_state_dim, system.param_dim
    expected = {"q": (nq,), "xi": (nxi,), "Pi": (nq, npar), "Pi_xi": (nxi, npar)}
    fields = {}
    for name, shape in expected.items():
        arr = jnp.asarray(getattr(init, name), dtype=jnp.float64)
        if arr.shape != batch + shape:
            raise ValueError(
                f"rollout: init.{name} has shape {arr.shape}, expected {batch + shape} "
                f"for system {system.name!r}"
            )
        fields[name] = arr
    return RolloutState(**fields)


def _as_float_array(value):
    """numpy float64 for host data (so checks and broadcasts cost no device dispatch), the
    jax array itself (as float64) for jax arrays and tracers."""
    if isinstance(value, jax.Array):
        return value.astype(jnp.float64)
    return np.asarray(value, dtype=np.float64)


def _broadcast(value, shape):
    return (np if isinstance(value, np.ndarray) else jnp).broadcast_to(value, shape)


def _normalise_inputs(system, ref, intervals_s, p, gains, p_c, batch):
    """Check shapes and fill defaults; p becomes a (batch..., T-1, np) schedule and gains
    (batch..., nk)."""
    require_float64("the closed-loop rollout")
    ref = _as_float_array(ref)
    intervals_s = _as_float_array(intervals_s)
    nb = len(batch)
    if ref.ndim != nb + 2 or ref.shape[-1] != REF_DIM or ref.shape[:nb] != batch:
        raise ValueError(f"rollout: ref must have shape {batch + ('T', REF_DIM)}, got {ref.shape}")
    t_len = ref.shape[nb]
    if t_len < 1:
        raise ValueError("rollout: ref needs at least one sample")
    if intervals_s.shape != batch + (t_len - 1,):
        raise ValueError(
            f"rollout: intervals_s must have shape {batch + (t_len - 1,)}, got {intervals_s.shape}"
        )
    if not isinstance(intervals_s, jax.core.Tracer) and not np.all(np.asarray(intervals_s) >= 0):
        raise ValueError("rollout: intervals_s must be >= 0 (zero-length intervals pad an edge)")
    npar = system.param_dim
    p = _as_float_array(system.nominal_params if p is None else p)
    if p.shape == (npar,) or p.shape == batch + (npar,):
        p = _broadcast(p[..., None, :], batch + (t_len - 1, npar))
    elif p.shape == (t_len - 1, npar):
        p = _broadcast(p, batch + (t_len - 1, npar))
    elif p.shape != batch + (t_len - 1, npar):
        raise ValueError(
            f"rollout: p must have shape ({npar},), {batch + (npar,)} or "
            f"{batch + (t_len - 1, npar)} (a per-interval schedule), got {p.shape}"
        )
    gains = _as_float_array(system.default_gains if gains is None else gains)
    nk = len(system.default_gains)
    if gains.shape == (nk,):
        gains = _broadcast(gains, batch + (nk,))
    elif gains.shape != batch + (nk,):
        raise ValueError(
            f"rollout: gains must have shape ({nk},) or {batch + (nk,)}, got {gains.shape}"
        )
    p_c = _as_float_array(system.nominal_params if p_c is None else p_c)
    if p_c.shape != (npar,):
        raise ValueError(f"rollout: p_c must have shape ({npar},), got {p_c.shape}")
    return ref, intervals_s, p, gains, p_c


def closed_loop_rollout(
    system: ClosedLoopSystem,
    ref: np.ndarray | jax.Array,
    intervals_s: np.ndarray | jax.Array,
    init: RolloutState,
    p: np.ndarray | jax.Array | None = None,
    gains: np.ndarray | jax.Array | None = None,
    p_c: np.ndarray | jax.Array | None = None,
    *,
    max_step_s: float = DEFAULT_MAX_STEP_S,
    with_sensitivity: bool = True,
    dense: bool = False,
    substeps: int | None = None,
) -> RolloutOutput:
    """Simulate the closed loop along a reference and, optionally, its sensitivity (eq. 3).

    ref (T, REF_DIM) reference samples; intervals_s (T-1,) [s] between them (0 = padding);
    init the carried RolloutState; p the true parameters (np,) or a per-interval schedule
    (T-1, np) (default p_c: the nominal run); gains (nk,) (default system.default_gains);
    p_c (np,) what the controller believes (default system.nominal_params).
    With a schedule, Pi is the sensitivity to a common shift of every interval's parameters.
    Each interval is integrated in ``substeps`` equal RK4 steps (default: enough that none is
    longer than max_step_s [s] in the longest interval, `substeps_per_interval`).
    Returns a RolloutOutput whose sample 0 is init.
    """
    ref, intervals_s, p_sched, gains, p_c = _normalise_inputs(
        system, ref, intervals_s, p, gains, p_c, ()
    )
    init = _check_init(system, init, ())
    return _rollout_jit(
        system,
        _substeps_for(intervals_s, max_step_s, substeps),
        bool(with_sensitivity),
        bool(dense),
        ref,
        intervals_s,
        init,
        p_sched,
        gains,
        p_c,
    )


def batched_closed_loop_rollout(
    system: ClosedLoopSystem,
    ref: np.ndarray | jax.Array,
    intervals_s: np.ndarray | jax.Array,
    init: RolloutState,
    p: np.ndarray | jax.Array | None = None,
    gains: np.ndarray | jax.Array | None = None,
    p_c: np.ndarray | jax.Array | None = None,
    *,
    max_step_s: float = DEFAULT_MAX_STEP_S,
    with_sensitivity: bool = True,
    dense: bool = False,
    substeps: int | None = None,
) -> RolloutOutput:
    """closed_loop_rollout for B trajectories of equal length in one vmapped, jitted call.

    ref (B, T, REF_DIM); intervals_s (B, T-1); init a RolloutState with a leading B axis;
    p None, (np,) shared, (B, np), (T-1, np) shared schedule, or (B, T-1, np); gains None,
    (nk,) shared or (B, nk). Every output has a leading B axis.
    """
    ref_arr = _as_float_array(ref)
    if ref_arr.ndim != 3:
        raise ValueError(
            f"batched rollout: ref must have shape (B, T, {REF_DIM}), got {ref_arr.shape}"
        )
    batch = (ref_arr.shape[0],)
    ref, intervals_s, p_sched, gains, p_c = _normalise_inputs(
        system, ref_arr, intervals_s, p, gains, p_c, batch
    )
    init = _check_init(system, init, batch)
    return _batched_rollout_jit(
        system,
        _substeps_for(intervals_s, max_step_s, substeps),
        bool(with_sensitivity),
        bool(dense),
        ref,
        intervals_s,
        init,
        p_sched,
        gains,
        p_c,
    )


def stack_rollout_states(states: list[RolloutState]) -> RolloutState:
    """Stack RolloutStates (e.g. parents' final states) into one with a leading batch axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)


def pad_reference(
    ref: np.ndarray, intervals_s: np.ndarray, length: int
) -> tuple[np.ndarray, np.ndarray]:
    """Pad (T, REF_DIM) samples and (T-1,) intervals to `length` samples by repeating the last
    sample with zero-length intervals (the rollout's outputs there repeat the last real sample)."""
    ref = np.asarray(ref, dtype=float)
    intervals_s = np.asarray(intervals_s, dtype=float)
    t_len = ref.shape[0]
    if length < t_len:
        raise ValueError(f"pad_reference: cannot pad {t_len} samples down to {length}")
    extra = length - t_len
    ref_p = np.concatenate([ref, np.repeat(ref[-1:], extra, axis=0)], axis=0)
    dt_p = np.concatenate([intervals_s, np.zeros(extra)])
    return ref_p, dt_p


#: Intervals per time chunk of ``parameter_batch_rollout`` (2.5 s at 0.05 s). The chunks are
#: carried state to state, so one compiled program serves a trajectory of any length (the
#: verdict pads plans to 100 k samples: 99 intervals in two chunks, one interval of padding).
PARAMETER_BATCH_CHUNK_INTERVALS = 50
#: Group sizes of the runs of ``parameter_batch_rollout`` (``run_groups``): any number of
#: runs needs at most these seven programs. Larger groups run faster per run (docs/results.md,
#: "Two reviews of the session of 2026-12-20 (late)").
PARAMETER_BATCH_RUN_BUCKETS = (8, 16, 32, 64, 128, 256, 512)


def run_groups(n_runs: int) -> list[int]:
    """Group sizes (from PARAMETER_BATCH_RUN_BUCKETS, largest first) that fly ``n_runs`` runs:
    the smallest bucket holding the rest when it pads at most a quarter of it, else the
    largest bucket not above the rest (30 -> [32]; 200 -> [256]; 300 -> [256, 32, 16]). Only
    the last group is padded."""
    sizes, rest = [], int(n_runs)
    while rest > 0:
        fits = [b for b in PARAMETER_BATCH_RUN_BUCKETS if b >= rest]
        if fits and (fits[0] - rest) * 4 <= fits[0] or rest < PARAMETER_BATCH_RUN_BUCKETS[0]:
            sizes.append(fits[0])
            break
        size = max(b for b in PARAMETER_BATCH_RUN_BUCKETS if b <= rest)
        sizes.append(size)
        rest -= size
    return sizes or [PARAMETER_BATCH_RUN_BUCKETS[0]]


@partial(jax.jit, static_argnames=_STATIC)
def _parameter_batch_jit(
    system, n_sub, with_sensitivity, dense, ref, intervals_s, init, p_sched, gains, p_c
):
    # init carries a leading run axis (each run's state at the chunk's first sample)
    fn = lambda z0, ps: _rollout_single(
        system, n_sub, with_sensitivity, dense, ref, intervals_s, z0, ps, gains, p_c
    )
    return jax.vmap(fn)(init, p_sched)


def _join_chunks(
    pieces: list[RolloutOutput], t_len: int, n_dense: int | None, xp=np
) -> RolloutOutput:
    """One RolloutOutput (leading run axis) from consecutive chunks' outputs: each chunk after
    the first starts on the previous chunk's last sample (the same state; its u and Theta are
    the next chunk's, its u_before the previous chunk's), kept once; the joined arrays
    are cut to t_len samples and n_dense substeps (the padding at the end). xp: numpy for host
    arrays (no small device programs for the slices), jax.numpy under a trace."""

    def join(values, length, boundary_from_next=True):
        # A boundary sample is in both chunks with the same state; its output u (Theta) is the
        # next chunk's (the interval after it), its u_before the previous chunk's.
        if values[0] is None:
            return None
        if boundary_from_next:
            parts = [v[:, :-1] for v in values[:-1]] + [values[-1]]
        else:
            parts = [values[0]] + [v[:, 1:] for v in values[1:]]
        return xp.concatenate(parts, axis=1)[:, :length]

    field = lambda name: [getattr(p, name) for p in pieces]
    return RolloutOutput(
        q=join(field("q"), t_len),
        xi=join(field("xi"), t_len),
        u=join(field("u"), t_len),
        Pi=join(field("Pi"), t_len),
        Pi_xi=join(field("Pi_xi"), t_len),
        Theta=join(field("Theta"), t_len),
        final=pieces[-1].final,
        q_dense=join(field("q_dense"), n_dense),
        Pi_dense=join(field("Pi_dense"), n_dense),
        u_before=join(field("u_before"), t_len, boundary_from_next=False),
        Theta_before=join(field("Theta_before"), t_len, boundary_from_next=False),
        u_dense=join(field("u_dense"), n_dense),
        Theta_dense=join(field("Theta_dense"), n_dense),
    )


def parameter_batch_rollout(
    system: ClosedLoopSystem,
    ref: np.ndarray | jax.Array,
    intervals_s: np.ndarray | jax.Array,
    init: RolloutState,
    params: np.ndarray | jax.Array,
    gains: np.ndarray | jax.Array | None = None,
    p_c: np.ndarray | jax.Array | None = None,
    *,
    max_step_s: float = DEFAULT_MAX_STEP_S,
    with_sensitivity: bool = False,
    dense: bool = False,
    chunk_intervals: int = PARAMETER_BATCH_CHUNK_INTERVALS,
    run_group: int | None = None,
    substeps: int | None = None,
) -> RolloutOutput:
    """One reference flown with N true-parameter vectors in one vmapped call per time chunk
    (Monte Carlo, particles). params (N, np) or per-interval schedules (N, T-1, np); every
    output has a leading N axis. max_step_s and substeps as in closed_loop_rollout.

    The trajectory is flown in chunks of ``chunk_intervals`` intervals, each starting from the
    runs' states at the end of the one before (the last chunk padded with zero-length
    intervals, which are exact identities), so every trajectory length runs the same compiled
    program; the outputs equal one rollout over the whole trajectory (tests/test_sensitivity.py).
    The runs are flown in groups of ``run_group`` runs (default: ``run_groups``; the last group
    padded), so any number of runs needs few programs too."""
    ref, intervals_s, _, gains, p_c = _normalise_inputs(
        system, ref, intervals_s, None, gains, p_c, ()
    )
    if int(chunk_intervals) != chunk_intervals or chunk_intervals < 1:
        raise ValueError(
            f"parameter batch: chunk_intervals must be a positive integer, got {chunk_intervals!r}"
        )
    chunk = int(chunk_intervals)
    if run_group is not None and (int(run_group) != run_group or run_group < 1):
        raise ValueError(
            f"parameter batch: run_group must be a positive integer, got {run_group!r}"
        )
    params = _as_float_array(params)
    npar, t_len = system.param_dim, ref.shape[0]
    if params.ndim == 2 and params.shape[1] == npar:
        params = _broadcast(params[:, None, :], (params.shape[0], t_len - 1, npar))
    elif params.ndim != 3 or params.shape[1:] != (t_len - 1, npar):
        raise ValueError(
            f"parameter batch: params must have shape (N, {npar}) or (N, {t_len - 1}, {npar}), "
            f"got {params.shape}"
        )
    init = _check_init(system, init, ())
    n_runs = params.shape[0]
    if run_group is None:
        sizes = run_groups(n_runs)
    else:
        sizes = [int(run_group)] * max(1, -(-n_runs // int(run_group)))
    n_sub = _substeps_for(intervals_s, max_step_s, substeps)
    n_chunks = max(1, -(-(t_len - 1) // chunk))
    padded = n_chunks * chunk + 1
    # Host inputs are padded, sliced and joined in numpy (each eager jax slice or concatenate
    # of a new shape would compile a program of its own); under a trace in jax.numpy.
    leaves = (ref, intervals_s, params, gains, p_c, *jax.tree_util.tree_leaves(init))
    traced = any(isinstance(x, jax.core.Tracer) for x in leaves)
    xp = jnp if traced else np
    if not traced:
        ref, intervals_s, params = (np.asarray(x) for x in (ref, intervals_s, params))
        init = jax.tree_util.tree_map(np.asarray, init)
    ref_p = xp.concatenate([ref, xp.repeat(ref[-1:], padded - t_len, axis=0)])
    dt_p = xp.concatenate([intervals_s, xp.zeros(padded - t_len, dtype=intervals_s.dtype)])
    if t_len > 1:
        last = params[:, -1:]
        params_p = xp.concatenate([params, xp.repeat(last, padded - t_len, axis=1)], axis=1)
    else:  # no interval to repeat: the padding flies the controller's parameters (dt = 0)
        params_p = xp.broadcast_to(p_c, (n_runs, padded - 1, npar))
    if n_runs == 0:  # no run: fly one group of the controller's parameters, return none of it
        params_p = xp.broadcast_to(p_c, (1,) + tuple(params_p.shape[1:]))
    extra_runs = sum(sizes) - max(n_runs, 1)
    params_p = xp.concatenate([params_p, xp.repeat(params_p[-1:], extra_runs, axis=0)])
    n_dense = (t_len - 1) * n_sub + 1 if dense else None
    groups = []
    for g, group in enumerate(sizes):
        first = sum(sizes[:g])
        runs = slice(first, first + group)
        state = jax.tree_util.tree_map(lambda x, n=group: xp.broadcast_to(x, (n,) + x.shape), init)
        pieces = []
        for k in range(n_chunks):
            rows = slice(k * chunk, k * chunk + chunk + 1)
            steps = slice(k * chunk, k * chunk + chunk)
            out = _parameter_batch_jit(
                system,
                n_sub,
                bool(with_sensitivity),
                bool(dense),
                ref_p[rows],
                dt_p[steps],
                state,
                params_p[runs, steps],
                gains,
                p_c,
            )
            if not traced:
                out = jax.device_get(out)
            pieces.append(out)
            state = out.final
        groups.append(_join_chunks(pieces, t_len, n_dense, xp))
    if len(groups) == 1:
        joined = groups[0]
    else:
        joined = jax.tree_util.tree_map(lambda *a: xp.concatenate(a, axis=0), *groups)
    return jax.tree_util.tree_map(lambda a: a[:n_runs], joined)
