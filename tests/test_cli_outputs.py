"""Safe outputs (issue 10 item 5): --out checked before any work, locks, earlier files,
Ctrl-C and the documented exit statuses. Every refusal here happens before planning, so no
edge check is compiled."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
from helpers import one_line, run_cli

from sensiplan.cli import main
from sensiplan.cli.outputs import LOCK_NAME

TRAJECTORY = Path(__file__).resolve().parent.parent / "examples" / "maneuver.csv"



# ----------------------------------------------------------------------------------------------
# Unwritable --out, as a user whose file modes are enforced (root ignores them).


def _as_nobody() -> list[str]:
    """setpriv prefix running a command as nobody, or skip when that is impossible here."""
    setpriv = shutil.which("setpriv")
    if os.geteuid() != 0:
        pytest.skip("not root: cannot switch to the user nobody (the mode test needs it)")
    if setpriv is None:
        pytest.skip("setpriv (util-linux) is not installed: cannot run as the user nobody")
    prefix = [setpriv, "--reuid=nobody", "--regid=nogroup", "--clear-groups"]
    probe = subprocess.run([*prefix, sys.executable, "-c", "import sensiplan.cli"],
                           capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        pytest.skip(f"the user nobody cannot import sensiplan here: {probe.stderr[-300:]}")
    return prefix


REFUSALS = [
    (["plan", "window", "--out", "{dir}/plan"], "--out"),
    (["plan", "window", "--out", "{dir}"], "--out"),
    (["benchmark", "window", "--plans", "1", "--out", "{dir}/bench"], "--out"),
    (["tubes", str(TRAJECTORY), "--out", "{dir}/tubes.csv"], "--out"),
    (["simulate", str(TRAJECTORY), "--out", "{dir}/runs.npz"], "--out"),
    (["dataset", "--n", "2", "--out", "{dir}/data"], "--out"),
]

# Runs, as the user nobody, every command of REFUSALS in one process (one JAX import instead of
# six): main(argv) with its stdout and stderr captured, its time, and what is in the folder after.
_REFUSAL_RUNNER = textwrap.dedent("""
    import contextlib, io, json, os, sys, time
    from sensiplan.cli import main
    folder, commands = sys.argv[1], json.loads(sys.argv[2])
    report = []
    for argv in commands:
        out, err = io.StringIO(), io.StringIO()
        started = time.perf_counter()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
        report.append({"code": code, "out": out.getvalue(), "err": err.getvalue(),
                       "seconds": time.perf_counter() - started, "left": os.listdir(folder)})
    print(json.dumps(report))
""")


@pytest.fixture(scope="module")
def refusals() -> tuple[Path, list[dict]]:
    """The REFUSALS run as nobody against a folder owned by root, mode 0755, under a folder
    everybody can enter (and beside it a folder everybody can write, for numba's cache of the
    steering code): (the folder, one report per command)."""
    prefix = _as_nobody()
    base = Path(tempfile.mkdtemp(prefix="sensiplan-ro-", dir="/tmp"))
    try:
        base.chmod(0o755)
        folder = base / "results"
        folder.mkdir()
        folder.chmod(0o755)
        cache = base / "numba-cache"
        cache.mkdir()
        cache.chmod(0o777)
        commands = [[a.replace("{dir}", str(folder)) for a in argv] for argv, _ in REFUSALS]
        run = subprocess.run(
            [*prefix, sys.executable, "-c", _REFUSAL_RUNNER, str(folder), json.dumps(commands)],
            capture_output=True, text=True, timeout=300,
            env={**os.environ, "SENSIPLAN_JAX_CACHE": "off", "NUMBA_CACHE_DIR": str(cache)},
        )
        assert run.returncode == 0, run.stderr[-2000:]
        yield folder, json.loads(run.stdout.splitlines()[-1])
    finally:
        shutil.rmtree(base)


@pytest.mark.xdist_group("refusals")  # one worker, so one run of the module's fixture
@pytest.mark.parametrize("case", range(len(REFUSALS)),
                         ids=[f"{argv[0]}-{i}" for i, (argv, _) in enumerate(REFUSALS)])
def test_unwritable_out_is_refused_before_any_work(case, refusals) -> None:
    folder, reports = refusals
    (argv, option), report = REFUSALS[case], reports[case]
    assert report["code"] == 2, report
    line = one_line(report["err"])
    assert line.startswith(f"sensiplan {argv[0]}: error: {option}: ")
    assert str(folder) in line and "permission denied" in line
    assert report["out"] == ""
    assert report["left"] == [], "nothing is left behind"
    assert report["seconds"] < 60, f"the refusal took {report['seconds']:.1f} s"


def test_out_naming_a_file_or_crossing_a_file_is_refused(tmp_path, capsys) -> None:
    existing = tmp_path / "result.txt"
    existing.write_text("keep me")
    code, out, err = run_cli(["plan", "window", "--out", existing], capsys)
    assert code == 2 and out == ""
    assert one_line(err) == (
        f"sensiplan plan: error: --out: {existing} is a file, not a folder; give a folder path"
    )
    code, _, err = run_cli(["plan", "window", "--out", existing / "sub"], capsys)
    assert code == 2
    assert one_line(err) == (
        f"sensiplan plan: error: --out: cannot create the folder {existing / 'sub'}: "
        f"{existing} is a file, not a folder"
    )
    code, _, err = run_cli(["tubes", TRAJECTORY, "--out", existing / "tubes.csv"], capsys)
    assert code == 2 and f"{existing} is a file, not a folder" in one_line(err)
    code, _, err = run_cli(["tubes", TRAJECTORY, "--out", tmp_path], capsys)
    assert code == 2 and "is a folder; give a file name" in one_line(err)
    assert existing.read_text() == "keep me"


# ----------------------------------------------------------------------------------------------
# Locks.

_HOLDER = textwrap.dedent("""
    import fcntl, json, os, socket, sys, time
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o666)
    if sys.argv[2] == "flock":
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.write(fd, json.dumps({"pid": os.getpid(), "command": "sensiplan plan",
                             "host": socket.gethostname(), "started": "now"}).encode())
    print("ready", flush=True)
    time.sleep(120)
