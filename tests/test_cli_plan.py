"""`sensiplan plan` and `sensiplan benchmark` (issue 4): refusals, outputs, failure, resume."""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import assert_close, one_line, run_cli

from sensiplan.cli import main
from sensiplan.planners.sampling import CLOSED_REASON
from sensiplan.scenes import load_scene, scene_digest
from sensiplan.scenes.scene import scene_from_dict

SCENES = Path(__file__).parent / "scenes"

OPEN_SCENE = """
name = "open-test"
[workspace]
min = [-1.6, -1.2, 0.0]
max = [1.6, 1.2, 2.2]
[start]
position = [-0.9, -0.3, 1.0]
[goal]
position = [0.9, 0.3, 1.1]
"""

BLOCKED_SCENE = (
    OPEN_SCENE.replace('"open-test"', '"blocked-test"')
    + """
[[obstacles]]
kind = "box"
name = "wall left of a 5 cm slit"
center = [0.0, -0.6125, 1.1]
half_extents = [0.05, 0.5875, 1.1]

[[obstacles]]
kind = "box"
name = "wall right of the slit"
center = [0.0, 0.6125, 1.1]
half_extents = [0.05, 0.5875, 1.1]
"""
)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_plan_refuses_unknown_planner(tmp_path, capsys) -> None:
    code = main(["plan", "window", "--planner", "a-star", "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "unknown planner 'a-star'" in err and "r-sarrt" in err


def test_plan_refuses_unreadable_scene(tmp_path, capsys) -> None:
    broken = _write(tmp_path, "broken.toml", "name = [unclosed")
    assert main(["plan", str(broken), "--out", str(tmp_path / "o")]) == 2
    assert "broken.toml" in capsys.readouterr().err
    assert main(["plan", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.toml" in capsys.readouterr().err


def test_plan_refuses_gru_without_model(tmp_path, capsys) -> None:
    empty = tmp_path / "no-model"
    empty.mkdir()
    assert main(["plan", "window", "--tubes", "gru", "--model", str(empty)]) == 2
    err = capsys.readouterr().err
    assert "--tubes gru needs a trained model" in err and "no-model" in err
    assert main(["plan", "window", "--tubes", "gru", "--model", str(tmp_path / "nope")]) == 2
    assert "needs a trained model" in capsys.readouterr().err
    assert main(["plan", "window", "--tubes", "kalman"]) == 2
    assert "unknown tube method" in capsys.readouterr().err


def test_plan_refuses_an_unknown_yaw_mode(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["plan", "window", "--yaw", "sideways", "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    assert "argument --yaw: invalid choice: 'sideways'" in capsys.readouterr().err


def test_plan_refuses_bad_jerk_bound(tmp_path, capsys) -> None:
    assert main(["plan", "window", "--jerk-max", "-3", "--out", str(tmp_path / "o")]) == 2
    assert "--jerk-max" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-0.01", "0.06", "nan"])
@pytest.mark.parametrize("command", ["plan", "benchmark"])
def test_bad_edge_check_step_is_refused_in_one_line(command, value, tmp_path, capsys) -> None:
    out = tmp_path / "o"
    assert main([command, "window", "--max-step", value, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--max-step" in err and "Traceback" not in err, err
    assert not out.exists(), "refused before any output is made"


def test_edge_check_step_defaults_to_the_planners_step_and_reaches_the_context() -> None:
    import argparse

    from sensiplan.cli.plan import build_context, edge_check_step
    from sensiplan.planners.estimators import PLANNING_MAX_STEP_S
    from sensiplan.scenes import load_scene

    args = argparse.Namespace(max_step_s=None, seed=0, tube_bound="ellipsoid", steering="snap",
                              randup_padding=0.0, tubes="exact", model=None)  # fmt: skip
    assert edge_check_step(args) is None  # chosen by EstimatorContext.from_scene
    assert build_context(load_scene("window"), args).max_step_s == PLANNING_MAX_STEP_S
    args.max_step_s = 0.01
    context = build_context(load_scene("window"), args)
    assert context.max_step_s == 0.01 and context.describe()["max_step_s"] == 0.01


def test_plan_writes_failed_status_on_impossible_scene(tmp_path, capsys) -> None:
    scene = _write(tmp_path, "blocked.toml", BLOCKED_SCENE)
    out = tmp_path / "out"
    (out).mkdir()
    # an earlier solved run's files: trajectory.csv as it recorded it, tubes.csv rewritten
    # since (e.g. by another run), plan.png never recorded
    (out / "trajectory.csv").write_text("stale")
    (out / "tubes.csv").write_text("fresh")
    (out / "plan.png").write_text("not ours")
    recorded = {name: hashlib.sha256(text.encode()).hexdigest()
                for name, text in (("trajectory.csv", "stale"), ("tubes.csv", "old tubes"))}
    (out / "result.json").write_text(json.dumps({"status": "exact_solution", "files": recorded}))
    code = main(
        ["plan", str(scene), "--planner", "rrt", "--max-iterations", "30", "--out", str(out)]
    )
    assert code == 1
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "timeout"
    assert "iteration limit of 30" in result["reason"]
    assert result["verdict"] is None and result["iterations"] == 30
    assert result["seed"] == 0 and "versions" in result and result["parameters"]["planner"] == "rrt"
    assert not (out / "trajectory.csv").exists(), "an earlier run's unchanged output is removed"
    assert (out / "tubes.csv").read_text() == "fresh" and (out / "plan.png").exists()
    assert result["files"] == {}
    assert sorted(p.name for p in out.iterdir()) == ["plan.png", "result.json", "tubes.csv"]
    printed = capsys.readouterr().out
    assert "no trajectory" in printed
    assert result["stats"]["sampler"]["guide_found"] is False
    assert "guide search found no free path for the robot box" in printed  # the wall's hint
    # and said before planning, not only after the limit (a review waited 60 s for it)
    assert any("the guide search found no free path" in w for w in result["warnings"])
    assert not any("one exists at yaw" in w for w in result["warnings"]), "closed at every yaw"
    assert any("at any yaw it tries" in w for w in result["warnings"])


def test_plan_says_at_once_that_a_caged_goal_is_unreachable(tmp_path, capsys) -> None:
    """`caged_goal`: the goal hovers in a closed cage. `plan` warns before planning, the
    planner stops before its first iteration with status infeasible (exit 1), and the summary
    says why; with the 5 cm slit of BLOCKED_SCENE (narrower than the robot, wider than the
    proof's voxel cube) nothing is proven and the planner searches until its limit (the test
    above)."""
    out = tmp_path / "out"
    code, printed, err = run_cli(["plan", str(SCENES / "caged_goal.toml"), "--out", str(out),
                                  "--time-limit", "60"], capsys)  # fmt: skip
    assert code == 1
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "infeasible" and result["iterations"] == 0
    assert result["reason"] == CLOSED_REASON
    assert result["planning_time_s"] < 1.0 and result["verdict"] is None
    assert result["stats"]["sampler"]["proven_closed"] is True
    assert any(w.startswith(CLOSED_REASON) for w in result["warnings"])
    assert "the start or the goal is enclosed" in err and "stops at once" in err
    assert "no trajectory (infeasible: no path exists for the robot box" in printed


def test_plan_names_the_yaw_an_opening_needs_when_the_yaw_mode_holds_another(
    tmp_path, capsys
) -> None:
    """`rotated_wall` in goal mode (start and goal at yaw 0): no guide at yaw 0, but free
    mode's search finds one at the wall's yaw, -30 deg; the warning names it and the option
    that plans through it (a review's user got only "an opening may be too small")."""
    scene = Path(__file__).parent / "scenes" / "rotated_wall.toml"
    out = tmp_path / "out"
    code = main(["plan", str(scene), "--planner", "rrt", "--yaw", "goal", "--max-iterations",
                 "3", "--out", str(out)])
    assert code == 1
    warnings = json.loads((out / "result.json").read_text())["warnings"]
    named = [w for w in warnings if "the guide search found no free path" in w]
    assert len(named) == 1 and "free mode's search finds one at yaw -30.0 deg" in named[0]
    assert "--yaw free plans through it" in named[0]
    printed = capsys.readouterr()
    assert "finds one at yaw -30.0 deg" in printed.err
    # and the summary line after the limit says it too (a review found only generic advice)
    assert ("but free mode's search found one at yaw -30.0 deg: --yaw free plans through it."
            in printed.out)


def test_the_default_goal_mode_gives_way_to_free_mode_where_only_a_turn_passes(
    tmp_path, capsys
) -> None:
    """`rotated_wall` with no yaw mode chosen (neither --yaw nor the scene's [planning]): the
    default goal mode finds no guide at yaw 0, free mode's search finds one at -30 deg, so the
    plan is made in free mode, says so, and records it (a review's user spent 60 s on a rotated
    hole in goal mode); r-sarrt then plans through the wall robustly."""
    text = (Path(__file__).parent / "scenes" / "rotated_wall.toml").read_text()
    assert '[planning]\nyaw = "free"\n' in text
    scene = tmp_path / "rotated_wall.toml"
    scene.write_text(text.replace('[planning]\nyaw = "free"\n', ""))
    out = tmp_path / "out"
    code = main(["plan", str(scene), "--mc-runs", "10", "--time-limit", "60",
                 "--out", str(out)])
    result = json.loads((out / "result.json").read_text())
    switched = [w for w in result["warnings"] if "planning with --yaw free" in w]
    assert len(switched) == 1 and "one at yaw -30.0 deg" in switched[0], result["warnings"]
    assert result["parameters"]["yaw"] == "free"
    assert code == 0 and result["verdict"]["success_rate"] == 1.0
    # the verdict's time is its own field and in the summary
    assert 0.0 < result["verification_time_s"] < result["total_time_s"]
    printed = capsys.readouterr()
    assert "planning with --yaw free (pass --yaw goal to keep the goal mode)" in printed.err
    assert f"{result['verification_time_s']:.1f} s of verification)" in printed.out


def _plan_with_and_without_a_mode(scene: Path, tmp_path: Path) -> list[tuple[str, list]]:
    """(yaw mode recorded, warnings) of two 2-iteration rrt plans of ``scene``: with no yaw
    mode chosen (which must become free) and with --yaw goal (which must stay)."""
    out = []
    for extra, mode in (([], "free"), (["--yaw", "goal"], "goal")):
        folder = tmp_path / f"out-{mode}"
        main(["plan", str(scene), "--planner", "rrt", "--max-iterations", "2", *extra,
              "--out", str(folder)])
        result = json.loads((folder / "result.json").read_text())
        assert result["parameters"]["yaw"] == mode
        out.append((mode, result["warnings"]))
    return out


def test_the_default_mode_also_gives_way_where_free_mode_plans_a_yaw_per_passage(
    tmp_path, capsys
) -> None:
    """Two walls yawed 0 and 45 deg with 0.56 m openings (3 cm per side at each wall's own yaw):
    no one yaw passes both, so free mode's single-yaw search finds nothing and its yaw per
    passage does (a review: `plan` had kept the default goal mode and said free mode found
    none). With no yaw mode chosen, `plan` switches; with --yaw goal it keeps goal mode and
    names free mode's passage plan."""
    def wall(x, yaw_deg, half=0.28, side=3.5):
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        along = lambda d: [x - s * d, c * d]  # noqa: E731
        turn = {"yaw_pitch_roll_deg": [yaw_deg, 0.0, 0.0]}
        return [*({"kind": "box", "center": along(sign * (half + side / 2)) + [1.25],
                   "half_extents": [0.1, side / 2, 1.25], **turn} for sign in (1, -1)),
                {"kind": "box", "center": [x, 0.0, 0.4], "half_extents": [0.1, half, 0.4],
                 **turn},
                {"kind": "box", "center": [x, 0.0, 1.875], "half_extents": [0.1, half, 0.625],
                 **turn}]

    lines = ['name = "walls_0_45"', "[workspace]", "min = [-4.0, -2.0, 0.0]",
             "max = [4.0, 2.0, 2.5]", "[start]", "position = [-3.2, -0.9, 1.05]", "[goal]",
             "position = [3.3, 0.9, 1.1]"]
    for box in wall(-1.8, 0.0) + wall(1.8, 45.0):
        lines += ["[[obstacles]]", 'kind = "box"'] + [f"{k} = {v}" for k, v in box.items()
                                                      if k != "kind"]
    scene = tmp_path / "walls.toml"
    scene.write_text("\n".join(lines).replace("'", '"') + "\n")
    for mode, warnings in _plan_with_and_without_a_mode(scene, tmp_path):
        said = [w for w in warnings if "with a yaw per passage" in w]
        assert len(said) == 1, warnings
        assert ("planning with --yaw free" in said[0]) == (mode == "free")
    assert "found one with a yaw per passage: --yaw free plans through it" in (
        capsys.readouterr().out)


def _turned_hatch(tmp_path: Path, goal_yaw_deg: float = 0.0) -> Path:
    """A 0.62 m hatch turned 7 deg in a slab (6 cm per side at yaw 7, 3.1 cm at yaw 0), the
    start at yaw 0 below it, the goal above at ``goal_yaw_deg``."""
    c, s_ = math.cos(math.radians(7.0)), math.sin(math.radians(7.0))
    lines = ['name = "turned_hatch"', "[workspace]", "min = [-1.5, -1.5, 0.0]",
             "max = [1.5, 1.5, 3.2]", "[start]", "position = [-0.9, -0.8, 0.7]", "[goal]",
             "position = [0.9, 0.8, 2.6]", f"yaw_deg = {goal_yaw_deg}"]
    # four slab pieces around the hatch, in the frame turned by 7 deg (u along the hatch)
    for (u, v), (hu, hv) in (((-1.41, 0.0), (1.1, 2.5)), ((1.41, 0.0), (1.1, 2.5)),
                             ((0.0, -1.41), (0.31, 1.1)), ((0.0, 1.41), (0.31, 1.1))):
        lines += ["[[obstacles]]", 'kind = "box"', f"center = [{c * u - s_ * v:.4f}, "
                  f"{s_ * u + c * v:.4f}, 1.6]", f"half_extents = [{hu}, {hv}, 0.1]",
                  "yaw_pitch_roll_deg = [7.0, 0.0, 0.0]"]
    scene = tmp_path / "hatch.toml"
    scene.write_text("\n".join(lines) + "\n")
    return scene


def test_the_default_mode_gives_way_inside_its_own_turn(tmp_path, capsys) -> None:
    """The turned hatch with a goal yaw of 60 deg: the hatch's 7 deg lies inside goal mode's
    turn, which need not hold it there (its yaws are the turn's every 22.5 deg, placed or
    spread; a review's apartment turned 30 deg, with a turn from 0 to 90 deg done before its
    first door, timed out on every seed), so with no yaw mode chosen `plan` compares the
    rooms here too and plans in free mode; a chosen goal mode stays."""
    scene = _turned_hatch(tmp_path, goal_yaw_deg=60.0)
    for mode, warnings in _plan_with_and_without_a_mode(scene, tmp_path):
        said = [w for w in warnings if "free mode's" in w and "planning with --yaw free" in w]
        assert len(said) == (mode == "free"), warnings
    assert "Planned with --yaw free: the default goal mode's guide path leaves" in (
        capsys.readouterr().out)
    # ... but not where goal mode has room enough (6 cm or more) for a turn it plans well:
    # `rotated_corridor_turn` (an L corridor turned 20 deg, the start and goal yaws square to
    # its legs): goal mode 7.0 cm, free mode 9.1 cm; goal mode planned it in 0.14-0.21 s, free
    # mode in 2.7-22 s with 128-135 deg of yaw travel for the 90 deg turn
    folder = tmp_path / "corridor"
    main(["plan", str(SCENES / "rotated_corridor_turn.toml"), "--planner", "rrt",
          "--max-iterations", "2", "--out", str(folder)])  # fmt: skip
    result = json.loads((folder / "result.json").read_text())
    assert result["parameters"]["yaw"] == "goal", result["warnings"]
    assert not any("planning with --yaw free" in w for w in result["warnings"])


def test_the_default_mode_gives_way_where_free_mode_has_more_room(tmp_path, capsys) -> None:
    """A 0.62 m hatch turned 7 deg in a slab (6 cm per side at yaw 7, 3.1 cm at yaw 0):
    goal mode's guide at yaw 0 exists but leaves less room than the hover tube; with no yaw mode
    chosen `plan` compares it with free mode's and plans in free mode (a review's hatch at 8 deg
    timed out at 60 s in goal mode and planned in 0.08 s with --yaw free); a chosen mode stays."""
    scene = _turned_hatch(tmp_path)
    for mode, warnings in _plan_with_and_without_a_mode(scene, tmp_path):
        said = [w for w in warnings if "free mode's" in w and "cm at yaw 7.0" in w]
        assert len(said) == (mode == "free"), warnings
    printed = capsys.readouterr()
    assert "planning with --yaw free (pass --yaw goal to keep the goal mode)" in printed.err
    assert "Planned with --yaw free: the default goal mode's guide path leaves" in printed.out


def test_the_default_mode_gives_way_where_a_gap_is_square_to_no_axis(tmp_path, capsys) -> None:
    """tests/scenes/pillar_window.toml (a review): start and goal yaw 0, no rotated obstacle,
    and the gap between a pillar and a window's corner leaves the box at yaw 0 3.8 cm (the
    default goal mode timed out at 30 s on seeds 0 and 1). With no yaw mode chosen `plan`
    compares the rooms also where goal mode holds one yaw and plans in free mode, whose guide
    holds the box at 22.5 deg there: solved, robust in every Monte Carlo run,
    within 45 deg of yaw 0 throughout; a chosen goal mode stays, and when it times out the
    summary names free mode's room (a review's slot had read "widen the opening" alone)."""
    for mode, warnings in _plan_with_and_without_a_mode(SCENES / "pillar_window.toml", tmp_path):
        said = [w for w in warnings if "free mode's 7.4 cm with a yaw per passage" in w]
        assert len(said) == 1, warnings
        assert ("planning with --yaw free" in said[0]) == (mode == "free")
        assert ("--yaw free may plan it" in said[0]) == (mode == "goal")
    out = tmp_path / "solved"
    assert main(["plan", str(SCENES / "pillar_window.toml"), "--seed", "1", "--max-iterations",
                 "150", "--mc-runs", "10", "--out", str(out)]) == 0  # fmt: skip
    result = json.loads((out / "result.json").read_text())
    assert result["parameters"]["yaw"] == "free" and result["verdict"]["success_rate"] == 1.0
    yaw = np.degrees(np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1, usecols=4))
    assert np.max(np.abs(yaw)) <= 45.0 and np.ptp(yaw) > 10.0  # it turned, not too far
    assert "Planned with --yaw free" in capsys.readouterr().out


def test_plan_warns_when_the_goal_at_rest_is_not_robust(tmp_path, capsys) -> None:
    # The goal's box top 1 cm under the ceiling: nominally valid, but the mass uncertainty
    # moves the hovering robot by more than that, so its tube leaves the workspace.
    ceiling = OPEN_SCENE.replace("position = [0.9, 0.3, 1.1]", "position = [0.9, 0.3, 2.15]")
    scene = _write(tmp_path, "ceiling.toml", ceiling)
    out = tmp_path / "out"
    code = main(["plan", str(scene), "--max-iterations", "3", "--out", str(out)])
    assert code == 1
    err = capsys.readouterr().err
    assert "warning: the goal held at rest for 2 s fails the exact robust check" in err
    result = json.loads((out / "result.json").read_text())
    assert len(result["warnings"]) == 1 and "goal held at rest" in result["warnings"][0]
    # Planning with learned tubes, the exact check still tests the goal (it did not before).
    code = main(["plan", str(scene), "--tubes", "gru", "--max-iterations", "3", "--out", str(out)])
    assert code == 1
    assert "warning: the goal held at rest for 2 s fails the exact robust check" in \
        capsys.readouterr().err
    # Lowered by 10 cm the goal passes and no warning is given.
    lower = OPEN_SCENE.replace("position = [0.9, 0.3, 1.1]", "position = [0.9, 0.3, 2.05]")
    scene = _write(tmp_path, "lower.toml", lower)
    main(["plan", str(scene), "--max-iterations", "3", "--mc-runs", "2", "--out", str(out)])
    assert "warning" not in capsys.readouterr().err
    assert json.loads((out / "result.json").read_text())["warnings"] == []


def test_the_goal_check_holds_only_a_goal_at_rest(tmp_path) -> None:
    # A moving goal is not held: the check would start the robot at the goal's speed under a
    # reference at rest and fail on the inputs, a false warning. An open room's goal at rest
    # passes, and the same goal 1 cm under the ceiling fails.
    from sensiplan.cli.plan import goal_hover_failure
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import EstimatorContext, PlanningProblem, make_estimator
    from sensiplan.scenes import load_scene

    system = make_quadrotor_system()
    for goal, expected in (("[0.9, 0.3, 1.1]\nvelocity = [2.0, 0.0, 0.0]", None),
                           ("[0.9, 0.3, 1.1]", None), ("[0.9, 0.3, 2.15]", "collision")):
        text = OPEN_SCENE.replace("[0.9, 0.3, 1.1]", goal)
        scene = load_scene(_write(tmp_path, "goal.toml", text))
        exact = make_estimator("exact", EstimatorContext.from_scene(scene, system=system))
        assert goal_hover_failure(exact, PlanningProblem.from_scene(scene).goal) == expected


def test_plan_solves_and_writes_outputs(tmp_path, capsys) -> None:
    scene = _write(tmp_path, "open.toml", OPEN_SCENE)
    out = tmp_path / "out"
    code = main(
        [
            "plan",
            str(scene),
            "--planner",
            "r-sarrt",
            "--mc-runs",
            "3",
            "--seed",
            "2",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "exact_solution"
    captured = capsys.readouterr()
    # the open scene's direct goal connection solves it before any iteration; a review read
    # "0 iterations" as "no planning happened"
    assert result["iterations"] == 0 and "before any iteration" in captured.out
    assert result["verdict"]["runs"] == 3 and 0.0 <= result["verdict"]["success_rate"] <= 1.0
    assert result["duration_s"] > 0 and result["tree_size"] >= 2 and result["seed"] == 2
    assert result["parameters"]["estimator"] == "exact"
    from sensiplan.planners.estimators import PLANNING_MAX_STEP_S

    assert result["parameters"]["estimator_context"]["max_step_s"] == PLANNING_MAX_STEP_S
    assert result["parameters"]["steering_bounds"]["j_max"][:3] == [15.0, 15.0, 15.0]
    # issue 11 defaults: yaw from start to goal, guided sampling (recorded in result.json)
    assert (result["parameters"]["yaw"], result["parameters"]["sampling"]) == ("goal", "guided")
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header.startswith("t,x,y,z,yaw")
    tubes_lines = (out / "tubes.csv").read_text().splitlines()
    assert "r_x" in tubes_lines[0] and len(tubes_lines) == len(
        (out / "trajectory.csv").read_text().splitlines()
    )
    assert (out / "plan.png").stat().st_size > 10_000
    import numpy as np

    from sensiplan.trajectory_io import read_desired_trajectory, read_tubes_csv

    tracking = np.linalg.norm(read_tubes_csv(out / "tubes.csv").q[:, 0:3]
                              - read_desired_trajectory(out / "trajectory.csv").position,
                              axis=1).max()  # the nominal closed loop's largest |x - x_d|
    assert abs(result["nominal_tracking_error_max_m"] - tracking) <= 1e-12 * tracking
    # tubes.csv is the library's compute_tubes of trajectory.csv (independent path: no
    # estimator, the whole trajectory in one rollout), to the CSV's printed precision
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.sensitivity import compute_tubes

    written = read_tubes_csv(out / "tubes.csv")
    # tubes.csv holds the tubes the planner checked, at its RK4 step (recorded in result.json)
    library = compute_tubes(make_quadrotor_system(),
                            read_desired_trajectory(out / "trajectory.csv"),
                            max_step_s=result["parameters"]["estimator_context"]["max_step_s"])
    assert_close(written.q, np.asarray(library.q), rtol=1e-9, atol=1e-10, what="tubes.csv q")
    assert_close(written.u, np.asarray(library.u), rtol=1e-9, atol=1e-7, what="tubes.csv u")
    assert_close(written.r_q, np.asarray(library.r_q), rtol=1e-7, atol=1e-12, what="r_q")
    assert_close(written.r_u, np.asarray(library.r_u), rtol=1e-7, atol=1e-9, what="r_u")
    assert result["files"] == {
        name: hashlib.sha256((out / name).read_bytes()).hexdigest()
        for name in ("trajectory.csv", "tubes.csv", "plan.png", "plan.html")
    }
    assert sorted(p.name for p in out.iterdir()) == [
        "plan.html", "plan.png", "result.json", "trajectory.csv", "tubes.csv"
    ], "no lock or probe is left"
    page = (out / "plan.html").read_text(encoding="utf-8")
    assert "MC runs, " in page and "position tube boxes" in page, "plan.html has runs and tube"
    assert "Monte Carlo verdict" in captured.out and "iteration" in captured.err


def test_a_plan_stopped_while_writing_leaves_no_result_beside_mixed_files(
    tmp_path, capsys, monkeypatch
) -> None:
    """A review stopped `plan` (Ctrl-C) after it rewrote trajectory.csv: the folder held the
    new trajectory beside the old result.json, tubes and figures. Now the old result.json goes
    before any new file is written, and `export` and `view` refuse a folder whose files are not
    the ones its result.json records (SHA-256), naming the file."""
    import sensiplan.cli.plan as plan_cli

    scene = _write(tmp_path, "open.toml", OPEN_SCENE)
    out = tmp_path / "out"
    args = ["plan", str(scene), "--mc-runs", "2", "--seed", "2", "--out", str(out)]
    assert main(args) == 0
    first = (out / "trajectory.csv").read_bytes()
    # another trajectory put in by hand (or left by a stopped run): refused by export and view
    (out / "trajectory.csv").write_text(first.decode().replace("\n0.05,", "\n0.050,", 1))
    capsys.readouterr()
    assert main(["export", str(out), "--format", "px4", "--out", str(tmp_path / "sp.csv")]) == 2
    err = capsys.readouterr().err
    assert "trajectory.csv: not the file" in err and "mixes two runs" in err, err
    assert main(["view", str(out), "--out", str(tmp_path / "v.html")]) == 2
    assert "trajectory.csv: not the file" in capsys.readouterr().err
    (out / "trajectory.csv").write_bytes(first)
    assert main(["export", str(out), "--format", "px4", "--out", str(tmp_path / "sp.csv")]) == 0
    # view remakes the folder's own plan.html (a review: refused as another command's file)
    assert main(["view", str(out)]) == 0 and (out / "plan.html").stat().st_size > 0
    capsys.readouterr()
    assert main(["tubes", str(out / "trajectory.csv"), "--out", str(out / "plan.html")]) == 2
    assert "is part of the result of `sensiplan plan`" in capsys.readouterr().err  # not view

    def stopped(out_dir, *rest):
        (out_dir / "trajectory.csv").write_text("t,x\n")  # the first file written, then Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(plan_cli, "_write_solution", stopped)
    assert main([*args[:-4], "--seed", "3", "--out", str(out)]) == 130
    assert not (out / "result.json").exists(), "no result.json beside files of two runs"


def test_options_without_effect_on_the_chosen_planner_are_warned_about(tmp_path, capsys):
    """A review passed --model with exact tubes and --randup-padding to r-sarrt: both were
    ignored without a word. Each option that has no effect gets a warning line (and is listed
    under ``warnings`` in result.json)."""
    scene = _write(tmp_path, "open.toml", OPEN_SCENE)
    for extra, expected in (
        (["--planner", "rrt", "--tubes", "gru", "--randup-padding", "0.1"],
         ["--tubes gru has no effect on rrt", "--randup-padding 0.1 has no effect on rrt"]),
        (["--model", str(tmp_path / "no-model")],
         [f"--model {tmp_path / 'no-model'} has no effect without --tubes gru"]),
    ):
        out = tmp_path / f"out{len(extra)}"
        assert main(["plan", str(scene), "--mc-runs", "2", *extra, "--out", str(out)]) == 0
        err = capsys.readouterr().err
        for text in expected:
            assert f"sensiplan plan: warning: {text}" in err, err
        recorded = json.loads((out / "result.json").read_text())["warnings"]
        assert [w for w in recorded if "no effect" in w] == [
            next(w for w in recorded if w.startswith(t)) for t in expected]


def test_benchmark_writes_tables_and_resumes(tmp_path, capsys) -> None:
    scene = _write(tmp_path, "open.toml", OPEN_SCENE)
    out = tmp_path / "bench"
    args = [
        "benchmark",
        str(scene),
        "--planners",
        "rrt",
        "--plans",
        "2",
        "--mc-runs",
        "2",
        "--time-limit",
        "20",
        "--ompl-log",
        str(tmp_path / "bench.log"),
        "--out",
        str(out),
    ]
    assert main(args) == 0
    records = (out / "records.jsonl").read_text().splitlines()
    assert len(records) == 2
    # the OMPL benchmark log, read by an independent parser of the format
    from test_ompl_log import OMPL_STATUS, parse_ompl_log

    log = parse_ompl_log((tmp_path / "bench.log").read_text())
    assert list(log["planners"]) == ["rrt"] and log["runs_per_planner"] == 2
    assert log["time_limit_s"] == 20.0 and log["experiment"] == "open-test"
    for run, line in zip(log["planners"]["rrt"]["runs"], records, strict=True):
        record = json.loads(line)
        assert run["time"] == record["planning_time_s"] and run["seed"] == record["seed"]
        assert OMPL_STATUS[run["status"]] == "Exact solution" and run["solved"] is True
        assert run["best cost"] == record["duration_s"]
        assert run["monte carlo success rate"] == record["success_rate"]
        # the record keeps the whole verdict (continuous-time check, per-run clearances)
        assert record["verdict"]["success_rate"] == record["success_rate"]
        assert record["verdict"]["check_method"] == "substeps+motion-margin"
        assert len(record["verdict"]["run_min_clearance_m"]) == 2
    table = json.loads((out / "table.json").read_text())
    row = table["rows"][0]
    assert row["planner"] == "rrt" and row["plans"] == 2
    assert row["solved"] == 2
    times = sorted(json.loads(line)["planning_time_s"] for line in records)
    assert abs(row["plan_time_median_s"] - (times[0] + times[1]) / 2) < 1e-9  # the records' median
    assert "| rrt |" in (out / "table.md").read_text()
    assert (out / "table.csv").read_text().startswith("planner,plans,solved,success_pct")
    # an interrupted run: drop the last record, run again -> only that plan is redone
    (out / "records.jsonl").write_text(records[0] + "\n")
    capsys.readouterr()
    assert main(args) == 0
    again = (out / "records.jsonl").read_text().splitlines()
    assert len(again) == 2 and again[0] == records[0]
    assert "1 plans to run (1 already" in capsys.readouterr().err
    # each record keeps the code that planned it; a resume over other code's plans says so
    kept = [json.loads(line) for line in again]
    assert all(r["code_version"]["sensiplan"] for r in kept)
    kept[0]["code_version"]["git_commit"] = "0123456789abcdef"
    (out / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in kept))
    assert main(args) == 0
    assert "records.jsonl holds plans made by other code (git 0123456789ab" in \
        capsys.readouterr().err
    # the step is recorded as resolved: --max-step 0.025 is the default's (a review was
    # refused), also against a config.json of an earlier version that wrote the unset option
    # as null; another step is refused
    config = json.loads((out / "config.json").read_text())
    assert config["max_step_s"] == 0.025
    assert main([*args[:-2], "--max-step", "0.025", "--out", str(out)]) == 0
    (out / "config.json").write_text(json.dumps(dict(config, max_step_s=None)))
    assert main([*args[:-2], "--max-step", "0.025", "--out", str(out)]) == 0
    assert main([*args[:-2], "--max-step", "0.02", "--out", str(out)]) == 2
    assert "other settings (max_step_s)" in capsys.readouterr().err
    (out / "config.json").write_text(json.dumps(config))
    # other settings in the same folder are refused, each one that changes a plan or its
    # verdict (a review resumed with another steering, Monte Carlo sampling, tube bound and
    # padding, or an edited scene file of the same name, and got one mixed table)
    config = json.loads((out / "config.json").read_text())
    assert config["scene_sha256"] == scene_digest(load_scene(scene)) and config["model"] is None
    for changed, key in ((["--seed", "7"], "seed"), (["--steering", "ruckig"], "steering"),
                         (["--mc-sampling", "ellipsoid"], "mc_sampling"),
                         (["--tube-bound", "box"], "tube_bound"),
                         (["--randup-padding", "0.05"], "randup_padding_m")):
        assert main([*args[:-2], *changed, "--out", str(out)]) == 2
        assert f"other settings ({key})" in capsys.readouterr().err
    scene.write_text(OPEN_SCENE.replace("[0.9, 0.3, 1.1]", "[0.9, 0.3, 1.2]"))  # the goal moved
    assert scene_digest(load_scene(scene)) != config["scene_sha256"]
    assert main(args) == 2
    assert "other settings (scene_sha256)" in capsys.readouterr().err
    # a config.json of an earlier version (no scene digest, no model): resumed, with a note
    config.pop("scene_sha256"), config.pop("model")
    (out / "config.json").write_text(json.dumps(config))
    assert main(args) == 0
    assert "records no scene_sha256, model (an earlier sensiplan" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json", "records.jsonl", "table.csv", "table.json", "table.md"]


def test_plan_figure_outline_is_the_convex_hull_of_the_projected_obstacle():
    """The 2-D outline of an obstacle is the convex hull of its projected points: every point
    lies inside it (brute force over the edges) and its vertices are among the points."""
    import numpy as np

    from sensiplan.plots.plan import _hull_2d

    rng = np.random.default_rng(4)
    points = rng.normal(size=(300, 2))
    hull = _hull_2d(points)
    edges = np.roll(hull, -1, axis=0) - hull
    rel = points[:, None, :] - hull[None, :, :]
    cross = edges[None, :, 0] * rel[:, :, 1] - edges[None, :, 1] * rel[:, :, 0]
    assert np.all(cross >= -1e-9), "a point lies outside the outline"
    assert all(np.min(np.linalg.norm(points - v, axis=1)) < 1e-9 for v in hull)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    assert len(_hull_2d(square)) == 4


def test_plan_figure_states_the_tube_magnification_and_its_rule(monkeypatch, tmp_path):
    import numpy as np

    import sensiplan.plots.plan as plan_plot
    from sensiplan.cli.common import load_scene

    figures = []
    monkeypatch.setattr(plan_plot, "save_figure_atomic",
                        lambda fig, path, **kwargs: figures.append(fig))
    scene = load_scene("window")  # longest workspace side 5 m
    path = np.linspace([-2.0, -1.0, 1.5], [1.0, 1.0, 1.0], 50)
    for largest_m, factor in ((0.003, 20), (0.0004, 200), (0.2, 1)):
        assert plan_plot.tube_magnification(np.full((50, 3), largest_m), 5.0) == factor
        plan_plot.plot_plan(tmp_path / "p.png", scene, path, path, np.full((50, 3), largest_m))
        fig = figures.pop()
        texts = [t.get_text() for t in fig.texts] + [
            t.get_text() for legend in fig.legends for t in legend.get_texts()]
        if factor == 1:
            assert "position tube (to scale)" in texts
            assert f"Tube drawn to scale (largest radius {1e3 * largest_m:.3g} mm)." in texts
        else:
            assert f"position tube, radii x{factor}" in texts
            assert (f"Tube radii drawn x{factor} (largest true radius {1e3 * largest_m:.3g} mm): "
                    "the largest factor 1, 2 or 5 x 10^k that draws it at most 2 % of the "
                    "workspace's longest side.") in texts


def test_a_nominal_plan_that_collides_in_monte_carlo_says_it_is_not_robust() -> None:
    from sensiplan.cli.plan import _nominal_note

    assert "not robust" in _nominal_note("rrt", {"successes": 9, "runs": 10})
    assert "not robust" in _nominal_note("rrt-star", {"successes": 0, "runs": 30})
    assert _nominal_note("rrt", {"successes": 30, "runs": 30}) == ""
    assert _nominal_note("r-sarrt", {"successes": 29, "runs": 30}) == ""


def test_a_robust_plan_that_stalls_says_where_and_that_its_tube_does_not_fit(
    tmp_path, capsys
) -> None:
    """tests/scenes/tight.toml: a 0.56 x 0.25 m opening leaves the 0.50 m wide, 0.19 m tall
    robot box 3 cm per side. R-SARRT stops at its iteration limit before it, and the summary and
    result.json say where: the room there (3 cm, each end of the interval found to 0.1 mm)
    and the exact hover tube there (compute_tubes of the same hover, projected on the narrow
    axis), which is wider, so the scene has no robust trajectory through it."""
    from sensiplan.cli.plan import _hover
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.sensitivity import compute_tubes

    scene = Path(__file__).parent / "scenes" / "tight.toml"
    out = tmp_path / "o"
    code = main(["plan", str(scene), "--max-iterations", "40", "--out", str(out)])
    assert code == 1
    result = json.loads((out / "result.json").read_text())
    stall = result["stall"]
    assert 1.0 < stall["frontier_m"] < 2.5
    assert stall["guide_length_m"] == pytest.approx(4.0, abs=0.1)
    # 3 cm per side, each end bisected to 0.1 mm (the 2.5 mm steps alone read 2.75)
    assert stall["room_per_side_m"] == pytest.approx(0.03, abs=2e-4)
    assert abs(stall["position_m"][0] - 0.0) < 0.3  # the box's front at the wall (x 0.2-0.3)
    assert stall["position_m"][1:] == pytest.approx([0.0, 1.175], abs=0.003)  # its middle
    system = make_quadrotor_system()
    hover = compute_tubes(system, _hover(np.array(stall["position_m"]), 0.0, 2.0),
                          max_step_s=0.025)  # fmt: skip
    across = np.max(hover.r_pos[:, 1:3], axis=0)  # the narrow axis is y or z here
    assert stall["hover_tube_m"] == pytest.approx(float(np.max(across)), rel=0.02)
    assert stall["hover_tube_m"] > stall["room_per_side_m"] and not stall["tube_fits"]
    printed = capsys.readouterr().out.strip()
    assert printed.endswith("a robust trajectory is unlikely to pass there: widen the opening "
                            "or narrow delta_p.")  # fmt: skip
    assert f"{100 * stall['room_per_side_m']:.1f} cm of room on either side" in printed
    assert f"reaches {100 * stall['hover_tube_m']:.1f} cm to either side" in printed


def test_the_stall_diagnosis_reports_the_axis_with_the_least_room_to_spare(tmp_path) -> None:
    """A review: with 4.0 cm of room across y and about as much across z, the diagnosis took
    the axis with less room (z, whose hover tube is 3.1 cm) and said "1.0 cm to spare"; the
    3.9 cm tube across y leaves 0.1 cm. Here z has 3.9 cm and y 4.0 cm: y must be reported."""
    from sensiplan.cli.plan import _hover
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.sensitivity import compute_tubes

    text = (Path(__file__).parent / "scenes" / "tight.toml").read_text()
    for old, new in (("[0.2500, -0.8900, 1.3250]", "[0.2500, -0.8950, 1.3250]"),
                     ("[0.2500, 0.8900, 1.3250]", "[0.2500, 0.8950, 1.3250]"),
                     ("[0.0500, 0.6100, 1.1750]", "[0.0500, 0.6050, 1.1750]"),
                     ("[0.0500, 0.2800, 0.4225]", "[0.0500, 0.2900, 0.4225]"),
                     ("[0.2500, 0.0000, 1.8725]", "[0.2500, 0.0000, 1.8815]"),
                     ("[0.0500, 0.2800, 0.6275]", "[0.0500, 0.2900, 0.6185]")):
        assert old in text
        text = text.replace(old, new)
    scene = tmp_path / "tie.toml"
    scene.write_text(text)
    out = tmp_path / "o"
    assert main(["plan", str(scene), "--max-iterations", "40", "--out", str(out)]) == 1
    stall = json.loads((out / "result.json").read_text())["stall"]
    assert stall["room_per_side_m"] == pytest.approx(0.040, abs=2e-4)  # y, not z's 3.9 cm
    hover = compute_tubes(make_quadrotor_system(),
                          _hover(np.array(stall["position_m"]), 0.0, 2.0), max_step_s=0.025)
    assert stall["hover_tube_m"] == pytest.approx(float(np.max(hover.r_pos[:, 1])), rel=0.02)
    assert np.max(hover.r_pos[:, 2]) < stall["hover_tube_m"] - 0.005  # z's tube is smaller
    assert "0.1 cm to spare" in stall["text"] or not stall["tube_fits"]


DIAGONAL_WALL = """
name = "diagonal"
[workspace]
min = [-3.0, -3.0, 0.0]
max = [3.0, 3.0, 2.5]
[start]
position = [-1.5, -1.5, 1.1]
[goal]
position = [1.5, 1.5, 1.1]
[planning]
yaw = "fixed"
[[obstacles]]
kind = "box"
center = [-1.2728, 1.2728, 1.25]
half_extents = [0.01, 1.4, 1.25]
yaw_pitch_roll_deg = [45.0, 0.0, 0.0]
[[obstacles]]
kind = "box"
center = [1.2728, -1.2728, 1.25]
half_extents = [0.01, 1.4, 1.25]
yaw_pitch_roll_deg = [45.0, 0.0, 0.0]
[[obstacles]]
kind = "box"
center = [0.0, 0.0, 0.46]
half_extents = [0.01, 0.4, 0.46]
yaw_pitch_roll_deg = [45.0, 0.0, 0.0]
[[obstacles]]
kind = "box"
center = [0.0, 0.0, 1.88]
half_extents = [0.01, 0.4, 0.62]
yaw_pitch_roll_deg = [45.0, 0.0, 0.0]
"""


def test_the_stall_room_is_measured_where_a_diagonal_wall_is_narrowest(tmp_path) -> None:
    """A 2 cm wall at 45 degrees with a 0.80 m opening along it, the robot's yaw fixed at 0: its
    0.5 m square spans 0.5 sqrt(2) m along the wall, which leaves (0.80 - 0.707) / 2 = 4.6 cm
    per side inside the wall's 2 cm slab. The guide's points (5 cm apart) straddle the slab and
    have 6.0 cm there (a review); measured every 5 mm, the diagnosis finds the 4.6 cm."""
    from sensiplan.cli.plan import stall_diagnosis
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import EstimatorContext, PlanningProblem, make_estimator
    from sensiplan.planners.sampling import problem_guide

    scene = load_scene(_write(tmp_path, "diagonal.toml", DIAGONAL_WALL))
    problem = PlanningProblem.from_scene(scene)
    guide = problem_guide(problem)
    crossing = guide.arc_length_m[np.argmin(np.abs(guide.points[:, :2].sum(axis=1)))]
    result = SimpleNamespace(status="timeout", stats={"sampler": {"frontier_m": crossing - 0.3}})
    exact = make_estimator("exact", EstimatorContext.from_scene(scene,
                                                                system=make_quadrotor_system()))
    stall = stall_diagnosis(problem, result, exact)
    room = (0.80 - 0.5 * np.sqrt(2.0)) / 2.0
    assert stall["room_per_side_m"] == pytest.approx(room, abs=2e-4), stall["room_per_side_m"]
    assert abs(stall["arc_length_m"] - crossing) < 0.03
    assert stall["tube_fits"] == (stall["hover_tube_m"] < stall["room_per_side_m"])
    assert ("unlikely to pass" in stall["text"]) == (stall["hover_refused_s"] is not None)
    # tests/scenes/tight_hatch.toml: 5 cm per side in the hatch against a 4.1 cm hover tube;
    # under 1.5 cm to spare a longer time limit is not the only advice
    scene = load_scene(Path(__file__).parent / "scenes" / "tight_hatch.toml")
    problem = PlanningProblem.from_scene(scene)
    guide = problem_guide(problem)
    below = guide.arc_length_m[np.argmin(np.abs(guide.points[:, 2] - 1.4))]
    result = SimpleNamespace(status="timeout", stats={"sampler": {"frontier_m": below}})
    exact = make_estimator("exact", EstimatorContext.from_scene(scene,
                                                                system=make_quadrotor_system()))
    stall = stall_diagnosis(problem, result, exact)
    spare = stall["room_per_side_m"] - stall["hover_tube_m"]
    assert stall["room_per_side_m"] == pytest.approx(0.05, abs=2e-4) and 0.0 < spare < 0.015
    assert "to spare: a longer --time-limit may find it (with so little" in stall["text"]
    assert "a wider opening or a narrower delta_p helps more" in stall["text"]


TURNED_START = """
name = "turned_start"
[workspace]
min = [0.0, -{half}, 0.0]
max = [4.0, {half}, 2.0]
[start]
position = [0.5, 0.0, 1.0]
yaw_deg = 45.0
[goal]
position = [3.5, 0.0, 1.0]
"""


@pytest.mark.parametrize("half_width_m", [0.4, 0.6])
def test_the_stall_diagnosis_says_when_the_box_turned_in_a_corridor_is_refused(
    tmp_path, half_width_m
) -> None:
    """A review: the robot box at yaw 45 deg in a 0.8 m corridor (4.6 cm per side) refused every
    edge from the start, and the diagnosis said its 3.9 cm position tube fit with 0.8 cm to
    spare: the yaw tube swings the corners into the walls. The diagnosis now runs the robust
    check on that hover and says when it is refused; in a 1.2 m corridor it passes."""
    from sensiplan.cli.plan import GOAL_HOVER_S, stall_diagnosis
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import EstimatorContext, PlanningProblem, make_estimator

    scene = load_scene(_write(tmp_path, "turned.toml", TURNED_START.format(half=half_width_m)))
    problem = PlanningProblem.from_scene(scene)
    result = SimpleNamespace(status="timeout", stats={"sampler": {"frontier_m": 0.0}})
    exact = make_estimator("exact", EstimatorContext.from_scene(scene,
                                                                system=make_quadrotor_system()))
    stall = stall_diagnosis(problem, result, exact)
    assert stall["arc_length_m"] < 0.1  # at the start, where the box is turned most
    assert stall["room_per_side_m"] == pytest.approx(half_width_m - 0.25 * np.sqrt(2.0),
                                                     abs=3e-3)  # fmt: skip
    assert stall["tube_fits"]
    if half_width_m == 0.4:
        assert 0.0 < stall["hover_refused_s"] < GOAL_HOVER_S
        assert f"refuses that hover after {stall['hover_refused_s']:.2f} s (collision)" in (
            stall["text"]) and stall["hover_refusal"] == "collision"
        assert "unlikely to pass" in stall["text"]
    else:
        assert stall["hover_refused_s"] is None
        assert "a longer --time-limit may find it." in stall["text"]


def test_scene_events_are_planned_as_uncertainty_and_flown_at_their_time(tmp_path) -> None:
    """tests/scenes/event_window.toml adds 0.1 kg at 0.5 s. The planners' tubes cover the
    scene's box widened by |delta_param| of every event (the true mass is within it whether or
    not the event has fired), the verdict draws from the scene's box and applies the event at
    its time: the plan passes every run. events_as_uncertainty=False keeps the box (optimise)."""
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import EstimatorContext
    from sensiplan.scenes import load_scene
    from sensiplan.scenes.scene import event_margin

    path = Path(__file__).parent / "scenes" / "event_window.toml"
    scene = load_scene(path)
    system = make_quadrotor_system()
    assert event_margin(scene, 6).tolist() == [0.1, 0, 0, 0, 0, 0]
    context = EstimatorContext.from_scene(scene, system=system)
    assert_close(context.delta_p, system.delta_p, rtol=0)  # the true box, the verdict's
    assert_close(context.planning_delta_p, system.delta_p + [0.1, 0, 0, 0, 0, 0], rtol=1e-15)
    plain = EstimatorContext.from_scene(scene, system=system, events_as_uncertainty=False)
    assert_close(plain.planning_delta_p, system.delta_p, rtol=0)
    out = tmp_path / "o"
    assert main(["plan", str(path), "--mc-runs", "12", "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    verdict = result["verdict"]
    assert verdict["delta_p"] == pytest.approx(system.delta_p.tolist(), rel=1e-12)
    assert verdict["event_samples"] == [10]  # 0.5 s at 0.05 s samples
    assert verdict["successes"] == verdict["runs"] == 12
    recorded = result["parameters"]["estimator_context"]
    assert recorded["planning_delta_p"][0] == pytest.approx(system.delta_p[0] + 0.1)
    assert recorded["delta_p"] == pytest.approx(system.delta_p.tolist(), rel=1e-12)
    assert recorded["event_margin"] == [0.1, 0, 0, 0, 0, 0]


def test_the_event_margin_covers_every_set_of_fired_events_and_no_more() -> None:
    """max(sum of increases, sum of decreases) per parameter: a +0.2 kg pick-up and a -0.2 kg
    drop give 0.2 kg (any subset sums to -0.2..+0.2), not 0.4; opposite signs on another
    parameter likewise; a scene of another parameter count is refused in one line."""
    from sensiplan.scenes.scene import event_margin

    scene = SimpleNamespace(events=[SimpleNamespace(delta_param=[0.2, 0.01, 0, 0, 0, 0]),
                                    SimpleNamespace(delta_param=[-0.2, 0.02, -0.5, 0, 0, 0])],
                            source="s.toml", name="s")  # fmt: skip
    margin = event_margin(scene, 6)
    assert margin.tolist() == pytest.approx([0.2, 0.03, 0.5, 0, 0, 0])
    for subset in ([], [0], [1], [0, 1]):  # brute force over the fired sets
        total = sum((np.array(scene.events[i].delta_param) for i in subset), np.zeros(6))
        assert np.all(np.abs(total) <= margin + 1e-15)
    with pytest.raises(ValueError, match="events change 6 parameters, the system has 2"):
        event_margin(scene, 2)


def test_the_widened_tube_refuses_an_edge_that_the_event_makes_collide() -> None:
    """The mechanism behind planning events as uncertainty, on event_window with the top of
    its lower wall raised by 2 cm (to z = 0.97, 8 cm under the robot box of a straight pass at
    z = 1.2 m): the exact check over the scene's box accepts the pass, the Monte Carlo verdict
    with the +0.1 kg event at 0.5 s (a 3.9 cm sag on top of the mass error) sees runs collide
    (3 of 20 when this test was written), and the exact check over the widened box refuses
    it."""
    import tomllib

    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.evaluation import monte_carlo_verdict
    from sensiplan.planners import EstimatorContext, PlanningProblem, make_estimator
    from sensiplan.scenes.scene import scene_from_dict
    from sensiplan.steering import FlatState

    data = tomllib.loads((Path(__file__).parent / "scenes" / "event_window.toml").read_text())
    for obstacle in data["obstacles"]:
        if obstacle["name"] == "wall below":  # z 0.15..0.95 -> 0.15..0.97
            obstacle["center"][2], obstacle["half_extents"][2] = 0.56, 0.41
    scene = scene_from_dict(data)
    system = make_quadrotor_system()
    problem = PlanningProblem.from_scene(scene)
    edge = problem.steering.steer(FlatState.from_position([-1.0, 0.0, 1.2]),
                                  FlatState.from_position([1.0, 0.0, 1.2]))
    verdicts = {}
    for widened in (False, True):
        context = EstimatorContext.from_scene(scene, system=system,
                                              events_as_uncertainty=widened)  # fmt: skip
        exact = make_estimator("exact", context)
        start = FlatState.from_position([-1.0, 0.0, 1.2])
        verdicts[widened] = exact.evaluate([exact.root(start)], [edge])[0]
    assert verdicts[False].valid, verdicts[False].reason
    assert not verdicts[True].valid and verdicts[True].reason == "collision"
    runs = monte_carlo_verdict(system, scene, edge, runs=20, seed=0)
    assert runs.successes < runs.runs, "the event makes some runs hit the window's bottom"


def test_gru_tubes_with_box_bounds_are_refused(tmp_path, capsys) -> None:
    # the GRU predicts ellipsoid radii only; with --tube-bound box plan used them and recorded
    # "box" (a review: below the exact box radii on 97.9 % of samples)
    code, out, err = run_cli(["plan", "window", "--tubes", "gru", "--tube-bound", "box",
                              "--out", tmp_path / "o"], capsys)  # fmt: skip
    assert code == 2 and out == ""
    assert "--tube-bound: 'box' with --tubes gru" in one_line(err)


def test_plan_with_ruckig_steering_says_why_robust_planners_find_nothing(tmp_path, capsys):
    """A review: with --steering ruckig every exact edge fails the input check (its jerk steps
    make the interpolant's snap, which the Lee feed-forward flies, put the rotor commands out
    of their bounds) and r-sarrt timed out at a 1-node tree without a word. The direct edge's
    exact check now says so before planning."""
    out = tmp_path / "o"
    code, _, err = run_cli(["plan", "window", "--steering", "ruckig", "--max-iterations", "3",
                            "--out", out], capsys)  # fmt: skip
    assert code == 1
    assert "warning: --steering ruckig: the jerk-limited edge from start to goal leaves the " \
        "input bounds" in err, err
    result = json.loads((out / "result.json").read_text())
    assert result["tree_size"] == 1 and any("--steering ruckig" in w for w in result["warnings"])


def test_a_robust_plan_failing_box_drawn_runs_says_why() -> None:
    """A review's r-sarrt plan through a 4.6 cm opening kept 19 of 20 box-drawn runs clear
    (-0.07 mm); the summary now says that the ellipsoid tubes cover the ellipsoid inscribed in
    the box and names the two remedies (box tubes planned that scene with 100/100 runs)."""
    from sensiplan.cli.plan import _tube_note

    verdict = {"successes": 19, "runs": 20, "tube_bound": "ellipsoid", "sampling": "box",
               "tube_containment": 0.91725}
    note = _tube_note("r-sarrt", verdict)
    assert "inscribed in the delta_p box" in note and "(91.7 % of the poses" in note
    assert "--tube-bound box" in note and "--mc-sampling ellipsoid" in note
    assert "--tubes exact --tube-bound box" in _tube_note("r-sarrt", verdict, "gru")
    assert _tube_note("rrt", verdict) == ""  # the nominal planners have their own note
    assert _tube_note("r-sarrt", {**verdict, "successes": 20}) == ""
    assert _tube_note("r-sarrt", {**verdict, "tube_bound": "box"}) == ""
    assert _tube_note("r-sarrt", {**verdict, "sampling": "ellipsoid"}) == ""


def test_a_timed_out_goal_mode_plan_names_the_yaws_of_rotated_walls() -> None:
    """`slightly_rotated_wall` (a wall at 12 deg, a guide at yaw 0 with 3.7 cm per side) in
    goal mode: the hint after a timeout names the wall's yaw and --yaw free; none for free mode,
    nor for a scene without rotated obstacles, nor where the mode's yaw is the wall's."""
    from sensiplan.cli.plan import aligned_yaw_hint
    from sensiplan.planners import PlanningProblem

    scene = load_scene(SCENES / "slightly_rotated_wall.toml")
    hint = aligned_yaw_hint(PlanningProblem.from_scene(scene, yaw="goal"))
    assert hint is not None and "yaw 12.0 deg" in hint and "--yaw free" in hint
    assert aligned_yaw_hint(PlanningProblem.from_scene(scene, yaw="free")) is None
    assert aligned_yaw_hint(PlanningProblem.from_scene(load_scene("window"), yaw="goal")) is None
    text = (SCENES / "slightly_rotated_wall.toml").read_text()
    turned = text.replace("yaw_deg = 0", "yaw_deg = 102")  # a quarter turn off the wall's yaw
    assert turned != text
    held = scene_from_dict(tomllib.loads(turned), "turned.toml", SCENES)
    assert aligned_yaw_hint(PlanningProblem.from_scene(held, yaw="goal")) is None
    # a goal-mode turn from 0 to 90 deg passes 12 deg: goal mode can hold it, no hint; fixed
    # mode holds 0 deg only
    head, tail = text.rsplit("yaw_deg = 0", 1)
    turning = scene_from_dict(tomllib.loads(head + "yaw_deg = 90" + tail), "turning.toml", SCENES)
    assert aligned_yaw_hint(PlanningProblem.from_scene(turning, yaw="goal")) is None
    assert aligned_yaw_hint(PlanningProblem.from_scene(turning, yaw="fixed")) is not None


def test_a_plan_whose_every_edge_the_input_bounds_refuse_says_so(tmp_path, capsys):
    """Input bounds just above hover (4,800 against the 4,626 (rad/s)^2 a rotor needs): every
    edge's input tube leaves them, the tree stays at the root, and the summary and result.json
    say what refused the edges and what gives them room (a review's too stiff gains had ended
    in a bare timeout)."""
    from importlib import resources

    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    (tmp_path / "tight.toml").write_text(
        text + "\n[overrides]\ninput_max = [4800.0, 4800.0, 4800.0, 4800.0]\n")
    capsys.readouterr()
    code = main(["plan", str(tmp_path / "tight.toml"), "--max-iterations", "6", "--mc-runs", "2",
                 "--out", str(tmp_path / "o")])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 1
    result = json.loads((tmp_path / "o" / "result.json").read_text())
    reasons = result["stats"]["rejection_reasons"]
    assert result["tree_size"] == 1 and reasons.get("input bounds", 0) >= 6, reasons
    assert sum(reasons.values()) == result["stats"]["edge_evaluations"] + result["stats"][
        "prescreen_rejections"]
    assert result["refusals"].startswith(
        f"No edge left the start: all {sum(reasons.values())} edges tried were refused (input "
        "bounds "), result["refusals"]
    assert "softer gains, a narrower delta_p or wider input bounds" in result["refusals"]
    assert result["refusals"] in out
