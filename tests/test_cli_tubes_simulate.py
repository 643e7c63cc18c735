"""`sensiplan tubes` and `sensiplan simulate` (issue 2 item 7, issue 3 item 5), run in-process.

Every command's files are checked against a direct call of the library on the same inputs.
Trajectories are 1 s long (21 samples) and Monte Carlo runs few, to stay fast.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.cli import main
from sensiplan.trajectory import DesiredTrajectory
from sensiplan.trajectory_io import (
    ORIENTATION_RADIUS_COLUMNS,
    read_desired_trajectory,
    read_tubes_csv,
    tubes_csv_columns,
    write_desired_trajectory,
)

# All tests of this module run in one pytest-xdist worker (`make test` uses --dist loadgroup), so
# its module fixtures are built and its jitted functions traced once, not once per worker.
pytestmark = pytest.mark.xdist_group("cli_tubes_simulate")

RUNS = 4
SEED = 7


def _short_manoeuvre(start: np.ndarray, travel: np.ndarray, duration_s: float = 1.0,
                     yaw_turn_rad: float = 0.2) -> DesiredTrajectory:
    """Minimum-jerk move of ``travel`` [m] from ``start`` [m] with exact derivatives."""
    t = np.arange(0.0, duration_s + 1e-9, 0.05)
    s = t / duration_s
    shape = [10 * s**3 - 15 * s**4 + 6 * s**5,
             (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s,
             (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2,
             (60 - 360 * s + 360 * s**2) / duration_s**3,
             (-360 + 720 * s) / duration_s**4]
    return DesiredTrajectory(
        t_s=t,
        position=start[None, :] + shape[0][:, None] * travel[None, :],
        velocity=shape[1][:, None] * travel[None, :],
        acceleration=shape[2][:, None] * travel[None, :],
        jerk=shape[3][:, None] * travel[None, :],
        yaw=yaw_turn_rad * shape[0],
        yaw_rate=yaw_turn_rad * shape[1],
        yaw_acceleration=yaw_turn_rad * shape[2],
        snap=shape[4][:, None] * travel[None, :],
    )


@pytest.fixture(scope="module")
def trajectory_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2 s move inside the window scene's room, on the start side of the wall (within the
    steering bounds: the default yaw-only feed-forward tracks it to a few cm)."""
    path = tmp_path_factory.mktemp("traj") / "move.csv"
    write_desired_trajectory(path, _short_manoeuvre(np.array([-2.0, -1.0, 1.5]),
                                                    np.array([0.6, 0.3, -0.2]), duration_s=2.0))
    return path


