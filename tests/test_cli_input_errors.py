"""Bad input gets one clear line and exit status 2 (red-team report 2: D4, D5, D8, D10): the
tubes metadata file checked before work, --seed on export and view, argparse errors in one
line, BOM and non-comma CSVs, a monotonic plan progress line, and true messages for a folder
that takes no new files. Nothing here plans or computes tubes."""

from __future__ import annotations

import errno
import fcntl
import io
import json
import os
import tempfile
from pathlib import Path

import pytest
from helpers import one_line, run_cli

from sensiplan.cli import CliError, build_parser, main
from sensiplan.trajectory_io import TrajectoryFileError, read_desired_trajectory

TRAJECTORY = Path(__file__).resolve().parent.parent / "examples" / "maneuver.csv"



def _no_tubes_work(monkeypatch: pytest.MonkeyPatch) -> None:
    import sensiplan.cli.tubes as tubes

    def refused(*args, **kwargs):
        raise AssertionError("the tubes were computed before the outputs were checked")

    monkeypatch.setitem(tubes.TUBE_ESTIMATORS, "exact", refused)


# ----------------------------------------------------------------------------------------------
# D4: the tubes metadata file is checked and locked before any work.


def test_tubes_refuses_a_folder_in_place_of_its_metadata_file_before_work(
    tmp_path, capsys, monkeypatch
) -> None:
    _no_tubes_work(monkeypatch)
    meta = tmp_path / "t.meta.json"
    meta.mkdir()
    code, out, err = run_cli(["tubes", TRAJECTORY, "--out", tmp_path / "t.csv"], capsys)
    line = one_line(err)
    assert code == 2 and out == ""
    assert line == (f"sensiplan tubes: error: --out: the metadata file {meta} (written beside "
                    f"{tmp_path / 't.csv'}) is a folder; remove it or choose another --out")
    assert ".tmp" not in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.meta.json"], "no CSV, no lock left"


def test_tubes_refuses_a_metadata_file_in_use_by_another_run(
    tmp_path, capsys, monkeypatch
) -> None:
    _no_tubes_work(monkeypatch)
    lock = tmp_path / ".t.meta.json.lock"
    # A flock is per open file, so one taken here blocks the command's own open of the lock.
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, json.dumps({"pid": os.getpid(), "command": "sensiplan tubes",
                                 "started": "now"}).encode())
        code, _, err = run_cli(["tubes", TRAJECTORY, "--out", tmp_path / "t.csv"], capsys)
    finally:
        os.close(fd)
    assert code == 2
    assert f"the file {tmp_path / 't.meta.json'} is in use by another run" in one_line(err)
    assert not (tmp_path / "t.csv").exists() and not (tmp_path / ".t.csv.lock").exists()


def test_a_failed_atomic_write_names_the_output_not_its_temp_file(
    tmp_path, capsys, monkeypatch
) -> None:
    import sensiplan.cli.tubes as tubes

    temp = tmp_path / ".t.meta.json.4a8l8ka2.tmp"

    def failing(args):
        raise IsADirectoryError(errno.EISDIR, "Is a directory", str(temp))

    monkeypatch.setattr(tubes, "run", failing)
    code, _, err = run_cli(["tubes", TRAJECTORY, "--out", tmp_path / "t.csv"], capsys)
    assert code == 2
    assert one_line(err) == f"sensiplan tubes: error: {tmp_path / 't.meta.json'}: Is a directory"


# ----------------------------------------------------------------------------------------------
# D5: export and view take --seed; their output does not depend on it.


