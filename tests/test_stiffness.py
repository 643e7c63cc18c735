"""The RK4 step follows the closed loop's fastest mode (sensitivity/stiffness.py): stiff gains
get a smaller step instead of diverging tubes, and gains too stiff to plan with are refused."""

from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import one_line, run_cli

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.dynamics.double_integrator import (
    DOUBLE_INTEGRATOR_GAINS,
    DOUBLE_INTEGRATOR_NOMINAL_PARAMS,
    make_double_integrator_system,
)
from sensiplan.dynamics.system import REF_DIM
from sensiplan.planners import EstimatorContext
from sensiplan.planners.estimators import PLANNING_MAX_STEP_S
from sensiplan.scenes import load_scene
from sensiplan.sensitivity import closed_loop_rollout, initial_rollout_state
from sensiplan.sensitivity.stiffness import STEP_FACTOR, fastest_mode_rate, stable_step_s
from sensiplan.trajectory import DesiredTrajectory


def _pid_matrix(gains: np.ndarray) -> np.ndarray:
    """The double integrator's closed loop [x, v, xi] at the nominal parameters, by hand."""
    kp, kd, ki = gains
    m, c = DOUBLE_INTEGRATOR_NOMINAL_PARAMS
    return np.array([[0.0, 1.0, 0.0], [-kp, -kd - c / m, ki], [-1.0, 0.0, 0.0]])


def test_fastest_mode_of_the_pid_loop_is_its_matrix_eigenvalue() -> None:
    system = make_double_integrator_system()
    for gains in (DOUBLE_INTEGRATOR_GAINS, np.array([400.0, 300.0, 10.0])):
        expected = np.max(np.abs(np.linalg.eigvals(_pid_matrix(gains))))
        got = fastest_mode_rate(system, np.zeros(3), 0.0, gains)
        assert got == pytest.approx(expected, rel=1e-10)


def test_fastest_mode_of_the_quadrotor_matches_finite_differences() -> None:
    system = make_quadrotor_system()
    gains = np.array(system.default_gains, float)
    ref = np.zeros(REF_DIM)
    ref[0:3] = [0.5, -0.2, 1.0]
    p_c = np.asarray(system.nominal_params)
    q0, _ = system.initial_state(ref, p_c)

    @jax.jit
    def rhs(q):
        return system.dynamics(q, system.controller_output(np.zeros(0), q, ref, p_c, gains), p_c)

    q0 = np.asarray(q0)
    h = 1e-6
    jac = np.stack([(np.asarray(rhs(q0 + h * e)) - np.asarray(rhs(q0 - h * e))) / (2 * h)
                    for e in np.eye(len(q0))], axis=1)  # fmt: skip
    expected = np.max(np.abs(np.linalg.eigvals(jac)))
    got = fastest_mode_rate(system, ref[0:3], 0.0, gains)
    assert got == pytest.approx(expected, rel=1e-5)
    # the default gains keep the planners' step (h |lambda| = 0.44 at 0.025 s)
    assert stable_step_s(got) > PLANNING_MAX_STEP_S
    context = EstimatorContext.from_scene(load_scene("window"), system=system)
    assert context.max_step_s == PLANNING_MAX_STEP_S


