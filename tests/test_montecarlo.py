"""Monte Carlo sampling and runs against the tubes (issue 2)."""

import numpy as np
import pytest
from helpers import assert_close
from test_dynamics import MANOEUVRE, QUAD

from sensiplan.sensitivity import (
    closed_loop_rollout,
    compute_tubes,
    initial_rollout_state,
    monte_carlo_rollouts,
    sample_parameters,
)

RUNS = 64


def test_sample_parameters_box_is_seeded_and_uniform():
    a = sample_parameters(QUAD, 4000, seed=7, sampling="box")
    assert np.array_equal(a, sample_parameters(QUAD, 4000, seed=7, sampling="box"))
    assert not np.array_equal(a, sample_parameters(QUAD, 4000, seed=8, sampling="box"))
    unit = (a - QUAD.nominal_params) / QUAD.delta_p
    assert np.all(np.abs(unit) <= 1.0)
    # Uniform on [-1, 1]: mean 0 (sd 0.009), variance 1/3 (sd 0.0047) per parameter.
    assert np.all(np.abs(unit.mean(axis=0)) < 0.05)
    assert np.all(np.abs(unit.var(axis=0) - 1 / 3) < 0.025)
    # Corners are reached: each coordinate's extreme deciles are populated.
    assert np.all(np.mean(unit > 0.9, axis=0) > 0.03)


def test_sample_parameters_ellipsoid_is_uniform_inside():
    a = sample_parameters(QUAD, 4000, seed=3, sampling="ellipsoid")
    unit = (a - QUAD.nominal_params) / QUAD.delta_p
    radius = np.linalg.norm(unit, axis=1)
    assert np.all(radius <= 1.0 + 1e-12)
    # Uniform in a 6-ball: P(radius <= s) = s^6.
    for s in (0.7, 0.9):
        assert abs(np.mean(radius <= s) - s**6) < 0.03
    # Directions isotropic: each coordinate symmetric with E[x^2] = 1 / (np + 2).
    assert np.all(np.abs(unit.mean(axis=0)) < 0.03)
    assert np.all(np.abs((unit**2).mean(axis=0) - 1 / 8) < 0.01)


def test_sample_parameters_rejects_bad_arguments():
    with pytest.raises(ValueError, match="sampling"):
        sample_parameters(QUAD, 3, seed=0, sampling="gaussian")
    with pytest.raises(ValueError, match="delta_p"):
        sample_parameters(QUAD, 3, seed=0, delta_p=[1.0, 2.0])
    with pytest.raises(ValueError, match="n must"):
        sample_parameters(QUAD, -1, seed=0)


def test_monte_carlo_at_nominal_equals_nominal_rollout():
    params = np.repeat(QUAD.nominal_params[None], RUNS, axis=0)
    states, inputs = monte_carlo_rollouts(QUAD, MANOEUVRE, params)
    ref = MANOEUVRE.reference_samples()
    nominal = closed_loop_rollout(
        QUAD,
        ref,
        MANOEUVRE.intervals_s(),
        initial_rollout_state(QUAD, ref[0]),
        with_sensitivity=False,
    )
    assert states.shape == (RUNS, 81, 13) and inputs.shape == (RUNS, 81, 4)
    assert_close(states[5], nominal.q, rtol=1e-10, atol=1e-12)
    assert_close(inputs[-1], nominal.u, rtol=1e-10)


@pytest.mark.parametrize("sampling,method", [("ellipsoid", "ellipsoid"), ("box", "box")])
def test_monte_carlo_stays_inside_tubes(sampling, method):
    """Runs with p drawn in the ellipsoid (box) stay inside the ellipsoid (box-bound) tube at
    every sample, up to the linearisation error, measured directly as
    e = (q - q_n) - Pi (p - p_c) and printed. That error is shown to be second order (halving
    dp divides it by about 4; a wrong Pi would leave a first-order part), and the tube is
    shown to be tight (the runs reach most of its radius, so a too-large tube fails too)."""
    tubes = compute_tubes(QUAD, MANOEUVRE, method=method)
    half = RUNS // 2
    full = sample_parameters(QUAD, half, seed=11, sampling=sampling)
    params = np.concatenate([full, QUAD.nominal_params + 0.5 * (full - QUAD.nominal_params)])
    states, inputs = monte_carlo_rollouts(QUAD, MANOEUVRE, params)
    dp = params - QUAD.nominal_params
    for name, runs, nominal, sens, radii in (
        ("position", states[:, :, 0:3], tubes.q[:, 0:3], tubes.Pi[:, 0:3], tubes.r_q[:, 0:3]),
        (
            "orientation",
            states[:, :, 6:10],
            tubes.q[:, 6:10],
            tubes.Pi[:, 6:10],
            tubes.r_q[:, 6:10],
        ),
        ("input", inputs, tubes.u, tubes.Theta, tubes.r_u),
    ):
        deviation = runs - nominal[None]
        lin_err = np.abs(deviation - np.einsum("tij,nj->nti", sens, dp))
        err_full, err_half = lin_err[:half].max(), lin_err[half:].max()
        excess = np.max(np.abs(deviation[:half]) - radii[None])
        fill = np.max(np.abs(deviation[:half])) / radii.max()
        print(
            f"{sampling}/{method} {name}: max radius {radii.max():.3e}, linearisation error "
            f"{err_full:.2e} ({err_full / radii.max():.1%} of it; {err_half:.2e} at half dp), "
            f"largest excess over the tube {excess:.2e}, fill {fill:.2f}"
        )
        # The linearisation error is second order in dp: Pi is the right derivative ...
        assert err_half < 0.35 * err_full
        assert err_full < 0.25 * radii.max()
        # ... every run is inside the tube up to that measured tolerance ...
        assert excess <= err_full
        # ... and the tube is not loose: some run comes close to its edge.
        assert fill > 0.5