def _help_of(command: str, capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    return " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("command", ["export", "view"])
def test_export_and_view_help_say_the_output_does_not_depend_on_the_seed(command, capsys) -> None:
    text = _help_of(command, capsys)
    assert "--seed SEED random seed, integer >= 0 (default 0);" in text
    assert "does not depend on it" in text


def test_export_takes_a_seed_and_writes_the_same_file(tmp_path, capsys) -> None:
    for seed in ("0", "7"):
        code, out, err = run_cli(["export", TRAJECTORY, "--format", "px4",
                               "--out", tmp_path / f"s{seed}.csv", "--seed", seed], capsys)
        assert code == 0 and err == "", err
    assert (tmp_path / "s0.csv").read_bytes() == (tmp_path / "s7.csv").read_bytes()
    code, _, err = run_cli(["export", TRAJECTORY, "--format", "px4", "--out", tmp_path / "n.csv",
                         "--seed", "-1"], capsys)
    assert code == 2 and "argument --seed: '-1' is negative" in one_line(err)


def test_view_takes_a_seed_and_writes_the_same_page(tmp_path, capsys) -> None:
    result = tmp_path / "plan"
    result.mkdir()
    (result / "result.json").write_text(json.dumps(
        {"status": "timeout", "scene": "window", "seed": 0, "planner": "r-sarrt"}))
    for seed in ("0", "7"):
        code, _, err = run_cli(["view", result, "--seed", seed, "--out", tmp_path / f"{seed}.html"],
                            capsys)
        assert code == 0 and err == "", err
    assert (tmp_path / "0.html").read_bytes() == (tmp_path / "7.html").read_bytes()


# ----------------------------------------------------------------------------------------------
# D8: argparse errors are one line, exit status 2, for every sub-command and the top level.


@pytest.mark.parametrize("argv, expected", [
    (["plan", "window", "--mc-runs", "-1"],
     "sensiplan plan: error: argument --mc-runs: '-1' must be at least 1 "
     "(see sensiplan plan --help)"),
    (["plan", "window", "--seed", "-1"],
     "sensiplan plan: error: argument --seed: '-1' is negative; use an integer >= 0 "
     "(see sensiplan plan --help)"),
    (["plan", "window", "--max-iterations", "0"],
     "sensiplan plan: error: argument --max-iterations: '0' must be at least 1 "
     "(see sensiplan plan --help)"),
    (["simulate", TRAJECTORY, "--runs", "0"],
     "sensiplan simulate: error: argument --runs: '0' must be at least 1 "
     "(see sensiplan simulate --help)"),
    # a review's --mc-runs 1e12 and --max-step 1e-9 ended in tracebacks (44 TiB asked for, an
    # out-of-memory error in the edge check's compilation)
    (["plan", "window", "--mc-runs", "1000000000000"],
     "sensiplan plan: error: argument --mc-runs: '1000000000000' is more than the 100,000 runs "
     "a command takes (see sensiplan plan --help)"),
    (["simulate", TRAJECTORY, "--runs", "100001"],
     "sensiplan simulate: error: argument --runs: '100001' is more than the 100,000 runs a "
     "command takes (see sensiplan simulate --help)"),
    (["plan", "window", "--max-step", "1e-9", "--out", "p"],
     "sensiplan plan: error: --max-step: 1e-09 s is smaller than the minimum 0.001 s"),
    (["tubes", TRAJECTORY, "--max-step", "1e-9", "--out", "t.csv"],
     "sensiplan tubes: error: --max-step: 1e-09 s is smaller than the minimum 0.0001 s"),
    (["export", TRAJECTORY, "--format", "px4", "--out", "x.csv", "--no-such-option"],
     "sensiplan export: error: unrecognized arguments: --no-such-option "
     "(see sensiplan export --help)"),
    (["--no-such-option"],
     "sensiplan: error: unrecognized arguments: --no-such-option (see sensiplan --help)"),
    (["plan"],
     "sensiplan plan: error: the following arguments are required: SCENE "
     "(see sensiplan plan --help)"),
])
def test_argparse_errors_are_one_line(argv, expected, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(argv, capsys)
    assert code == 2 and out == ""
    assert one_line(err) == expected


def test_an_unknown_command_is_one_line(capsys) -> None:
    code, _, err = run_cli(["frobnicate"], capsys)
    line = one_line(err)
    assert code == 2
    assert line.startswith("sensiplan: error: argument COMMAND: invalid choice: 'frobnicate'")
    assert line.endswith("(see sensiplan --help)")


def _commands() -> list[str]:
    parser = build_parser()
    return [name for action in parser._actions if hasattr(action, "choices")
            and isinstance(action.choices, dict) for name in action.choices]


@pytest.mark.parametrize("command", _commands())
def test_every_command_gives_one_line_for_an_unknown_option(command, capsys) -> None:
    code, out, err = run_cli([command, "--no-such-option"], capsys)
    line = one_line(err)
    assert code == 2 and out == ""
    assert line.startswith(f"sensiplan {command}: error: ")
    assert line.endswith(f"(see sensiplan {command} --help)")


def test_help_still_shows_the_usage(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["plan", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: sensiplan plan [-h]") and "--mc-runs M" in text


# ----------------------------------------------------------------------------------------------
# D10 (a, b): a byte-order mark is read; a ';' or tab separated file gets one clear line.


def test_a_csv_with_a_byte_order_mark_is_read(tmp_path) -> None:
    plain = read_desired_trajectory(TRAJECTORY)
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + TRAJECTORY.read_bytes())
    read = read_desired_trajectory(bom)
    assert read.t_s.tolist() == plain.t_s.tolist()
    assert read.position.tolist() == plain.position.tolist()


@pytest.mark.parametrize("separator, named", [(";", "';'"), ("\t", "tabs")])
def test_a_csv_not_separated_by_commas_is_refused_in_one_short_line(
    separator, named, tmp_path, capsys, monkeypatch
) -> None:
    path = tmp_path / "other.csv"
    path.write_text(TRAJECTORY.read_text().replace(",", separator))
    with pytest.raises(TrajectoryFileError) as error:
        read_desired_trajectory(path)
    message = str(error.value)
    assert message == (
        f"{path}: row 1 (header): lacks the required columns "
        "t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az; the file must be comma-separated "
        f"(this header is separated by {named})"
    )
    _no_tubes_work(monkeypatch)
    code, _, err = run_cli(["tubes", path, "--out", tmp_path / "t.csv"], capsys)
    assert code == 2 and one_line(err) == f"sensiplan tubes: error: {message}"


def test_a_tubes_csv_not_separated_by_commas_is_refused(tmp_path) -> None:
    from sensiplan.trajectory_io import read_tubes_csv, tubes_csv_columns

    path = tmp_path / "tubes.csv"
    path.write_text(";".join(tubes_csv_columns()) + "\n" + ";".join(["0"] * 25) + "\n")
    with pytest.raises(TrajectoryFileError, match="the file must be comma-separated"):
        read_tubes_csv(path)


# ----------------------------------------------------------------------------------------------
# D10 (c): plan's progress line never goes back.


def test_plan_progress_time_is_the_wall_time_of_the_search_and_never_goes_back() -> None:
    from sensiplan.cli.plan import StatusLine

    # What Planner.solve passes (started at t = 0): `elapsed` read at the top of an iteration,
    # the call made after it. Iteration 1 spends 5 s in JIT compilation, and the last call
    # passes the planning time less that compilation (3.1 s, after 5.6 s had been shown).
    now = iter([5.5, 5.6, 8.0, 8.1])
    calls = [(1, 2, 0.5), (2, 3, 5.5), (3, 5, 5.6), (3, 5, 8.1 - 5.0)]
    stream = io.StringIO()
    line = StatusLine("rrt on window", stream=stream, clock=lambda: next(now))
    for iterations, nodes, elapsed in calls:
        line(iterations, nodes, elapsed, float("inf"))
    drawn = stream.getvalue().split("\r")[1:]
    assert drawn[-1].startswith("rrt on window:    8.0 s  iteration 3  nodes 5  no solution yet")
    # The wall time since the start, read when drawn; the first call cannot tell that its
    # iteration took 5 s (its elapsed was read before), the second places the start.
    assert [float(text.split(":")[1].split(" s")[0]) for text in drawn] == [0.5, 5.5, 7.9, 8.0]


# ----------------------------------------------------------------------------------------------
# D10 (d): a folder that takes no new files is not called missing.


def test_a_folder_refusing_new_files_with_enoent_is_not_called_missing(
    tmp_path, monkeypatch
) -> None:
    import sensiplan.cli.outputs as outputs

    def enoent(*args, **kwargs):
        raise FileNotFoundError(errno.ENOENT, "No such file or directory")

    monkeypatch.setattr(outputs.tempfile, "mkstemp", enoent)
    with pytest.raises(CliError) as error:
        outputs.prepare_output_file(tmp_path / "t.csv", "--out")
    message = str(error.value)
    assert message.startswith(f"--out: cannot write into the folder {tmp_path} (the system "
                              "reports 'no such file or directory' although the folder exists: "
                              "its file system (")
    assert message.endswith(") takes no new files)")


def _proc_refuses_with_enoent() -> bool:
    try:
        fd, probe = tempfile.mkstemp(dir="/proc")
    except FileNotFoundError:
        return True
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return False


@pytest.mark.skipif(not _proc_refuses_with_enoent(),
                    reason="needs a /proc whose file system reports ENOENT (Linux, as root)")
def test_an_out_under_proc_names_the_real_reason(capsys) -> None:
    with pytest.raises(CliError) as error:
        from sensiplan.cli.outputs import prepare_output_dir

        prepare_output_dir("/proc/sensiplan-no-such-folder", "--out")
    assert str(error.value) == (
        "--out: cannot create the folder /proc/sensiplan-no-such-folder in /proc (the system "
        "reports 'no such file or directory' although the folder exists: its file system "
        "(proc) takes no new files)"
    )


# ----------------------------------------------------------------------------------------------
# A fuzzing review (session of 2026-12-21): outputs over inputs, links, empty paths, huge values.


def _copy_trajectory(tmp_path: Path) -> Path:
    copy = tmp_path / "traj.csv"
    copy.write_bytes(TRAJECTORY.read_bytes())
    return copy


def test_an_output_that_is_an_input_or_another_output_is_refused_before_work(
    tmp_path, capsys, monkeypatch
) -> None:
    """`tubes --out TRAJ` and `export --out TRAJ` destroyed their input; `tubes --out X --plot
    X` lost the CSV; `simulate --report SCENE` overwrote the scene. Each is refused in one line
    naming the option, and the input is left as it was."""
    _no_tubes_work(monkeypatch)
    traj = _copy_trajectory(tmp_path)
    before = traj.read_bytes()
    scene = tmp_path / "scene.toml"
    scene.write_text((Path(__file__).parent / "scenes" / "slot.toml").read_text())
    cases = [
        (["tubes", traj, "--out", traj], "--out: ", "is also this command's trajectory"),
        (["tubes", traj, "--out", tmp_path / "t.png", "--plot", tmp_path / "t.png"],
         "--plot: ", "is also the --out file"),
        (["export", traj, "--format", "px4", "--out", traj], "--out: ",
         "is also this command's trajectory"),
        (["simulate", traj, "--scene", scene, "--report", scene], "--report: ",
         "is also this command's scene-file"),
    ]
    for argv, option, text in cases:
        code, _, err = run_cli(argv, capsys)
        assert code == 2 and option in err and text in err and "\n" not in err.strip(), err
    assert traj.read_bytes() == before and "[[obstacles]]" in scene.read_text()


def test_a_link_or_an_empty_path_is_no_output(tmp_path, capsys, monkeypatch) -> None:
    """`export --out /dev/stdout` (a link) replaced the machine's /dev/stdout link by a file;
    `plan --out ""` wrote into the current folder. Both are refused."""
    _no_tubes_work(monkeypatch)
    target = tmp_path / "target.csv"
    target.write_text("keep\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    code, _, err = run_cli(["tubes", TRAJECTORY, "--out", link], capsys)
    assert code == 2 and "is a symbolic link" in err, err
    assert link.is_symlink() and target.read_text() == "keep\n"
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["plan", "window", "--out", ""], capsys)
    assert code == 2 and "argument --out: the path is empty" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.csv", "target.csv"]


def test_huge_numbers_in_a_trajectory_and_tiny_output_steps_are_refused(tmp_path) -> None:
    """A 1e308 cell passed the reader (export wrote inf coefficients and a 1e308 m setpoint);
    `simulate --output-step 1e-7` ran out of memory (45 GB) in a traceback."""
    lines = TRAJECTORY.read_text().splitlines()
    cells = lines[3].split(",")
    cells[1] = "1e308"
    bad = tmp_path / "huge.csv"
    bad.write_text("\n".join([*lines[:3], ",".join(cells), *lines[4:]]) + "\n")
    with pytest.raises(TrajectoryFileError, match=r"huge.csv: row 4, column 'x': value "
                       r"'1e308' is beyond \+-1e\+09"):
        read_desired_trajectory(bad)
    code = main(["simulate", str(TRAJECTORY), "--runs", "2", "--output-step", "1e-7",
                 "--out", str(tmp_path / "r.npz")])
    assert code == 2 and not (tmp_path / "r.npz").exists()


def test_export_refuses_a_plan_folder_without_result_json(tmp_path, capsys) -> None:
    """A plan stopped while writing removes result.json first (`plan`): its new trajectory.csv
    alone is not exported as a plan's; the CSV itself still can be."""
    folder = tmp_path / "plan"
    folder.mkdir()
    (folder / "trajectory.csv").write_bytes(TRAJECTORY.read_bytes())
    code, _, err = run_cli(["export", folder, "--format", "px4", "--out", tmp_path / "s.csv"],
                           capsys)
    assert code == 2 and "no result.json beside its trajectory.csv" in err, err
    code, _, err = run_cli(["export", folder / "trajectory.csv", "--format", "px4",
                            "--out", tmp_path / "s.csv"], capsys)
    assert code == 0, err


def test_a_scene_file_with_a_byte_order_mark_loads(tmp_path) -> None:
    from sensiplan.scenes import load_scene, scene_digest

    text = (Path(__file__).parent / "scenes" / "slot.toml").read_text()
    plain, marked = tmp_path / "plain.toml", tmp_path / "marked.toml"
    plain.write_text(text)
    marked.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert scene_digest(load_scene(marked)) == scene_digest(load_scene(plain))


def test_a_folder_of_another_command_is_refused_as_output(tmp_path, capsys) -> None:
    """A review benchmarked into a plan folder and planned into another command's folder: each
    output folder that holds another command's results (a benchmark's records, a dataset's
    manifest, a model's card, another command's result.json) is refused before any work."""
    folders = {"bench": ("records.jsonl", "{}\n"), "data": ("manifest.json", "{}"),
               "model": ("card.json", "{}"),
               "opt": ("result.json", json.dumps({"command": "sensiplan optimise"}))}
    for name, (marker, text) in folders.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / marker).write_text(text)
        code, _, err = run_cli(["plan", "window", "--out", tmp_path / name], capsys)
        assert code == 2 and f"{tmp_path / name} holds" in err and marker in err, err
    (tmp_path / "planned").mkdir()
    (tmp_path / "planned" / "result.json").write_text(json.dumps({"command": "sensiplan plan"}))
    code, _, err = run_cli(["benchmark", "window", "--out", tmp_path / "planned"], capsys)
    assert code == 2 and "holds the result of `sensiplan plan`" in err, err