def test_a_stiff_loop_diverges_at_the_fixed_step_and_not_at_the_chosen_one() -> None:
    # Kd = 300 1/s: fastest mode ~299 1/s, h |lambda| = 7.5 at 0.025 s (RK4 is stable to ~2.8)
    system = make_double_integrator_system()
    gains = np.array([400.0, 300.0, 10.0])
    rate = fastest_mode_rate(system, np.zeros(3), 0.0, gains)
    step = stable_step_s(rate)
    assert step == pytest.approx(STEP_FACTOR / rate) and step < PLANNING_MAX_STEP_S / 5
    t = np.arange(41) * 0.05
    s = 0.5 * (1 - np.cos(np.pi * t / t[-1]))
    traj = DesiredTrajectory(
        t_s=t, position=np.stack([s, 0 * s, 0 * s], 1),
        velocity=np.stack([0.5 * np.pi / t[-1] * np.sin(np.pi * t / t[-1]), 0 * s, 0 * s], 1),
        acceleration=np.zeros((41, 3)), jerk=np.zeros((41, 3)), yaw=np.zeros(41),
        yaw_rate=np.zeros(41), yaw_acceleration=np.zeros(41),
    )  # fmt: skip
    ref, dt = traj.reference_samples(), traj.intervals_s()
    init = initial_rollout_state(system, ref[0])

    def pi_max(max_step_s: float) -> float:
        out = closed_loop_rollout(system, ref, dt, init, gains=gains, max_step_s=max_step_s,
                                  with_sensitivity=True)  # fmt: skip
        return float(np.max(np.abs(np.asarray(out.Pi))))

    fixed, chosen, fine = pi_max(PLANNING_MAX_STEP_S), pi_max(step), pi_max(step / 4)
    assert not fixed < 1e3, f"the fixed step blows up ({fixed})"
    assert chosen == pytest.approx(fine, rel=1e-2), (chosen, fine)


STIFF = """
name = "stiff"
[workspace]
min = [-2, -2, 0]
max = [2, 2, 2]
[start]
position = [-1, 0, 1]
[goal]
position = [1, 0, 1]
[overrides]
gains = [20, 20, 25, 9, 9, 12, 4.6, 4.6, 0.8, 200, 200, 8]
"""


def test_gains_too_stiff_to_plan_with_are_refused_in_one_line(tmp_path, capsys) -> None:
    (tmp_path / "stiff.toml").write_text(STIFF)
    code, out, err = run_cli(["plan", tmp_path / "stiff.toml", "--out", tmp_path / "o"], capsys)
    line = one_line(err)
    assert code == 2 and out == ""
    assert "stiff.toml: overrides.gains: the gains make the closed loop too stiff" in line
    assert "200.0" in line and not (tmp_path / "o").exists()