""")


@pytest.fixture
def lock_holder():
    """Start a live process holding (mode "flock") or only naming (mode "pid") a lock file."""
    processes = []

    def start(lock_path: Path, mode: str) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(lock_path), mode],
                                stdout=subprocess.PIPE, text=True)
        processes.append(proc)
        assert proc.stdout.readline().strip() == "ready"
        return proc

    yield start
    for proc in processes:
        proc.kill()
        proc.wait()


@pytest.mark.parametrize("mode", ["flock", "pid"])
def test_busy_out_folder_is_refused(tmp_path, capsys, lock_holder, mode) -> None:
    out = tmp_path / "plan"
    out.mkdir()
    holder = lock_holder(out / LOCK_NAME, mode)
    code, stdout, err = run_cli(["plan", "window", "--out", out], capsys)
    assert code == 2 and stdout == ""
    line = one_line(err)
    assert line.startswith(f"sensiplan plan: error: --out: the folder {out} is in use by "
                           f"another run (pid {holder.pid}, sensiplan plan, started now;")
    assert (out / LOCK_NAME).exists(), "the other run's lock is left alone"
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]


def test_busy_out_file_is_refused(tmp_path, capsys, lock_holder) -> None:
    holder = lock_holder(tmp_path / ".tubes.csv.lock", "flock")
    code, _, err = run_cli(["tubes", TRAJECTORY, "--out", tmp_path / "tubes.csv"], capsys)
    assert code == 2
    assert f"the file {tmp_path / 'tubes.csv'} is in use by another run (pid {holder.pid}" in (
        one_line(err))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_lock_is_taken_over_with_a_note_and_released_on_error(tmp_path, capsys) -> None:
    pid = _dead_pid()
    lock = tmp_path / ".tubes.csv.lock"
    lock.write_text(json.dumps({"pid": pid, "command": "sensiplan tubes", "started": "then",
                                "host": os.uname().nodename}))
    broken = tmp_path / "broken.csv"
    broken.write_text("t,x\n0,1\n")
    code, _, err = run_cli(["tubes", broken, "--out", tmp_path / "tubes.csv"], capsys)
    assert code == 2
    note, error = err.splitlines()
    assert note == (f"sensiplan tubes: note: took over the stale lock {lock} of pid {pid} "
                    "(sensiplan tubes, started then), which no longer runs")
    assert error.startswith(f"sensiplan tubes: error: {broken}")
    assert not lock.exists(), "the lock is released when the command fails"


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs /proc")
def test_a_lock_whose_pid_now_belongs_to_another_process_is_stale(tmp_path, capsys) -> None:
    """After a kill -9 the recorded pid can be reused (a review: `sleep` got it, and the folder
    was refused as "in use by another run ... wait for it to end"). The lock records the
    process's start time; a live pid that started at another time is another process, so the
    lock is taken over; with the recorded start time it is the owner, and the output refused."""
    from sensiplan.cli.outputs import _process_start_ticks

    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = tmp_path / ".tubes.csv.lock"
        broken = tmp_path / "broken.csv"
        broken.write_text("t,x\n0,1\n")
        record = {"pid": other.pid, "command": "sensiplan tubes", "started": "then",
                  "host": os.uname().nodename}
        own = _process_start_ticks(other.pid)
        assert own is not None
        lock.write_text(json.dumps({**record, "pid_start_ticks": own}))
        code, _, err = run_cli(["tubes", broken, "--out", tmp_path / "tubes.csv"], capsys)
        assert code == 2 and "is in use by another run" in err and "delete the lock file" in err
        lock.write_text(json.dumps({**record, "pid_start_ticks": own - 100}))
        code, _, err = run_cli(["tubes", broken, "--out", tmp_path / "tubes.csv"], capsys)
        assert code == 2 and "took over the stale lock" in err, err
        assert not lock.exists()
    finally:
        other.kill()
        other.wait()


def test_lock_is_released_on_ctrl_c_with_one_line(tmp_path, capsys, monkeypatch) -> None:
    import sensiplan.cli.common as common

    def interrupted(path):
        assert (tmp_path / ".tubes.csv.lock").exists(), "the lock is held while working"
        raise KeyboardInterrupt

    monkeypatch.setattr(common, "load_trajectory", interrupted)
    monkeypatch.setattr("sensiplan.cli.tubes.load_trajectory", interrupted)
    code, out, err = run_cli(["tubes", TRAJECTORY, "--out", tmp_path / "tubes.csv"], capsys)
    assert code == 130 and out == ""
    assert one_line(err) == "sensiplan tubes: interrupted"
    assert list(tmp_path.iterdir()) == []


def test_a_second_run_after_the_first_ends_takes_the_folder(tmp_path, capsys) -> None:
    broken = tmp_path / "broken.csv"
    broken.write_text("t,x\n0,1\n")
    for _ in range(2):
        code, _, err = run_cli(["tubes", broken, "--out", tmp_path / "o" / "t.csv"], capsys)
        assert code == 2 and "note" not in err and "in use" not in err
        assert not (tmp_path / "o").exists(), "the folder it made is removed when left empty"
    (tmp_path / "o").mkdir()
    code, _, err = run_cli(["tubes", broken, "--out", tmp_path / "o" / "t.csv"], capsys)
    assert code == 2 and (tmp_path / "o").is_dir(), "a folder the user made is kept"


# ----------------------------------------------------------------------------------------------
# Files of earlier runs.


def test_only_unchanged_files_of_an_earlier_run_are_removed(tmp_path) -> None:
    from sensiplan.cli.outputs import file_manifest, recorded_outputs, remove_unchanged_outputs

    (tmp_path / "trajectory.csv").write_text("old plan")
    (tmp_path / "tubes.csv").write_text("old tubes")
    manifest = file_manifest(tmp_path, ["trajectory.csv", "tubes.csv", "plan.png"])
    assert manifest == {
        "trajectory.csv": hashlib.sha256(b"old plan").hexdigest(),
        "tubes.csv": hashlib.sha256(b"old tubes").hexdigest(),
    }
    (tmp_path / "result.json").write_text(json.dumps({"files": manifest}))
    (tmp_path / "tubes.csv").write_text("fresh tubes of another run")
    (tmp_path / "plan.png").write_text("a figure nobody recorded")
    recorded = recorded_outputs(tmp_path / "result.json")
    removed = remove_unchanged_outputs(tmp_path, recorded,
                                       ["trajectory.csv", "tubes.csv", "plan.png"])
    assert removed == ["trajectory.csv"]
    assert (tmp_path / "tubes.csv").read_text() == "fresh tubes of another run"
    assert (tmp_path / "plan.png").exists()
    assert recorded_outputs(tmp_path / "missing.json") == {}
    (tmp_path / "bad.json").write_text("[1, 2")
    assert recorded_outputs(tmp_path / "bad.json") == {}


# ----------------------------------------------------------------------------------------------
# Ctrl-C and exit statuses.


def test_ctrl_c_during_a_status_line_ends_the_line_first(tmp_path, capsys, monkeypatch) -> None:
    import sensiplan.experiments.benchmark as benchmark

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(benchmark, "warm_up", interrupted)
    code, out, err = run_cli(["plan", "window", "--out", tmp_path / "o"], capsys)
    assert code == 130 and out == ""
    assert err.endswith(" ...\nsensiplan plan: interrupted\n"), repr(err)
    assert "Traceback" not in err
    assert not (tmp_path / "o" / LOCK_NAME).exists()


def test_ctrl_c_in_benchmark_gives_one_line_and_no_tqdm_traceback(
    tmp_path, capsys, monkeypatch
) -> None:
    import sensiplan.experiments.benchmark as benchmark

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(benchmark, "warm_up", lambda *a, **k: 0.0)
    monkeypatch.setattr(benchmark, "plan_once", interrupted)
    code, out, err = run_cli(["benchmark", "window", "--planners", "rrt", "--plans", "1",
                           "--out", tmp_path / "b"], capsys)
    assert code == 130 and out == ""
    assert err.endswith("\nsensiplan benchmark: interrupted\n") and "Traceback" not in err
    assert not (tmp_path / "b" / LOCK_NAME).exists()


def test_exit_statuses_are_documented_in_the_help(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert ("Exit status: 0 solved (or done), 1 no solution, 2 bad input (options, input files, "
            "an output that cannot be written or is in use by another run), 130 interrupted "
            "(Ctrl-C), 143 terminated (SIGTERM).") in text


def test_sigterm_ends_a_run_like_ctrl_c_with_status_143(tmp_path) -> None:
    """`timeout` and job schedulers send SIGTERM: the run ends with one line and status 143, its
    lock is released and the output folder it created (still empty) is removed. In its own
    process (the signal goes to the whole process)."""
    out = tmp_path / "new" / "plan"
    script = textwrap.dedent(f"""
        import os, signal, sys, time
        import sensiplan.experiments.benchmark as benchmark

        def work(*args, **kwargs):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(10)
            raise AssertionError("not terminated")

        benchmark.warm_up = work
        from sensiplan.cli import main
        sys.exit(main(["plan", "window", "--out", {str(out)!r}]))
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "SENSIPLAN_JAX_CACHE": "off"},
                         preexec_fn=lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL))
    assert run.returncode == 143, (run.returncode, run.stderr[-2000:])
    assert run.stderr.endswith("sensiplan plan: terminated (SIGTERM)\n"), run.stderr[-500:]
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "new").exists(), "the folders the run created are removed"