@pytest.fixture(scope="module")
def system():
    from sensiplan.cli.common import quadrotor_system

    return quadrotor_system()  # the object the commands use: jitted code is shared


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_tubes_writes_documented_columns_equal_to_library(
    trajectory_csv: Path, system, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sensiplan.sensitivity.tubes import compute_tubes

    out = tmp_path / "tubes.csv"
    png = tmp_path / "tubes.png"
    code, stdout, stderr = _run(["tubes", trajectory_csv, "--out", out, "--plot", png,
                                 "--method", "box", "--seed", "3"], capsys)
    assert code == 0, stderr
    assert "max position radius" in stdout and "admissible" in stdout
    header = out.read_text().splitlines()[0].split(",")
    # exact tubes carry the orientation radii, as plan's tubes.csv (a review found them missing)
    assert header == [*tubes_csv_columns(), *ORIENTATION_RADIUS_COLUMNS]
    assert header[:25] == (
        "t,x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz,u1,u2,u3,u4,r_x,r_y,r_z,r_u1,r_u2,r_u3,r_u4"
    ).split(",")
    table = read_tubes_csv(out)
    direct = compute_tubes(system, read_desired_trajectory(trajectory_csv), method="box")
    assert_close(table.t_s, direct.t_s, rtol=1e-15, what="t")
    assert_close(table.q, direct.q, rtol=1e-12, atol=1e-15, what="nominal state")
    assert_close(table.u, direct.u, rtol=1e-12, what="nominal input")
    assert_close(table.r_q, direct.r_q, rtol=1e-12, atol=1e-18, what="state radii")
    assert_close(table.r_u, direct.r_u, rtol=1e-12, atol=1e-15, what="input radii")
    assert_close(table.r_rot, direct.r_rot, rtol=1e-12, atol=1e-18, what="orientation radii")
    assert table.r_q[-1, :3].max() > 0.0, "a moving robot with uncertain mass has a tube"
    meta = json.loads(out.with_suffix(".meta.json").read_text())
    assert meta["seed"] == 3 and meta["parameters"]["method"] == "box"
    assert_close(meta["parameters"]["gains"], system.default_gains, what="recorded gains")
    assert_close(meta["parameters"]["delta_p"], system.delta_p, what="recorded delta_p")
    assert "sensiplan" in meta["versions"] and "jax" in meta["versions"]
    assert meta["parameters"]["trajectory_sha256"] == hashlib.sha256(
        trajectory_csv.read_bytes()).hexdigest()
    assert meta["summary"]["max_position_radius_norm_m"] == pytest.approx(
        np.linalg.norm(direct.r_q[:, :3], axis=1).max(), rel=1e-12)
    tracking = np.linalg.norm(direct.q[:, :3] - read_desired_trajectory(trajectory_csv).position,
                              axis=1).max()
    assert meta["summary"]["nominal_tracking_error_max_m"] == pytest.approx(tracking, rel=1e-12)
    assert 0.0 < tracking < 0.01  # the default (lee) feed-forward on this minimum-jerk move
    assert f"nominal tracking error: max |x - x_d| {1e3 * tracking:.3f} mm" in stdout
    assert "reference interpolant" not in stdout  # the file has jerk and snap
    assert png.stat().st_size > 20_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_tubes_gain_and_delta_p_overrides_reach_the_computation(
    trajectory_csv: Path, system, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sensiplan.sensitivity.tubes import compute_tubes

    gains = np.asarray(system.default_gains, dtype=float) * 1.3
    delta_p = np.asarray(system.delta_p, dtype=float) * np.array([2.0, 0.5, 0.5, 1.0, 1.0, 3.0])
    out = tmp_path / "tubes.csv"
    code, _, stderr = _run(["tubes", trajectory_csv, "--out", out,
                            "--gains", ",".join(repr(float(g)) for g in gains),
                            "--delta-p", *[repr(float(d)) for d in delta_p]], capsys)
    assert code == 0, stderr
    table = read_tubes_csv(out)
    direct = compute_tubes(system, read_desired_trajectory(trajectory_csv), gains=gains,
                           delta_p=delta_p, method="ellipsoid")
    default = compute_tubes(system, read_desired_trajectory(trajectory_csv))
    assert_close(table.r_q, direct.r_q, rtol=1e-12, atol=1e-18, what="overridden radii")
    assert_close(table.u, direct.u, rtol=1e-12, what="inputs with overridden gains")
    assert not np.allclose(table.r_q[:, :3], default.r_q[:, :3], rtol=1e-3), (
        "the overrides must change the tubes")


@pytest.mark.parametrize(
    ("option", "values", "expected"),
    [
        ("--gains", ["1,2,3"], "--gains: expected 12 numbers"),
        ("--gains", ["20,20,25,9,9,12,4.6,4.6,0.8,0.5,0.5,0.08,1"], "expected 12 numbers"),
        ("--gains", ["20,20,25,9,9,12,4.6,4.6,0.8,0.5,0.5,fast"], "value 12 ('fast') is not a"),
        ("--gains", ["20,20,25,9,9,12,4.6,4.6,0.8,0.5,0.5,0"], "value 12 ('0') must be > 0"),
        ("--delta-p", ["0.07,0.03,0.03,0.0015,0.0015"], "--delta-p: expected 6 numbers"),
        ("--delta-p", ["0.07,0.03,0.03,0.0015,0.0015,nan"], "value 6 ('nan') is not finite"),
        ("--delta-p=-0.07,0.03,0.03,0.0015,0.0015,0.0007", [], "value 1 ('-0.07') must be >= 0"),
        # without "=": argparse took the comma list for an unknown option ("expected at least
        # one argument"); the CLI attaches it to the option before parsing
        ("--delta-p", ["-0.07,0.03,0.03,0.0015,0.0015,0.0007"], "value 1 ('-0.07') must be >="),
        ("--delta-p", ["-1e-3", "0.03", "0.03", "0.0015", "0.0015", "0.0007"],
         "value 1 ('-1e-3') must be >= 0"),
    ],
)
def test_bad_gains_and_delta_p_are_refused_cleanly(
    trajectory_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    option: str, values: list[str], expected: str,
) -> None:
    out = tmp_path / "tubes.csv"
    code, stdout, stderr = _run(["tubes", trajectory_csv, "--out", out, option, *values], capsys)
    assert code == 2
    assert expected in stderr and stderr.startswith("sensiplan tubes: error:"), stderr
    assert "Traceback" not in stderr and not out.exists()


def test_missing_jerk_and_snap_are_taken_from_the_interpolant_and_said_once(
    trajectory_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A file without jx..jz / sx..sz: tubes and simulate print one line saying so, and the
    values used are the interpolant's (exact here: the minimum-jerk move is a quintic)."""
    full = read_desired_trajectory(trajectory_csv)
    lines = trajectory_csv.read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, name in enumerate(header) if name not in ("jx", "jy", "jz", "sx", "sy", "sz")]
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(",".join(line.split(",")[i] for i in keep) for line in lines)
                    + "\n")
    derived = read_desired_trajectory(bare)
    assert_close(derived.jerk, full.jerk, rtol=1e-8, atol=1e-8, what="derived jerk")
    assert_close(derived.snap, full.snap, rtol=1e-6, atol=1e-6, what="derived snap")
    for command in (["tubes", bare, "--out", tmp_path / "t.csv"],
                    ["simulate", bare, "--runs", RUNS, "--out", tmp_path / "r.npz"]):
        code, stdout, stderr = _run(command, capsys)
        assert code == 0, stderr
        notes = [line for line in stdout.splitlines() if "reference interpolant" in line]
        assert len(notes) == 1, stdout
        assert "no jx,jy,jz or sx,sy,sz columns" in notes[0]
        assert "jerk and snap from the reference interpolant" in notes[0]


def test_malformed_trajectory_is_refused_with_row_and_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = ["t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az"]
    lines += [f"{0.05 * i:.2f}" + ",0" * 11 for i in range(4)]
    lines[3] = lines[3].replace("0.10,0,0", "0.10,0,oops", 1)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    for command in (["tubes", bad, "--out", tmp_path / "t.csv"],
                    ["simulate", bad, "--runs", "2", "--out", tmp_path / "r.npz"]):
        code, _, stderr = _run(command, capsys)
        assert code == 2
        assert f"{bad}: row 4, column 'y': 'oops' is not a number" in stderr, stderr
        assert "Traceback" not in stderr


def test_diverging_closed_loop_is_refused_without_writing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Desired free fall: no thrust direction, the controller's attitude is undefined. 2 s (41
    # samples), the length of the move the other tests use: the same compiled rollout.
    n = 41
    acceleration = np.zeros((n, 3))
    acceleration[:, 2] = -9.81
    fall = DesiredTrajectory(
        t_s=np.arange(n) * 0.05, position=np.tile([0.0, 0.0, 1.0], (n, 1)),
        velocity=np.zeros((n, 3)), acceleration=acceleration, jerk=np.zeros((n, 3)),
        yaw=np.zeros(n), yaw_rate=np.zeros(n), yaw_acceleration=np.zeros(n))
    path = tmp_path / "fall.csv"
    write_desired_trajectory(path, fall)
    out = tmp_path / "t.csv"
    code, _, stderr = _run(["tubes", path, "--out", out], capsys)
    assert code == 2 and "the closed loop diverged" in stderr and not out.exists(), stderr


def test_gru_tubes_compare_column_by_column_with_exact(
    trajectory_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """--tubes gru (shipped model) writes the same TUBES.csv columns as exact (minus the radii
    it does not predict): identical simulated states, radii and inputs close to exact.

    The shipped GRU was trained on the default closed loop (full Lee feed-forward,
    "quadrotor-lee-ff"); a system with another feed-forward refuses it."""
    from sensiplan.cli import tubes as tubes_command
    from sensiplan.dynamics.quadrotor import make_quadrotor_system
    from sensiplan.trajectory_io import read_tubes_csv

    exact_out, gru_out = tmp_path / "exact.csv", tmp_path / "gru.csv"
    assert _run(["tubes", trajectory_csv, "--out", exact_out], capsys)[0] == 0
    code, _, stderr = _run(["tubes", trajectory_csv, "--out", gru_out, "--tubes", "gru"], capsys)
    assert code == 0, stderr
    exact, gru = read_tubes_csv(exact_out), read_tubes_csv(gru_out)
    assert_close(gru.q, exact.q, rtol=0, atol=1e-12, what="nominal states come from simulation")
    norm = lambda r: np.linalg.norm(r[:, :3], axis=1)  # noqa: E731
    assert np.abs(norm(gru.r_q) - norm(exact.r_q)).mean() < 2e-3  # [m]
    assert np.abs(gru.u - exact.u).max() < 0.1 * np.abs(exact.u).max()
    assert np.all(np.isnan(gru.r_q[:, 3:]))  # not predicted: the columns are absent
    code, _, stderr = _run(["tubes", trajectory_csv, "--out", tmp_path / "x.csv", "--tubes",
                            "gru", "--model", tmp_path / "nowhere"], capsys)
    assert code == 2 and "nowhere" in stderr
    monkeypatch.setattr(tubes_command, "quadrotor_system",
                        lambda: make_quadrotor_system(feedforward="yaw"))
    code, _, stderr = _run(["tubes", trajectory_csv, "--out", tmp_path / "refused.csv",
                            "--tubes", "gru"], capsys)
    assert code == 2 and "'system'" in stderr and "'quadrotor'" in stderr, stderr


def test_simulate_writes_documented_arrays_equal_to_library(
    trajectory_csv: Path, system, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sensiplan.sensitivity.montecarlo import monte_carlo_rollouts, sample_parameters

    out = tmp_path / "runs.npz"
    code, stdout, stderr = _run(["simulate", trajectory_csv, "--runs", RUNS, "--seed", SEED,
                                 "--sampling", "ellipsoid", "--out", out], capsys)
    assert code == 0, stderr
    traj = read_desired_trajectory(trajectory_csv)
    num_samples = traj.num_samples
    with np.load(out) as runs:
        assert runs["t"].shape == (num_samples,)
        assert runs["p"].shape == (RUNS, 6)
        assert runs["position"].shape == (RUNS, num_samples, 3)
        assert runs["nominal_position"].shape == (num_samples, 3)
        assert runs["states"].shape == (RUNS, num_samples, 13)
        assert runs["inputs"].shape == (RUNS, num_samples, 4)
        params = sample_parameters(system, RUNS, SEED, "ellipsoid")
        assert_close(runs["p"], params, rtol=1e-15, what="drawn parameters")
        states, inputs = monte_carlo_rollouts(system, traj, np.asarray(params))
        assert_close(runs["states"], states, rtol=1e-12, atol=1e-15, what="states")
        assert_close(runs["inputs"], inputs, rtol=1e-12, what="inputs")
        assert_close(runs["position"], np.asarray(states)[:, :, :3], rtol=1e-12, what="pos")
        nominal, _ = monte_carlo_rollouts(system, traj, np.asarray(system.nominal_params)[None])
        assert_close(runs["nominal_position"], np.asarray(nominal)[0, :, :3], rtol=1e-12,
                     what="nominal position")
        assert_close(runs["nominal_position"], traj.position, atol=0.05,
                     what="nominal run tracks the desired path")
        # The draws differ from p_c, inside the ellipsoid.
        scaled = (runs["p"] - system.nominal_params) / system.delta_p
        assert np.all(np.sum(scaled**2, axis=1) <= 1.0 + 1e-12)
        assert np.abs(runs["position"] - runs["nominal_position"][None]).max() > 0.0
        meta = json.loads(str(runs["metadata"]))
        assert list(runs["state_names"][:3]) == ["x", "y", "z"]
    assert meta["seed"] == SEED and meta["parameters"]["sampling"] == "ellipsoid"
    assert meta["parameters"]["runs"] == RUNS and "numpy" in meta["versions"]


def test_simulate_with_scene_writes_the_verdict_of_a_direct_call(
    trajectory_csv: Path, system, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sensiplan.evaluation.verdict import monte_carlo_verdict
    from sensiplan.scenes import load_scene

    report = tmp_path / "verdict" / "verdict.json"
    code, stdout, stderr = _run(["simulate", trajectory_csv, "--scene", "window", "--runs",
                                 RUNS, "--seed", SEED, "--sampling", "box", "--report",
                                 report], capsys)
    assert code == 0, stderr
    assert "success rate" in stdout and "minimum clearance" in stdout
    written = json.loads(report.read_text())
    assert 0.0 <= written["success_rate"] <= 1.0
    scene = load_scene("window")
    direct = monte_carlo_verdict(
        system, scene, read_desired_trajectory(trajectory_csv), runs=RUNS, seed=SEED,
        sampling="box",
        gains=np.asarray(system.default_gains if scene.gains is None else scene.gains),
        delta_p=np.asarray(system.delta_p if scene.delta_p is None else scene.delta_p),
    ).to_dict()
    assert written["success_rate"] == direct["success_rate"]
    for key in ("runs", "successes", "collisions", "saturated_runs", "saturated_samples",
                "seed", "sampling"):
        assert written[key] == direct[key], key
    assert written["min_clearance_m"] == pytest.approx(direct["min_clearance_m"], rel=1e-12)
    assert written["metadata"]["seed"] == SEED and "jax" in written["metadata"]["versions"]
    # the scene's content, as plan and benchmark record it (a review found only its name)
    from sensiplan.scenes import load_scene, scene_digest

    assert written["metadata"]["parameters"]["scene_sha256"] == scene_digest(load_scene("window"))
    assert not list(report.parent.glob(".*.tmp")), "no temp file left behind"


def test_simulate_with_an_event_scene_saves_the_runs_its_verdict_judged(
    system, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A review found the saved runs flown without the scene's events while the printed
    verdict had them: now RUNS.npz holds the verdict's runs (its kept positions at the
    samples, computed by monte_carlo_verdict itself, to RK4's error), and the event makes them
    sag."""
    from sensiplan.evaluation.verdict import monte_carlo_verdict
    from sensiplan.scenes import load_scene

    scene_path = Path(__file__).parent / "scenes" / "event_window.toml"
    hover = tmp_path / "hover.csv"
    t = np.arange(0.0, 3.0 + 1e-9, 0.05)
    rows = np.zeros((len(t), 12))
    rows[:, 0], rows[:, 1], rows[:, 3] = t, -1.5, 1.2
    np.savetxt(hover, rows, delimiter=",", header="t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az",
               comments="")  # fmt: skip
    out = tmp_path / "runs.npz"
    code, _, stderr = _run(["simulate", hover, "--scene", scene_path, "--runs", "4",
                            "--seed", "2", "--out", out], capsys)  # fmt: skip
    assert code == 0, stderr
    scene = load_scene(scene_path)
    verdict = monte_carlo_verdict(system, scene, read_desired_trajectory(hover), runs=4, seed=2,
                                  keep_positions=True)  # fmt: skip
    with np.load(out) as runs:
        assert runs["event_samples"].tolist() == [10] == list(verdict.event_samples)
        # equal up to RK4's error: 0.01 s steps here, the verdict's 0.0025 s
        assert_close(runs["position"], verdict.sample_positions, rtol=0, atol=1e-6,
                     what="saved runs = the verdict's")  # fmt: skip
        sag = runs["nominal_position"][0, 2] - runs["nominal_position"][-1, 2]
        assert 0.02 < sag < 0.05, sag  # +0.1 kg: 3.9 cm static sag under Kx = 25 N/m
        at_samples = runs["position"]
    # with --output-step the same runs (events included) at every 0.01 s step
    fine = tmp_path / "fine.npz"
    code, _, stderr = _run(["simulate", hover, "--scene", scene_path, "--runs", "4",
                            "--seed", "2", "--output-step", "0.01", "--out", fine], capsys)
    assert code == 0, stderr
    with np.load(fine) as runs:
        assert runs["event_samples"].tolist() == [10]
        assert_close(runs["position"][:, ::5], at_samples, rtol=0, atol=1e-6,
                     what="the same runs between the samples")  # fmt: skip


def test_simulate_output_step_gives_the_same_runs_finer_with_attitude(
    trajectory_csv: Path, system, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    coarse, fine = tmp_path / "coarse.npz", tmp_path / "fine.npz"
    common = ["--runs", RUNS, "--seed", SEED]
    assert _run(["simulate", trajectory_csv, *common, "--out", coarse], capsys)[0] == 0
    code, _, stderr = _run(["simulate", trajectory_csv, *common, "--out", fine,
                            "--output-step", "0.005", "--scene", "window"], capsys)
    assert code == 0, stderr
    traj = read_desired_trajectory(trajectory_csv)
    with np.load(coarse) as a, np.load(fine) as b:
        # Same draws whatever the output step and with or without a verdict.
        assert np.array_equal(a["p"], b["p"])
        n = traj.num_samples
        assert b["t"].shape == ((n - 1) * 10 + 1,)
        assert_close(b["t"][::10], traj.t_s, atol=1e-12, what="every 10th row is a sample")
        assert b["states"].shape == (RUNS, (n - 1) * 10 + 1, 13)
        assert b["inputs"].shape == (RUNS, n, 4)
        # 5 ms RK4 steps against 10 ms: the same runs to integration accuracy.
        assert_close(b["position"][:, ::10], a["position"], atol=1e-6, what="fine vs coarse")
        # attitude: the unit quaternion (w, x, y, z) of the body pose, w >= 0.
        for arrays in (a, b):
            att = arrays["attitude"]
            assert att.shape == arrays["position"].shape[:2] + (4,)
            assert_close(np.linalg.norm(att, axis=-1), 1.0, atol=1e-12, what="unit")
            assert np.all(att[..., 0] >= 0)
            quat = arrays["states"][..., 6:10]
            quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
            quat = np.where(quat[..., :1] < 0, -quat, quat)
            assert_close(att, quat, atol=1e-12, what="attitude = the state's quaternion")
    for step, expected in (("0.03", "does not divide"), ("-1", "positive")):
        code, _, stderr = _run(["simulate", trajectory_csv, *common, "--out", fine,
                                "--output-step", step], capsys)
        assert code == 2 and expected in stderr and "Traceback" not in stderr, stderr


def test_simulate_refuses_incomplete_or_bad_requests(
    trajectory_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = [
        (["--runs", "2"], "nothing to do"),
        (["--runs", "2", "--out", tmp_path / "r.npz", "--report", tmp_path / "v.json"],
         "--report needs --scene"),
        (["--runs", "2", "--scene", "no_such_scene_anywhere"], "no_such_scene_anywhere"),
        (["--runs", "2", "--out", tmp_path / "r.txt"], "must end in .npz"),
        (["--runs", "2", "--out", tmp_path / "r.npz", "--gains", "1", "2"],
         "--gains: expected 12 numbers"),
    ]
    for extra, expected in cases:
        code, _, stderr = _run(["simulate", trajectory_csv, *extra], capsys)
        assert code == 2, (extra, stderr)
        assert expected in stderr and "Traceback" not in stderr, stderr
    assert not (tmp_path / "r.npz").exists()
    with pytest.raises(SystemExit) as info:  # argparse refuses a run count below 1
        main(["simulate", str(trajectory_csv), "--runs", "0", "--out", str(tmp_path / "r.npz")])
    assert info.value.code == 2
    assert "must be at least 1" in capsys.readouterr().err


def test_plot_tubes_marks_inputs_outside_bounds(tmp_path: Path) -> None:
    from sensiplan.plots.tubes import plot_tubes, tube_magnification
    from sensiplan.trajectory_io import TubeTable

    rng = np.random.default_rng(0)
    n = 30
    t = np.arange(n) * 0.05
    q = np.zeros((n, 13))
    q[:, 0] = np.linspace(0.0, 2.0, n)
    q[:, 6] = 1.0
    r_q = np.full((n, 13), 0.004)
    u = 19_500.0 + rng.uniform(-100, 100, size=(n, 4))
    r_u = np.full((n, 4), 800.0)  # u + r_u > 20000 everywhere
    path = plot_tubes(TubeTable(t, q, u, r_q, r_u), tmp_path / "sub" / "tubes.png",
                      input_min=np.zeros(4), input_max=np.full(4, 20_000.0))
    assert path.read_bytes()[:4] == b"\x89PNG"
    # 4 mm radii on a 2 m path: magnified to about 4 % of the extent, by a 1-2-5 factor.
    assert tube_magnification(q[:, :3], r_q[:, :3]) == 20.0
    assert tube_magnification(q[:, :3], np.zeros((n, 3))) == 1.0


def test_tubes_warns_when_the_nominal_inputs_themselves_leave_the_bounds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A climb at 40 m/s^2 needs 23,491 (rad/s)^2 per rotor against the 20,000 the rotors give:
    the real closed loop saturates, so the tubes (a linearisation of the unsaturated one) do not
    bound it, and `tubes` says so; a feasible manoeuvre gets no such line."""
    t = np.arange(0.0, 0.5 + 1e-9, 0.05)
    rows = np.zeros((len(t), 12))
    rows[:, 0], rows[:, 3], rows[:, 7], rows[:, 11] = t, 1.0 + 20.0 * t**2, 40.0 * t, 40.0
    climb = tmp_path / "climb.csv"
    np.savetxt(climb, rows, delimiter=",", header="t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az",
               comments="")  # fmt: skip
    code, stdout, stderr = _run(["tubes", climb, "--out", tmp_path / "t.csv"], capsys)
    assert code == 0, stderr
    assert ("warning: the nominal inputs themselves leave the admissible range at 11 samples"
            in stdout), stdout  # fmt: skip
    meta = json.loads((tmp_path / "t.meta.json").read_text())
    assert meta["summary"]["nominal_samples_outside_input_bounds"] == 11
    maneuver = Path(__file__).parent.parent / "examples" / "maneuver.csv"
    code, stdout, _ = _run(["tubes", maneuver, "--out", tmp_path / "m.csv"], capsys)
    assert code == 0 and "nominal inputs themselves" not in stdout


def test_tubes_summary_checks_the_inputs_at_every_substep(system) -> None:
    """The interpolant's snap jumps at samples and so does u: on examples/maneuver.csv the
    lowest u - r_u lies between samples, under the lowest at the samples. A lower input bound
    between the two is crossed only there: the summary says so, at the sample that ends the
    interval (a review saw `tubes` check one side of each sample only)."""
    from sensiplan.cli.tubes import summarize_tubes
    from sensiplan.sensitivity.tubes import compute_tubes, tube_radii

    traj = read_desired_trajectory(Path(__file__).parent.parent / "examples" / "maneuver.csv")
    tubes = compute_tubes(system, traj, dense_inputs=True)
    n = tubes.substeps
    assert n == 5 and tubes.u_dense.shape == ((len(traj.t_s) - 1) * n + 1, 4)
    assert_close(tubes.u_dense[::n], tubes.u, rtol=1e-12, what="u at the samples")
    assert_close(tubes.r_u_dense[::n], tubes.r_u, rtol=1e-12, what="r_u at the samples")
    low_dense = (tubes.u_dense - tubes.r_u_dense).min(axis=1)
    low_samples = (tubes.u - tubes.r_u).min()
    assert low_dense.min() < low_samples - 1.0, (low_dense.min(), low_samples)
    worst = int(np.argmin(low_dense))
    assert worst % n != 0  # between samples
    bound = 0.5 * (low_dense.min() + low_samples)
    u_min, u_max = np.full(4, bound), np.full(4, 20_000.0)
    summary = summarize_tubes(tubes, u_min, u_max)
    assert summary["inputs_checked_at"] == "every RK4 substep and both sides of every sample"
    assert not summary["inputs_within_bounds"]
    crossed = np.flatnonzero(low_dense < bound)
    assert summary["samples_outside_input_bounds"] == len(set(-(-crossed // n)))
    assert summary["input_tube_range"][0] == pytest.approx(low_dense.min(), rel=1e-12)
    at_samples = summarize_tubes(dataclasses.replace(tubes, u_dense=None, r_u_dense=None,
                                                     substeps=None, u_before=None,
                                                     r_u_before=None), u_min, u_max)
    # the side before each sample: the interval ending there, where u jumps with the snap
    assert tubes.u_before.shape == tubes.u.shape
    assert_close(tubes.u_before[0], tubes.u[0], rtol=1e-12, what="row 0 has no side before")
    rotors = (np.zeros(4), np.full(4, 20_000.0))
    assert summarize_tubes(tubes, *rotors)["inputs_within_bounds"]
    lowered = tubes.u_before.copy()
    lowered[5, 2] = -1.0  # only the side before sample 5 below the bound
    before = summarize_tubes(dataclasses.replace(tubes, u_before=lowered), *rotors)
    assert not before["inputs_within_bounds"] and before["samples_outside_input_bounds"] == 1
    assert before["nominal_samples_outside_input_bounds"] == 1
    assert at_samples["inputs_checked_at"] == "the samples" and at_samples["inputs_within_bounds"]
    # the dense radii are eq. 4 of the dense Theta, as at the samples
    plain = compute_tubes(system, traj)
    assert plain.u_dense is None
    assert_close(plain.r_u, tube_radii(tubes.Theta, system.delta_p), rtol=1e-12, what="r_u")


def test_the_verdict_summary_names_exits_divergence_and_margin_only_failures(capsys) -> None:
    """The printed verdict counts every way a run fails, and says how many failed runs are
    clear of the obstacles at the checked steps (a review read "collisions: 0 runs" for a
    verdict of 8 workspace exits)."""
    from sensiplan.cli.simulate import _print_verdict

    _print_verdict("s", {"success_rate": 0.5, "successes": 2, "runs": 4, "collisions": 1,
                         "workspace_exits": 1, "diverged": 0, "min_clearance_m": -0.01,
                         "saturated_runs": 0, "saturated_samples": 0,
                         "first_collision_time_s": [None, 0.4, 1.2, None],
                         "run_min_clearance_m": [0.05, 0.002, -0.01, 0.04]})  # fmt: skip
    out = capsys.readouterr().out
    assert "success rate 50.0 % (2/4 runs without collision, inside the workspace and " in out
    assert "collisions: 1 runs (1 failed runs are clear of every obstacle at the checked steps" \
        in out
    assert "workspace exits: 1 runs; diverged: 0 runs; minimum clearance -10.0 mm" in out