def test_input_bounds_the_hover_does_not_fit_are_refused(tmp_path, capsys) -> None:
    # the nominal hover needs 4626.5 (rad/s)^2 per rotor (m g / (4 k_f)); these bounds exclude it
    system = make_quadrotor_system()
    from sensiplan.sensitivity.stiffness import rest_inputs

    hover = rest_inputs(system, np.array([0.0, 0.0, 1.0]), 0.3, system.default_gains)
    mass = float(system.nominal_params[0])
    from sensiplan.dynamics.quadrotor import GRAVITY_M_S2, allocation_matrix

    thrust_per_unit = float(np.sum(np.asarray(allocation_matrix(np.zeros(2)))[0]))
    assert hover == pytest.approx(np.full(4, mass * GRAVITY_M_S2 / thrust_per_unit), rel=1e-9)
    for field, values in (("input_max", "[4000, 4000, 4000, 4000]"),
                          ("input_min", "[6000, 6000, 6000, 6000]")):  # fmt: skip
        text = STIFF.replace("gains = [20, 20, 25, 9, 9, 12, 4.6, 4.6, 0.8, 200, 200, 8]",
                             f"{field} = {values}")  # fmt: skip
        (tmp_path / "hover.toml").write_text(text)
        code, out, err = run_cli(["plan", tmp_path / "hover.toml", "--out", tmp_path / "o"],
                                 capsys)  # fmt: skip
        line = one_line(err)
        assert code == 2 and f"hover.toml: overrides.{field}: the robot at rest at the start " \
            "needs u1 = 4626.5" in line, line
        assert not (tmp_path / "o").exists()
    # squared rotor speeds cannot be negative: a lower bound below 0 would let the checks
    # accept inputs the robot cannot make
    text = STIFF.replace("gains = [20, 20, 25, 9, 9, 12, 4.6, 4.6, 0.8, 200, 200, 8]",
                         "input_min = [0, -1, 0, 0]")  # fmt: skip
    (tmp_path / "neg.toml").write_text(text)
    code, _, err = run_cli(["plan", tmp_path / "neg.toml", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "neg.toml: overrides.input_min: u2 = -1 is below the lowest input " \
        "the robot can produce (0)" in one_line(err)
    # an input_min above the default input_max (20000) was refused only through the hover
    text = STIFF.replace("gains = [20, 20, 25, 9, 9, 12, 4.6, 4.6, 0.8, 200, 200, 8]",
                         "input_min = [30000, 0, 0, 0]")  # fmt: skip
    (tmp_path / "crossed.toml").write_text(text)
    code, _, err = run_cli(["plan", tmp_path / "crossed.toml", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "crossed.toml: overrides.input_min: input_min must be below " \
        "input_max on every input, but u1 has [30000, 20000]" in one_line(err), err


def test_bounds_so_small_that_motions_take_hours_are_refused() -> None:
    import tomllib

    from sensiplan.scenes.scene import SceneError, scene_from_dict

    data = tomllib.loads(STIFF.replace("[overrides]\ngains = [20, 20, 25, 9, 9, 12, 4.6, 4.6, "
                                       "0.8, 200, 200, 8]\n", ""))  # fmt: skip
    scene_from_dict(data, "ok.toml")
    for field, value, text in (
        ("v_max", [1e-6, 1e-6, 1e-6, 1e-6], "bounds.v_max: crossing the workspace"),
        ("a_max", [1e-4, 1.5, 1.5, 0.25], "bounds.a_max: reaching v_max at a_max takes 5e+04 s"),
    ):
        with pytest.raises(SceneError) as info:
            scene_from_dict({**data, "bounds": {field: value}}, "slow.toml")
        assert f"slow.toml: {text}" in str(info.value), str(info.value)


def test_optimise_refuses_gains_its_fixed_steps_cannot_integrate(tmp_path, capsys) -> None:
    # K_Omega_xy = 5: 332 1/s at rest; A-Optim's candidates (up to 1.5x) and the catch runs
    # step 0.01 s (h |lambda| = 5 at 1.5x), where a rollout's sensitivity is NaN (a review)
    text = STIFF.replace("200, 200, 8]", "5, 5, 0.08]") + (
        "[[waypoints]]\nposition = [0, 0, 1]\naccuracy = true\n"
    )
    (tmp_path / "stiff.toml").write_text(text)
    code, out, err = run_cli(["optimise", tmp_path / "stiff.toml", "--out", tmp_path / "o"],
                             capsys)  # fmt: skip
    line = one_line(err)
    assert code == 2 and "stiff.toml: overrides.gains: optimise integrates A-Optim's" in line
    assert not (tmp_path / "o").exists()


def test_tubes_and_simulate_name_gains_too_stiff_for_their_rk4_step(tmp_path, capsys) -> None:
    """`tubes --gains` with K_x = 1e12 diverged and the message asked whether the trajectory was
    feasible (a fuzzing review): the gains are now refused by name, with the step they would
    need, before any output."""
    trajectory = Path(__file__).resolve().parent.parent / "examples" / "maneuver.csv"
    stiff = ["--gains", "20", "20", "25", "9", "9", "12", "4.6", "4.6", "0.8", "200", "200", "8"]
    code, _, err = run_cli(["tubes", trajectory, *stiff, "--out", tmp_path / "t.csv"], capsys)
    line = one_line(err)
    assert code == 2 and line.startswith("sensiplan tubes: error: --gains: the gains give the "
                                         "closed loop a mode of"), line
    rate = float(line.split("a mode of ")[1].split(" ")[0])
    system = make_quadrotor_system()
    gains = np.array([float(g) for g in stiff[1:]])
    from sensiplan.trajectory_io import read_desired_trajectory

    traj = read_desired_trajectory(trajectory)
    assert rate == pytest.approx(fastest_mode_rate(system, traj.position[0], float(traj.yaw[0]),
                                                   gains), rel=1e-3)
    assert f"give --max-step {2.5 / rate:.3g} s or less" in line
    code, _, err = run_cli(["simulate", trajectory, *stiff, "--runs", "2",
                            "--out", tmp_path / "r.npz"], capsys)
    assert code == 2 and "--gains: the gains give the closed loop a mode of" in one_line(err)
    assert not (tmp_path / "t.csv").exists() and not (tmp_path / "r.npz").exists()