def test_ctrl_c_swallowed_by_a_finaliser_still_stops_the_run(tmp_path) -> None:
    """Python only reports a KeyboardInterrupt raised in a __del__ or gc callback; main raises
    it again so that the command stops (observed: a Ctrl-C in a JAX gc callback). Run in its
    own process, so that neither pytest's unraisable-exception hook nor its workers' signal
    handling stand in between."""
    script = textwrap.dedent(f"""
        import sys, time
        import sensiplan.cli.tubes as tubes

        class Finaliser:
            def __del__(self):
                raise KeyboardInterrupt

        def work(path):
            Finaliser()  # collected at once: its KeyboardInterrupt is "unraisable"
            time.sleep(10)
            raise AssertionError("not interrupted")

        tubes.load_trajectory = work
        from sensiplan.cli import main
        sys.exit(main(["tubes", {str(TRAJECTORY)!r}, "--out", {str(tmp_path / "t.csv")!r}]))
    """)
    # pytest workers may ignore SIGINT, and an ignored signal stays ignored across exec: give
    # the command the default disposition a terminal would
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "SENSIPLAN_JAX_CACHE": "off"},
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # without the hook the sleep ends and the AssertionError exits with 1 and a traceback
    assert run.returncode == 130, (run.returncode, run.stderr[-2000:])
    assert one_line(run.stderr) == "sensiplan tubes: interrupted"


