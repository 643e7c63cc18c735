"""Library misuse refused with a message naming the argument (red-team review of the Python
API, session of 2026-12-21): before, each of these ran on with a broadcast, a NaN tube, a
timeout or a deep traceback."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from test_dynamics import QUAD

from sensiplan.planners import EstimatorContext, planner_parameters
from sensiplan.scenes import CollisionChecker, load_scene
from sensiplan.sensitivity import sample_parameters
from sensiplan.trajectory import DesiredTrajectory


def test_a_system_whose_sizes_disagree_with_its_names_is_refused():
    with pytest.raises(ValueError, match="default_gains has shape \\(11,\\), but gain_names "
                                         "names 12"):
        dataclasses.replace(QUAD, default_gains=QUAD.default_gains[:11])
    with pytest.raises(ValueError, match="delta_p has shape \\(5,\\)"):
        dataclasses.replace(QUAD, delta_p=QUAD.delta_p[:5])
    with pytest.raises(ValueError, match="state_groups\\['position'\\] has indices \\[13\\]"):
        dataclasses.replace(QUAD, state_groups={**QUAD.state_groups, "position": (0, 1, 13)})


def test_estimator_context_refuses_bad_boxes_gains_and_steps():
    scene = load_scene("window")
    context = EstimatorContext.from_scene(scene, system=QUAD)
    cases = [
        ({"delta_p": np.full(6, np.nan)}, "delta_p must be finite non-negative"),
        ({"delta_p": -QUAD.delta_p}, "delta_p must be finite non-negative"),
        ({"gains": QUAD.default_gains[:5]}, "gains must have shape \\(12,\\)"),
        ({"max_step_s": 0.0}, "max_step_s must be a positive number"),
        ({"input_max": np.full(3, 2e4)}, "input_max must have shape \\(4,\\)"),
        # a box that reaches a negative mass (nominal 1.113 kg)
        ({"delta_p": np.r_[1.2, QUAD.delta_p[1:]]}, "takes the true m to -0.087"),
    ]
    for change, message in cases:
        with pytest.raises(ValueError, match=message):
            dataclasses.replace(context, **change)
    # gains whose loop at rest is unstable: refused by name (a negative K_Omega planned until
    # the time limit before)
    unstable = QUAD.default_gains * np.r_[np.ones(9), -1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="the closed loop at rest at the start is unstable"):
        EstimatorContext.from_scene(scene, system=QUAD, gains=unstable)


def test_sample_parameters_refuses_an_unseeded_draw_and_an_unphysical_box():
    with pytest.raises(ValueError, match="seed must be an integer, got None"):
        sample_parameters(QUAD, 4, None)
    with pytest.raises(ValueError, match="reaches m = -0.087"):
        sample_parameters(QUAD, 4, 0, delta_p=np.r_[1.2, QUAD.delta_p[1:]])
    draws = sample_parameters(QUAD, 4, np.int64(3))
    assert draws.shape == (4, 6) and np.all(draws[:, 0] > 0)


def test_a_trajectory_with_a_non_finite_value_is_refused():
    t = np.arange(5) * 0.05
    zeros = np.zeros((5, 3))
    position = np.c_[t, t, np.ones(5)]
    position[2, 1] = np.nan
    with pytest.raises(ValueError, match="DesiredTrajectory.position must be finite, got "
                                         "\\[0.1, nan, 1.0\\] at sample 2"):
        DesiredTrajectory(t, position, zeros, zeros, zeros, np.zeros(5), np.zeros(5), np.zeros(5))


def test_the_collision_checker_refuses_negative_radii_and_skewed_rotations():
    checker = CollisionChecker(load_scene("window"), backend="coal")
    p, r = np.array([[-2.0, -1.0, 1.5]]), np.eye(3)[None]
    assert checker.collision_free(p, r, np.full((1, 3), 0.01))[0]
    with pytest.raises(ValueError, match="radii must be finite and >= 0, got -0.05"):
        checker.collision_free(p, r, np.full((1, 3), -0.05))
    with pytest.raises(ValueError, match="rotations must be orthonormal"):
        checker.collision_free(p, 1.1 * r)


def test_planner_parameters_refuses_a_name_no_planner_has():
    assert planner_parameters("rrt", seed=3).seed == 3
    # a field of another planner (a benchmark passes one set to all) is left out
    planner_parameters("rrt", convergence_iterations=50)
    with pytest.raises(ValueError, match="no planner has the parameter\\(s\\) sed"):
        planner_parameters("rrt", sed=3)


def test_loading_a_scene_without_configure_jax_prints_no_warning():
    code = "from sensiplan.scenes import load_scene; load_scene('window'); print('ok')"
    run = subprocess.run([sys.executable, "-W", "error", "-c", code], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0 and run.stdout.strip() == "ok" and run.stderr == "", run.stderr


def test_plan_warns_that_it_does_not_fly_through_waypoints_and_rings():
    from sensiplan.cli.plan import unflown_targets

    assert unflown_targets(load_scene("window")) is None
    rings = load_scene("rings")
    text = unflown_targets(rings)
    counts = f"{len(rings.waypoints)} waypoints and {len(rings.rings)} ring"
    assert text.startswith(f"the scene's {counts}"), text
    assert "`sensiplan optimise` (RA-SAMP) passes them" in text


def test_a_negative_number_after_a_flag_is_not_attached_to_it():
    from sensiplan.cli import _attach_negative_values, _value_options, build_parser

    options = _value_options(build_parser())
    assert "--delta-p" in options and "--test-set" not in options
    argv = ["dataset", "--test-set", "-1e3", "--delta-p", "-1e-3", "0.03"]
    assert _attach_negative_values(argv, options) == [
        "dataset", "--test-set", "-1e3", "--delta-p=-1e-3,0.03"]
