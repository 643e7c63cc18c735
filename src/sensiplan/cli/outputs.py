"""Output paths of the sub-commands: checked before any work starts, locked while a run writes.

``prepare_output_dir(path, option)`` creates the folder if it is missing and refuses, with a
``CliError`` (one line naming the path and why, exit status 2): a path that names an existing
file, a file in place of one of its parent folders, a folder that cannot be created, and a
folder this process cannot write into. Writing is tested by creating and removing a probe file,
which also catches a read-only mount and holds for root (who ignores file modes).
``prepare_output_file(path, option)`` does the same for the folder of an output file and refuses
a path that is a folder or another non-regular file (a device, a pipe).

Both then lock the output: ``DIR/.sensiplan.lock`` for a folder, ``.NAME.lock`` beside a file.
The lock is an ``fcntl.flock`` on that file, which records the owner's pid, command, host and
start time (and, where /proc exists, the process's start time since boot). A second run refuses
the output (``CliError``) while the flock is held or while the recorded process is alive on this
host (a live pid whose start time differs from the recorded one is another process that reused
the pid). A lock file whose flock is free and whose pid no longer runs
was left by a run that was killed: it is taken over with a note on stderr. ``release_locks()``
removes the lock files this process holds, then the folders this process created that are
still empty (a run refused after its checks, such as a scene whose parameters are not physical,
leaves no empty output folder behind); ``sensiplan.cli.main`` calls it when the command ends,
however it ends (result, error, Ctrl-C).

``file_manifest`` / ``recorded_outputs`` / ``remove_unchanged_outputs`` let a command remove
the files an earlier run of it wrote (listed with their SHA-256 in its result file) without
touching files it did not write.
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import hashlib
import json
import os
import socket
import sys
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sensiplan.cli import CliError

LOCK_NAME = ".sensiplan.lock"
#: What the lock records as the owner's command; ``sensiplan.cli.main`` sets it.
current_command = "sensiplan"


@dataclass
class _HeldLock:
    path: Path
    fd: int


_HELD: list[_HeldLock] = []
#: Folders this process created (parents before children), removed at the end if still empty.
_CREATED: list[Path] = []
#: The files this command reads ({resolved path: what}) and the output files it prepared
#: ({resolved path: option}): an output may be neither (a review's `export --out` on its input
#: CSV destroyed it; `tubes --out X --plot X` lost the CSV).
_INPUTS: dict[Path, str] = {}
_OUTPUTS: dict[Path, str] = {}


def register_inputs(**inputs: str | os.PathLike[str] | None) -> None:
    """Note the files the command reads (``what=path``; None skipped), so that no output
    option names one of them (``prepare_output_file`` refuses it)."""
    for what, path in inputs.items():
        if path is not None:
            _INPUTS[Path(path).resolve()] = what.replace("_", "-")


# ----------------------------------------------------------------------------------------------
# Checks.


def prepare_output_dir(path: str | os.PathLike[str], option: str = "--out",
                       lock: bool = True) -> Path:
    """Create the output folder ``path`` if needed, check that it can be written and lock it."""
    if not os.fspath(path).strip():  # Path("") is the current folder
        raise CliError(f"{option}: the path is empty; give a folder path")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CliError(f"{option}: {path} is a file, not a folder; give a folder path")
    if lock:
        _refuse_another_commands_folder(path, option)
    _make_folder(path, option)
    _check_writable(path, option)
    if lock:
        _acquire(path / LOCK_NAME, option, f"the folder {path}")
    return path


#: The file that marks a folder as another command's output, and the commands that may write
#: into such a folder (a review benchmarked into a plan folder and planned into other folders).
_FOLDER_MARKERS = {
    "records.jsonl": ("a benchmark", ("sensiplan benchmark",)),
    "manifest.json": ("a dataset", ("sensiplan dataset",)),
    "card.json": ("a GRU model", ("sensiplan train", "sensiplan evaluate-model")),
}


def _refuse_another_commands_folder(folder: Path, option: str) -> None:
    """Refuse (CliError) an output folder that holds another command's outputs: a benchmark's
    records, a dataset's manifest, a model's card, or a result.json that another command wrote
    (its ``command`` field)."""
    if not folder.is_dir():
        return
    for marker, (what, owners) in _FOLDER_MARKERS.items():
        if (folder / marker).is_file() and current_command not in owners:
            raise CliError(f"{option}: {folder} holds {what} ({marker}); give another folder")
    try:
        recorded = json.loads((folder / "result.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    command = recorded.get("command") if isinstance(recorded, dict) else None
    if isinstance(command, str) and command.startswith("sensiplan ") and (
            command != current_command):
        raise CliError(f"{option}: {folder} holds the result of `{command}` (result.json); give "
                       "another folder")


#: Files of another command's result folder that a command remakes from the folder's own
#: files (``sensiplan view DIR`` writes DIR/plan.html again, as `plan` documents).
_REWRITTEN_BY = {"sensiplan view": ("plan.html",)}


def _refuse_another_commands_file(path: Path, option: str) -> None:
    """Refuse (CliError) replacing an existing file that is part of another command's results:
    any file of a benchmark's, dataset's or model's folder or of a ROS 2 bag folder, and a
    result.json written by another command or a file its ``files`` records (a review replaced
    another plan's result.json and trajectory.csv with exports). New files may go anywhere."""
    if not path.is_file():
        return
    folder = path.parent
    for marker, (what, owners) in _FOLDER_MARKERS.items():
        if (folder / marker).is_file() and current_command not in owners:
            raise CliError(f"{option}: {path} belongs to {what} ({folder / marker}); give "
                           "another file")
    try:
        bag = "rosbag2_bagfile_information" in (folder / "metadata.yaml").read_text("utf-8")
    except (OSError, UnicodeDecodeError):
        bag = False
    if bag:
        raise CliError(f"{option}: {path} is part of the ROS 2 bag {folder} (metadata.yaml); "
                       "give another file")
    try:
        recorded = json.loads((folder / "result.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    if not isinstance(recorded, dict):
        return
    command, files = recorded.get("command"), recorded.get("files")
    if path.name in _REWRITTEN_BY.get(current_command, ()):
        return  # this command remakes that file of such a folder (view: plan.html)
    if (isinstance(command, str) and command.startswith("sensiplan ") and command != current_command
            and (path.name == "result.json" or (isinstance(files, dict) and path.name in files))):
        raise CliError(f"{option}: {path} is part of the result of `{command}` in {folder} "
                       "(its result.json records it); give another file")


def prepare_output_file(path: str | os.PathLike[str], option: str,
                        lock: bool = True) -> Path:
    """Create the folder of the output file ``path`` if needed, check that it can be written
    (a file there is replaced, unless it is part of another command's results; a folder or
    other non-regular file is refused) and lock it."""
    if not os.fspath(path).strip():  # Path("") is the current folder
        raise CliError(f"{option}: the path is empty; give a file name")
    if os.fspath(path).endswith(("/", os.sep)):  # Path() drops the slash that means a folder
        raise CliError(f"{option}: {os.fspath(path)} ends in a slash, which names a folder; "
                       "give a file name")
    path = Path(path)
    if path.is_dir():
        raise CliError(f"{option}: {path} is a folder; give a file name")
    if path.is_symlink():  # an atomic replace would put a file in place of the link itself
        raise CliError(f"{option}: {path} is a symbolic link (to {os.readlink(path)}); give "
                       "the file itself")
    if path.exists() and not path.is_file():
        raise CliError(f"{option}: {path} exists and is not a regular file")
    resolved = path.resolve()
    if resolved in _INPUTS:
        raise CliError(f"{option}: {path} is also this command's {_INPUTS[resolved]}, which "
                       "writing it would destroy; give another file")
    _refuse_another_commands_file(path, option)
    if _OUTPUTS.get(resolved, option) != option:
        raise CliError(f"{option}: {path} is also the {_OUTPUTS[resolved]} file; give "
                       "another file")
    _OUTPUTS[resolved] = option
    folder = path.parent
    _make_folder(folder, option)
    _check_writable(folder, option)
    if lock:
        _acquire(folder / f".{path.name}.lock", option, f"the file {path}")
    return path


def _make_folder(folder: Path, option: str) -> None:
    try:
        # level by level, so that only the folders this process made count as its own (one
        # that another run creates meanwhile is not; a failure keeps the levels made so far)
        for level in [*reversed(folder.parents), folder]:
            if level.is_dir():
                continue
            try:
                level.mkdir()
            except FileExistsError:
                if not level.is_dir():
                    raise
                continue
            _CREATED.append(level.absolute())
    except OSError as error:
        blocker = _file_in_the_way(folder)
        if blocker is not None:
            raise CliError(
                f"{option}: cannot create the folder {folder}: {blocker} is a file, not a folder"
            ) from error
        ancestor = _existing_ancestor(folder)
        if error.errno == errno.ENOENT and ancestor.is_dir():
            raise CliError(f"{option}: cannot create the folder {folder} in {ancestor} "
                           f"({_no_new_files(ancestor)})") from error
        raise CliError(
            f"{option}: cannot create the folder {folder} ({_why(error)} in {ancestor})"
        ) from error


def _check_writable(folder: Path, option: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".sensiplan-write-test-", dir=folder)
    except OSError as error:
        why = _no_new_files(folder) if error.errno == errno.ENOENT else _why(error)
        raise CliError(f"{option}: cannot write into the folder {folder} ({why})") from error
    os.close(fd)
    os.unlink(probe)


def _file_in_the_way(folder: Path) -> Path | None:
    for candidate in [*reversed(folder.parents), folder]:
        if candidate.exists() and not candidate.is_dir():
            return candidate
    return None


def _existing_ancestor(folder: Path) -> Path:
    for candidate in folder.parents:
        if candidate.exists():
            return candidate
    return Path(folder.anchor or ".")


def _no_new_files(folder: Path) -> str:
    """Why creating a file in the existing ``folder`` failed with ENOENT: a virtual file
    system (/proc, /sys) reports "no such file or directory" for a name it does not provide,
    which read alone says that the folder is missing."""
    kind = _file_system_type(folder)
    return ("the system reports 'no such file or directory' although the folder exists: its "
            f"file system{f' ({kind})' if kind else ''} takes no new files")


def _file_system_type(folder: Path) -> str | None:
    """The type of the file system ``folder`` is on (from /proc/self/mounts), None if unknown."""
    try:
        mounts = Path("/proc/self/mounts").read_text(encoding="utf-8").splitlines()
    except OSError:
        return None
    target = os.path.realpath(folder)
    best, kind = "", None
    for line in mounts:
        fields = line.split()
        if len(fields) < 3:
            continue
        point = fields[1].replace("\\040", " ")
        inside = target == point or target.startswith(point.rstrip("/") + "/")
        if inside and len(point) >= len(best):
            best, kind = point, fields[2]
    return kind


def _why(error: OSError) -> str:
    text = error.strerror or str(error)
    return text[:1].lower() + text[1:]


# ----------------------------------------------------------------------------------------------
# Locks.


def _acquire(lock_path: Path, option: str, what: str) -> None:
    """Take the lock file ``lock_path`` for this process (see the module docstring)."""
    if any(held.path == lock_path for held in _HELD):
        return  # this run holds it already (e.g. --out and --report naming one file)
    for _ in range(5):
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as error:
            raise CliError(f"{option}: cannot create the lock file {lock_path} "
                           f"({_why(error)})") from error
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            owner = _read_record(fd)
            os.close(fd)
            if error.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise CliError(f"{option}: cannot lock {lock_path} ({_why(error)})") from error
            busy = _busy_message(option, what, lock_path, owner, flock_held=True)
            raise CliError(busy) from None
        if not _same_file(fd, lock_path):  # removed by its owner between our open and flock
            os.close(fd)
            continue
        owner = _read_record(fd)
        pid = owner.get("pid") if owner else None
        if isinstance(pid, int) and pid != os.getpid():
            if owner.get("host") == socket.gethostname() and _pid_alive(
                pid, owner.get("pid_start_ticks")
            ):
                os.close(fd)
                raise CliError(_busy_message(option, what, lock_path, owner))
            print(
                f"{current_command}: note: took over the stale lock {lock_path} of pid {pid} "
                f"({owner.get('command', 'sensiplan')}, started {owner.get('started', '?')}), "
                "which no longer runs",
                file=sys.stderr,
            )
        _write_record(fd)
        _HELD.append(_HeldLock(lock_path, fd))
        return
    raise CliError(f"{option}: cannot lock {lock_path} (it keeps being removed and recreated)")


def release_locks() -> None:
    """Remove the lock files this process holds and drop their flocks, then the folders this
    process created that are empty now (children first; a folder holding anything stays)."""
    while _HELD:
        held = _HELD.pop()
        try:
            if _same_file(held.fd, held.path):
                held.path.unlink()
        except OSError:
            pass
        finally:
            os.close(held.fd)
    _INPUTS.clear()
    _OUTPUTS.clear()
    while _CREATED:
        folder = _CREATED.pop()
        try:
            folder.rmdir()  # only succeeds on an empty folder
        except OSError:
            pass


def held_locks() -> list[Path]:
    """The lock files this process holds."""
    return [held.path for held in _HELD]


def _busy_message(option: str, what: str, lock_path: Path, owner: Mapping[str, Any],
                  flock_held: bool = False) -> str:
    """The refusal of a busy output. Only where the flock is free (the recorded process is
    alive but holds no lock: another host's view, or a pid reused by a process /proc could not
    tell apart) can the lock be stale, and the message says when deleting it is safe."""
    pid = owner.get("pid", "?") if owner else "?"
    command = owner.get("command", "a sensiplan run") if owner else "a sensiplan run"
    started = owner.get("started", "?") if owner else "?"
    return (
        f"{option}: {what} is in use by another run (pid {pid}, {command}, started {started}; "
        f"lock {lock_path}); wait for it to end or choose another output"
        + ("" if flock_held else " (if no such run is going on, that run was killed and its pid "
           "reused: delete the lock file)")
    )


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except OSError:
        return False


def _pid_alive(pid: int, start_ticks: int | None = None) -> bool:
    """Whether process ``pid`` runs; with ``start_ticks`` (the recorded owner's start time,
    ``_process_start_ticks``) also whether it is that process: after a kill -9 the pid may
    belong to another process by now (where /proc is unreadable, any live pid counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process
    except OSError:
        return False
    now = _process_start_ticks(pid)
    return not (isinstance(start_ticks, int) and now is not None and now != start_ticks)


def _process_start_ticks(pid: int) -> int | None:
    """Start time of process ``pid`` in clock ticks since boot (field 22 of /proc/PID/stat, read
    after the command name, which may hold spaces and parentheses); None without /proc."""
    try:
        with open(f"/proc/{pid}/stat", encoding="utf-8", errors="replace") as handle:
            text = handle.read()
        return int(text[text.rindex(")") + 2 :].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _read_record(fd: int) -> dict[str, Any]:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = os.read(fd, 4096)
        record = json.loads(data.decode("utf-8")) if data.strip() else {}
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def _write_record(fd: int) -> None:
    record = {
        "pid": os.getpid(),
        "pid_start_ticks": _process_start_ticks(os.getpid()),
        "command": current_command,
        "host": socket.gethostname(),
        "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, (json.dumps(record) + "\n").encode("utf-8"))


# ----------------------------------------------------------------------------------------------
# Files written by a run.


def file_manifest(folder: str | os.PathLike[str], names: Iterable[str]) -> dict[str, str]:
    """{name: hex SHA-256} of the files ``names`` present in ``folder``."""
    folder = Path(folder)
    manifest = {}
    for name in names:
        path = folder / name
        if path.is_file():
            manifest[name] = _sha256(path)
    return manifest


def recorded_outputs(result_path: str | os.PathLike[str]) -> dict[str, str]:
    """The ``files`` manifest ({name: SHA-256}) of an earlier result JSON; {} when the file is
    missing, unreadable or has none."""
    try:
        files = json.loads(Path(result_path).read_text(encoding="utf-8")).get("files")
    except (OSError, ValueError, AttributeError):
        return {}
    if not isinstance(files, dict):
        return {}
    return {str(k): str(v) for k, v in files.items() if isinstance(v, str)}


def check_recorded_outputs(folder: str | os.PathLike[str], names: Iterable[str]) -> None:
    """Refuse (CliError) a result folder whose files are not those its result.json recorded:
    each of ``names`` present must have the SHA-256 the ``files`` manifest lists (a run stopped
    while writing, or a file replaced by hand, would pair one run's trajectory with another
    run's verdict; a result.json of a plan without a solution lists none). A result.json that
    cannot be read as a JSON object is refused (a damaged record vouches for nothing); a folder
    without result.json, or a result.json without a manifest (older versions), is not
    checked."""
    from sensiplan.cli import CliError

    folder = Path(folder)
    record = folder / "result.json"
    if not record.exists():
        return
    try:
        result = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise CliError(f"{record}: not a readable JSON file ({error}); plan again into this "
                       "folder or into a new one") from None
    if not isinstance(result, dict):
        raise CliError(f"{record}: not a result record (a JSON {type(result).__name__}, not an "
                       "object); plan again into this folder or into a new one")
    files = result.get("files")
    if not isinstance(files, dict):
        return  # no manifest: an older version's result.json
    # an empty manifest (a plan without a solution) lists no file: any trajectory.csv present
    # belongs to another run
    recorded = recorded_outputs(folder / "result.json")
    for name in names:
        path = folder / name
        if not path.is_file():
            continue
        if name not in recorded or _sha256(path) != recorded[name]:
            raise CliError(
                f"{path}: not the file {folder / 'result.json'} records "
                + ("(it lists none of that name)" if name not in recorded else "(SHA-256 differs)")
                + ": the folder mixes two runs (one stopped while writing?) or the file was "
                "replaced; plan again into this folder or into a new one"
            )


def remove_unchanged_outputs(folder: str | os.PathLike[str], recorded: Mapping[str, str],
                             names: Iterable[str]) -> list[str]:
    """Remove each of ``names`` that ``recorded`` lists and whose bytes still have the recorded
    SHA-256 (a file rewritten since, or never recorded, is kept); returns the removed names."""
    folder = Path(folder)
    removed = []
    for name in names:
        path = folder / name
        if name in recorded and path.is_file() and _sha256(path) == recorded[name]:
            path.unlink(missing_ok=True)
            removed.append(name)
    return removed


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