def test_results_become_json_one_way_with_null_for_non_finite_numbers() -> None:
    """One conversion for result.json, npz metadata and the benchmark's records (there were
    two: one wrote NaN as null, the other as the string 'nan')."""
    import jax.numpy as jnp
    import numpy as np

    from sensiplan.atomic import to_jsonable
    from sensiplan.cli import common
    from sensiplan.experiments import benchmark

    value = {"a": float("nan"), "b": np.float32(np.inf), "c": jnp.array([1.0, jnp.nan]),
             "d": Path("x") / "y", "e": (np.int64(3), np.bool_(True)), 4: None}
    assert to_jsonable(value) == {"a": None, "b": None, "c": [1.0, None], "d": "x/y",
                                  "e": [3, True], "4": None}
    assert common.to_jsonable is to_jsonable and benchmark.to_jsonable is to_jsonable


@pytest.mark.parametrize("argv", [["tubes", "examples/maneuver.csv", "--out"],
                                  ["simulate", "examples/maneuver.csv", "--out"],
                                  ["tubes", "examples/maneuver.csv", "--out", "t.csv", "--plot"]])
def test_an_output_file_ending_in_a_slash_is_refused(argv, tmp_path, capsys) -> None:
    # Path() drops the slash: `--out results/` was written as a file named results
    code, _, err = run_cli([*argv, f"{tmp_path}/results/"], capsys)
    assert code == 2 and "ends in a slash, which names a folder" in one_line(err)
    assert not (tmp_path / "results").exists()
