"""Training data for the tube network: random obstacle-free trajectories with exact tubes.

A dataset directory holds `manifest.json` and shards `shard_00000.npz`, ... Shard k holds the
trajectories with indices [k * shard_size, (k + 1) * shard_size) (the last one fewer).

Trajectory `i` of a dataset with seed `S` depends only on (S, i, profile): its random numbers
come from `numpy.random.default_rng([S, i, profile_id])`. A killed run therefore resumes by
generating only the shards the manifest does not list, and the result is the same as an
uninterrupted run. Shards and the manifest are written to a temporary file and `os.replace`d.

How a trajectory is made (paper Sect. V-B, "random tree branches"): the robot starts at rest at a
random position and yaw; then, until the trajectory lasts `duration_s`, a random flat state is
drawn (`StateSampler`: uniform position, velocities/accelerations within the bounds, jerk
feasible), a Kinospline is steered from the current state to it and cut after an extension time
drawn uniformly in `extension_s` (like an RRT extension; the cut end keeps its velocity and
acceleration and is the next segment's start). The joined desired trajectory is simulated once
with the exact sensitivity (eq. 3, Pi(0) = 0) under nominal parameters and gains.

Two profiles:
* "train": workspace 10 x 10 x 4 m, extension 0.5..2.5 s (short, tree-like edges).
* "test": workspace 16 x 16 x 6 m and no extension cut (each segment runs to its random goal
  unless the 15 s end comes first): long point-to-point manoeuvres with cruise phases up to the
  5 m/s bound, much faster than in training, and far fewer direction changes.

Shard arrays (B trajectories, padded to P samples; `length` gives the real count):
    index (B,) int64, length (B,) int32, t_s (B, P) float64 [s],
    inputs (B, P, 7) float32 [vx, vy, vz, yaw_rate, ax, ay, az] (the "world" feature set),
    reference (B, P, REF_DIM) float64 the packed desired states (dynamics/system.py layout:
    position, velocity, acceleration, jerk, yaw, yaw rate, yaw acceleration, snap), from which
    `load_dataset` computes any feature set (format 2; `add_references` adds it to a format-1
    dataset without simulating),
    labels (B, P, 11) float32 [r_x, r_y, r_z (m), u1..u4, r_u1..r_u4 ((rad/s)^2)],
    position (B, P, 3) float32 nominal simulated position [m],
    num_segments (B,) int32, boundary (B, S) int32 sample index where each segment ends (-1 pad),
    waypoints (B, S + 1, 12) float64 flat states at the start and each segment end,
    boundary_q (B, S, 13) float64, boundary_Pi (B, S, 13, 6) float64: the exact rollout state a
    child node inherits at each segment end (the carried-over conditions of chained prediction).
Padded samples repeat the last real one (the rollout contract's zero-length intervals).
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sensiplan.atomic import atomic_open
from sensiplan.learning.gru import features_from_reference

MANIFEST_FILE = "manifest.json"
FORMAT_VERSION = 2  # 2: shards hold the desired reference
PROFILES = {"train": 0, "test": 1}
SAMPLE_TIME_S = 0.05
PAD_MULTIPLE = 32
#: Columns of the shards' "reference" array (dynamics/system.py layout, REF_DIM = 18).
REFERENCE_NAMES = ["x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "jx", "jy", "jz", "yaw",
                   "yaw_rate", "yaw_acc", "sx", "sy", "sz"]


class DatasetError(ValueError):
    """A dataset directory that cannot be used or extended (message names file and field)."""


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that determines a dataset's content (stored in the manifest).

    n: number of trajectories; seed; profile "train" | "test"; duration_s [s];
    workspace_min/max (3,) [m]; extension_s (lo, hi) [s] or None (no cut);
    shard_size: trajectories per shard; max_step_s: RK4 step of the rollout [s];
    sample_time_s: desired-state spacing [s]; bounds: SteeringBounds as a dict;
    delta_p (6,) / gains (12,): None = the quadrotor's reference values; steering: a name of
    ``sensiplan.steering.STEERING_METHODS`` (segments are cut where the jerk is 0 when the
    steering bounds snap).
    """

    n: int
    seed: int
    profile: str = "train"
    duration_s: float = 15.0
    workspace_min: tuple[float, float, float] = (-5.0, -5.0, 0.0)
    workspace_max: tuple[float, float, float] = (5.0, 5.0, 4.0)
    extension_s: tuple[float, float] | None = (0.5, 2.5)
    shard_size: int = 32
    max_step_s: float = 0.01
    sample_time_s: float = SAMPLE_TIME_S
    bounds: dict = field(default_factory=dict)
    delta_p: tuple[float, ...] | None = None
    gains: tuple[float, ...] | None = None
    steering: str = "kinospline"

    def make_system(self):
        """The quadrotor with this dataset's delta_p and gains (None = the reference values);
        one object per (delta_p, gains), so the jitted rollout compiles once per process."""
        return _cached_system(self.delta_p, self.gains)

    @staticmethod
    def for_profile(n: int, seed: int, profile: str, **overrides) -> DatasetConfig:
        """The standard configuration of a profile ("train" or "test"), see module docstring."""
        from sensiplan.steering import SteeringBounds

        if profile not in PROFILES:
            raise DatasetError(f"profile must be one of {sorted(PROFILES)}, got {profile!r}")
        base: dict = {"bounds": SteeringBounds.default().to_dict()}
        if profile == "test":
            base.update(workspace_min=(-8.0, -8.0, 0.0), workspace_max=(8.0, 8.0, 6.0),
                        extension_s=None)
        base.update(overrides)
        return DatasetConfig(n=int(n), seed=int(seed), profile=profile, **base)

    def content_key(self) -> dict:
        """The fields that must match for two runs to write the same trajectories (not n)."""
        d = asdict(self)
        d.pop("n")
        return json.loads(json.dumps(d))  # tuples -> lists, as stored in JSON

    def shard_ranges(self) -> list[tuple[int, int]]:
        return [(s, min(s + self.shard_size, self.n)) for s in range(0, self.n, self.shard_size)]


@functools.lru_cache(maxsize=8)
def _cached_system(delta_p: tuple | None, gains: tuple | None):
    from sensiplan.dynamics.quadrotor import make_quadrotor_system

    return make_quadrotor_system(
        delta_p=None if delta_p is None else np.asarray(delta_p, float),
        gains=None if gains is None else np.asarray(gains, float),
    )


def code_version() -> dict:
    """sensiplan version and, when run from a git checkout, the commit (with a dirty flag)."""
    import sensiplan
    from sensiplan.provenance import source_revision

    info = {"sensiplan": sensiplan.__version__, **source_revision()}
    import equinox
    import jax

    info["jax"] = jax.__version__
    info["equinox"] = equinox.__version__
    info["numpy"] = np.__version__
    return info


def atomic_write_bytes(path: Path, write: Callable) -> None:
    """Call write(file_object) on a temp file beside `path`, then os.replace it into place."""
    with atomic_open(path) as f:
        write(f)


def atomic_write_json(path: Path, data: dict) -> None:
    atomic_write_bytes(path, lambda f: f.write((json.dumps(data, indent=2) + "\n").encode()))


# --------------------------------------------------------------------------- trajectories
def _cut(traj, limit_s: float, allowed):
    """The first samples of `traj` up to `limit_s` after its start (at least two samples), cut
    at an allowed sample (``DesiredTrajectory.cut_index``)."""
    k = traj.cut_index(limit_s, allowed)
    return traj if k is None else traj.slice(0, k + 1)


def random_desired_trajectory(config: DatasetConfig, index: int, steering=None):
    """Trajectory `index` of the dataset `config`: (DesiredTrajectory, boundary sample indices,
    waypoint flat-state vectors (S + 1, 12)). Deterministic in (seed, index, profile)."""
    from sensiplan.steering import FlatState, StateSampler, SteeringBounds, make_steering
    from sensiplan.trajectory import DesiredTrajectory

    bounds = SteeringBounds(**config.bounds) if config.bounds else SteeringBounds.default()
    if steering is None:
        steering = make_steering(config.steering, bounds, sample_time_s=config.sample_time_s)
    rng = np.random.default_rng([config.seed, index, PROFILES[config.profile]])
    wmin = np.asarray(config.workspace_min, float)
    wmax = np.asarray(config.workspace_max, float)
    sampler = StateSampler(wmin, wmax, bounds, seed=int(rng.integers(2**31 - 1)))
    yaw0 = float(rng.uniform(-np.pi, np.pi))
    current = FlatState.from_position(rng.uniform(wmin, wmax), yaw=yaw0)
    waypoints = [current.vector.copy()]
    parts = []
    boundaries = []
    elapsed = 0.0
    samples = 1
    while elapsed < config.duration_s - 1e-9:
        for _attempt in range(100):
            goal = sampler.sample()
            segment = steering.steer(current, goal)
            if segment is not None and segment.num_samples >= 2:
                break
        else:
            raise RuntimeError(f"trajectory {index}: steering refused 100 random goals in a row")
        limit = config.duration_s - elapsed
        if config.extension_s is not None:
            limit = min(limit, float(rng.uniform(*config.extension_s)))
        segment = _cut(segment, limit, steering.cut_points(segment))
        parts.append(segment)
        elapsed += segment.duration_s
        samples += segment.num_samples - 1
        boundaries.append(samples - 1)
        current = FlatState.from_trajectory_sample(segment, -1)
        waypoints.append(current.vector.copy())
    traj = DesiredTrajectory.concatenate(parts)
    return traj, np.asarray(boundaries, np.int64), np.stack(waypoints)


def _padded_length(n: int) -> int:
    return int(math.ceil(n / PAD_MULTIPLE) * PAD_MULTIPLE)


def ellipsoid_radii(sens: np.ndarray, delta_p: np.ndarray) -> np.ndarray:
    """Tube radii of paper eq. (4), sqrt(diag(S W S^T)) with W = diag(delta_p^2), for
    sensitivities S (..., n, np) -> (..., n) (same as sensitivity.tubes.tube_radii, ellipsoid)."""
    w = np.asarray(delta_p, dtype=np.float64) ** 2
    return np.sqrt(np.einsum("...ij,j,...ij->...i", sens, w, sens))


def rollout_bucket(config: DatasetConfig, batch: int, pad: int) -> tuple[int, int]:
    """The (trajectories, samples) shape a shard of `batch` trajectories padded to `pad`
    samples is rolled out at: at least min(shard_size, n) trajectories and the padded nominal
    length of duration_s, so that every shard of a dataset (its last, smaller one too) runs one
    compiled program. A shard whose longest trajectory needs more samples takes the next
    multiple of PAD_MULTIPLE, as before."""
    nominal = _padded_length(int(round(config.duration_s / config.sample_time_s)) + 1)
    return max(batch, min(config.shard_size, config.n)), max(pad, nominal)


def simulate_shard(config: DatasetConfig, start: int, stop: int, system=None,
                   buckets: bool = True) -> dict:
    """Generate and simulate trajectories start..stop-1; returns the shard's arrays.

    With `buckets` the rollout runs at the dataset's fixed shape (``rollout_bucket``): extra
    rows repeat the last trajectory, extra samples the last sample with zero-length intervals,
    and both are cut off again, so the arrays keep their shape. Against the exact shape
    (buckets=False) the sample padding changes nothing and the batch padding changes the
    results by rounding only (a vmapped batch against the one-trajectory program;
    tests/test_learning.py)."""
    import jax
    import jax.numpy as jnp

    from sensiplan.dynamics.system import REF_DIM
    from sensiplan.sensitivity.rollout import batched_closed_loop_rollout, initial_rollout_state

    if system is None:
        system = config.make_system()
    items = [random_desired_trajectory(config, i) for i in range(start, stop)]
    lengths = np.array([t.num_samples for t, _, _ in items], np.int32)
    pad = _padded_length(int(lengths.max()))
    batch = len(items)
    max_segments = max(len(b) for _, b, _ in items)
    run_batch, run_pad = rollout_bucket(config, batch, pad) if buckets else (batch, pad)
    refs = np.zeros((run_batch, run_pad, REF_DIM))
    t_s = np.zeros((run_batch, run_pad))
    for b, (traj, _, _) in enumerate(items):
        ref = traj.reference_samples()
        n = traj.num_samples
        refs[b, :n] = ref
        refs[b, n:] = ref[-1]
        t_s[b, :n] = traj.t_s
        t_s[b, n:] = traj.t_s[-1]
    refs[batch:] = refs[batch - 1]
    t_s[batch:] = t_s[batch - 1]
    intervals = np.diff(t_s, axis=1)
    inits = [initial_rollout_state(system, jnp.asarray(refs[b, 0])) for b in range(batch)]
    inits += inits[-1:] * (run_batch - batch)
    init = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *inits)
    out = batched_closed_loop_rollout(
        system, jnp.asarray(refs), jnp.asarray(intervals), init,
        gains=jnp.asarray(system.default_gains), max_step_s=config.max_step_s,
    )
    refs, t_s = refs[:batch, :pad], t_s[:batch, :pad]
    delta_p = np.asarray(system.delta_p, float)
    pi = np.asarray(out.Pi)[:batch, :pad]
    theta = np.asarray(out.Theta)[:batch, :pad]
    r_q = ellipsoid_radii(pi, delta_p)
    r_u = ellipsoid_radii(theta, delta_p)
    u = np.asarray(out.u)[:batch, :pad]
    q = np.asarray(out.q)[:batch, :pad]
    labels = np.concatenate([r_q[..., :3], u, r_u], axis=-1).astype(np.float32)
    if not np.all(np.isfinite(labels)):
        bad = sorted({int(start + b) for b in np.nonzero(~np.isfinite(labels))[0]})
        raise RuntimeError(f"non-finite tubes for trajectories {bad} (rollout diverged)")
    boundary = -np.ones((batch, max_segments), np.int32)
    waypoints = np.zeros((batch, max_segments + 1, 12))
    boundary_q = np.zeros((batch, max_segments, q.shape[-1]))
    boundary_pi = np.zeros((batch, max_segments, *pi.shape[2:]))
    for b, (_, bnd, wps) in enumerate(items):
        boundary[b, :len(bnd)] = bnd
        waypoints[b, :len(wps)] = wps
        boundary_q[b, :len(bnd)] = q[b, bnd]
        boundary_pi[b, :len(bnd)] = pi[b, bnd]
    return {
        "index": np.arange(start, stop, dtype=np.int64),
        "length": lengths,
        "t_s": t_s,
        "inputs": features_from_reference(refs),
        "reference": refs,
        "labels": labels,
        "position": q[..., :3].astype(np.float32),
        "num_segments": np.array([len(b) for _, b, _ in items], np.int32),
        "boundary": boundary,
        "waypoints": waypoints,
        "boundary_q": boundary_q,
        "boundary_Pi": boundary_pi,
    }


# --------------------------------------------------------------------------- shards
def shard_name(k: int) -> str:
    return f"shard_{k:05d}.npz"


def write_shard(path: Path, arrays: dict) -> None:
    """Write one shard atomically (uncompressed npz)."""
    atomic_write_bytes(Path(path), lambda f: np.savez(f, **arrays))


def read_shard(path: Path) -> dict:
    """Read one shard into a dict of arrays; DatasetError naming the file when unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read shard ({exc})") from exc


def system_record(system) -> dict:
    """The parts of a system the labels depend on (stored in manifest and model card)."""
    return {
        "system": system.name,
        "nominal_params": np.asarray(system.nominal_params, float).tolist(),
        "param_names": list(system.param_names),
        "delta_p": np.asarray(system.delta_p, float).tolist(),
        "gains": np.asarray(system.default_gains, float).tolist(),
        "input_min": np.asarray(system.input_min, float).tolist(),
        "input_max": np.asarray(system.input_max, float).tolist(),
    }


def read_manifest(directory: Path) -> dict:
    path = Path(directory) / MANIFEST_FILE
    if not path.is_file():
        raise DatasetError(f"{path}: dataset manifest not found (is {directory} a dataset?)")
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from exc


#: How often a pool worker checks that the process that started it still runs [s].
PARENT_CHECK_S = 1.0


def _worker_init(parent_pid: int | None = None) -> None:
    import signal

    import sensiplan

    # Ctrl-C reaches the whole process group and a scheduler's SIGTERM may too: the parent
    # alone stops the run (it lets the running shards finish and records them)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    sensiplan.configure_jax()  # float64 + compilation cache in the worker
    if parent_pid is not None:
        import threading

        threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()


def _exit_with_parent(parent_pid: int) -> None:
    """End this pool worker once its parent is gone (killed outright, e.g. SIGKILL from a
    scheduler: nothing else would stop it, and each worker holds a JAX runtime, ~0.4 GB). A
    re-parented worker sees another parent pid. This relies on the ``spawn`` context, where a
    worker's parent is the pool's owner (under ``forkserver`` it would be the server)."""
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent_pid:
            os._exit(1)


def _worker_shard(config_dict: dict, k: int, start: int, stop: int, directory: str) -> tuple:
    config = DatasetConfig(**config_dict)
    t0 = time.perf_counter()
    arrays = simulate_shard(config, start, stop)
    write_shard(Path(directory) / shard_name(k), arrays)
    return k, start, stop, time.perf_counter() - t0


def _worker_shard_arrays(config_dict: dict, k: int, start: int, stop: int) -> tuple:
    """One shard simulated where the task runs (e.g. a Dask worker on another machine); the
    arrays go back to the caller, which writes the file."""
    config = DatasetConfig(**config_dict)
    t0 = time.perf_counter()
    arrays = simulate_shard(config, start, stop)
    return k, start, stop, time.perf_counter() - t0, arrays


def shard_references(config: DatasetConfig, index: np.ndarray, length: np.ndarray,
                     pad: int) -> np.ndarray:
    """The desired references (B, pad, REF_DIM) of trajectories `index` of `config`, padded
    like a shard (the last real sample repeated); steering only, no simulation."""
    from sensiplan.dynamics.system import REF_DIM

    refs = np.zeros((len(index), pad, REF_DIM))
    for b, i in enumerate(index):
        traj, _, _ = random_desired_trajectory(config, int(i))
        ref = traj.reference_samples()
        if traj.num_samples != int(length[b]) or traj.num_samples > pad:
            raise DatasetError(f"trajectory {int(i)}: the steering now gives {traj.num_samples} "
                               f"samples, the shard holds {int(length[b])}")
        refs[b, :traj.num_samples] = ref
        refs[b, traj.num_samples:] = ref[-1]
    return refs


def add_references(directory, config: DatasetConfig, progress: bool = True) -> int:
    """Add the desired reference to the shards of a format-1 dataset (written before shards
    held it), so that any feature set can be computed without re-simulating. Each trajectory is
    re-steered from (seed, index, profile); the shard is only rewritten (atomically) when the
    "world" features of the re-steered reference equal its stored inputs bit for bit, else
    DatasetError (the steering changed since the data were made: regenerate). The labels are not
    touched (compare a regenerated shard to check them). Returns the number of shards updated."""
    from tqdm import tqdm

    directory = Path(directory)
    manifest = read_manifest(directory)
    todo = []
    for entry in manifest.get("shards", []):
        path = directory / entry["file"]
        with np.load(path, allow_pickle=False) as z:
            if "reference" not in z.files:
                todo.append(path)
    for path in tqdm(todo, desc=f"references {directory.name}", unit="shard",
                     disable=not progress):
        arrays = read_shard(path)
        refs = shard_references(config, arrays["index"], arrays["length"],
                                arrays["inputs"].shape[1])
        if not np.array_equal(features_from_reference(refs), arrays["inputs"]):
            raise DatasetError(f"{path}: the re-steered references do not reproduce the stored "
                               "inputs; the steering changed since this dataset was made, "
                               "regenerate it")
        arrays["reference"] = refs
        write_shard(path, arrays)
    if todo or manifest.get("format_version", 1) < FORMAT_VERSION:
        manifest["format_version"] = FORMAT_VERSION
        manifest["reference"] = REFERENCE_NAMES
        manifest.setdefault("references_added", []).append(
            {"shards": len(todo), "code_version": code_version()})
        atomic_write_json(directory / MANIFEST_FILE, manifest)
    return len(todo)


def generate_dataset(
    directory,
    config: DatasetConfig,
    *,
    workers: int = 1,
    max_shards: int | None = None,
    progress: bool = True,
    system=None,
    executor=None,
) -> dict:
    """Generate (or resume) the dataset `config` in `directory`; returns the manifest.

    Existing shards listed in the manifest are kept; only missing ones are simulated. A manifest
    whose content settings differ (seed, profile, bounds, ...) is refused: DatasetError naming
    the field. `max_shards` stops after that many new shards (used to test resuming).
    `workers` > 1 spreads shards over processes (spawned, one JAX each). `executor` (a
    ``concurrent.futures.Executor``, e.g. a Dask client's, whose workers have called
    ``sensiplan.configure_jax()``) runs the shards there instead, up to 2 `workers` at a time,
    and this process writes the shard files; shards are seeded by their trajectory indices, so
    every way gives the same arrays. Kept shards of a format-1 dataset (no desired reference)
    get it added first (`add_references`, no simulation).
    """
    from tqdm import tqdm

    if system is None:
        system = config.make_system()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    manifest_path = directory / MANIFEST_FILE
    sys_rec = system_record(system)
    if manifest_path.exists():
        manifest = read_manifest(directory)
        stored = manifest.get("config", {})
        for key, value in config.content_key().items():
            if stored.get(key) != value:
                raise DatasetError(
                    f"{manifest_path}: field 'config.{key}' is {stored.get(key)!r} but this run "
                    f"asks for {value!r}; use another --out directory"
                )
        for key, value in sys_rec.items():
            if manifest.get(key) != value:
                raise DatasetError(f"{manifest_path}: field '{key}' is {manifest.get(key)!r} but "
                                   f"the system has {value!r}; use another --out directory")
        # Finished shards are kept when they are shards of this run (n may grow or shrink) and
        # their file is still there.
        ranges = set(config.shard_ranges())
        done = {int(s["shard"]): s for s in manifest.get("shards", [])
                if (s["start"], s["stop"]) in ranges and (directory / s["file"]).is_file()}
        if manifest.get("format_version", 1) < FORMAT_VERSION:
            manifest["shards"] = [done[j] for j in sorted(done)]
            atomic_write_json(manifest_path, manifest)
            add_references(directory, config, progress=progress)
            manifest = read_manifest(directory)
    else:
        manifest = {}
        done = {}
    manifest.update({
        "format_version": FORMAT_VERSION,
        "config": asdict(config) | {"workspace_min": list(config.workspace_min),
                                    "workspace_max": list(config.workspace_max)},
        **sys_rec,
        "sample_time_s": config.sample_time_s,
        "inputs": ["vx", "vy", "vz", "yaw_rate", "ax", "ay", "az"],
        "reference": REFERENCE_NAMES,
        "labels": ["r_x", "r_y", "r_z", "u1", "u2", "u3", "u4", "r_u1", "r_u2", "r_u3", "r_u4"],
        "radii": "ellipsoid: sqrt(diag(Pi W Pi^T)), W = diag(delta_p^2)",
    })
    # The first generation's code version stays; a resume with other code is recorded beside it.
    version = code_version()
    if "code_version" not in manifest:
        manifest["code_version"] = version
    elif manifest["code_version"] != version:
        manifest.setdefault("resumed_code_versions", []).append(version)
    manifest["config"] = json.loads(json.dumps(manifest["config"]))
    manifest.setdefault("generation_seconds", 0.0)
    ranges = config.shard_ranges()
    todo = [(k, s, e) for k, (s, e) in enumerate(ranges) if k not in done]
    if max_shards is not None:
        todo = todo[:max_shards]

    def commit(k: int, start: int, stop: int, seconds: float) -> None:
        done[k] = {"shard": k, "file": shard_name(k), "start": start, "stop": stop,
                   "seconds": round(seconds, 3)}
        manifest["shards"] = [done[j] for j in sorted(done)]
        manifest["complete"] = len(done) == len(ranges)
        manifest["num_trajectories"] = int(sum(s["stop"] - s["start"] for s in done.values()))
        manifest["generation_seconds"] = round(manifest["generation_seconds"] + seconds, 3)
        atomic_write_json(manifest_path, manifest)

    manifest["shards"] = [done[j] for j in sorted(done)]
    manifest["complete"] = len(done) == len(ranges)
    manifest["num_trajectories"] = int(sum(s["stop"] - s["start"] for s in done.values()))
    atomic_write_json(manifest_path, manifest)
    n_todo = sum(e - s for _, s, e in todo)
    bar = tqdm(total=n_todo, unit="traj", desc=f"dataset {directory.name}", disable=not progress,
               smoothing=0.1)
    try:
        if executor is None and (workers <= 1 or len(todo) <= 1):
            for k, start, stop in todo:
                t0 = time.perf_counter()
                arrays = simulate_shard(config, start, stop, system=system)
                write_shard(directory / shard_name(k), arrays)
                commit(k, start, stop, time.perf_counter() - t0)
                bar.update(stop - start)
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            cfg = asdict(config)
            with (nullcontext(executor) if executor is not None else
                  ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                      initializer=_worker_init,
                                      initargs=(os.getpid(),))) as pool:
                pending = set()
                queue = list(todo)

                def record(fut) -> None:
                    if executor is None:
                        k, s, e, secs = fut.result()
                    else:
                        k, s, e, secs, arrays = fut.result()
                        write_shard(directory / shard_name(k), arrays)
                    commit(k, s, e, secs)
                    bar.update(e - s)

                unrecorded: set = set()  # finished, not yet in the manifest
                try:
                    while queue or pending:
                        while queue and len(pending) < 2 * workers:
                            k, s, e = queue.pop(0)
                            if executor is None:
                                pending.add(pool.submit(_worker_shard, cfg, k, s, e,
                                                        str(directory)))
                            else:
                                pending.add(pool.submit(_worker_shard_arrays, cfg, k, s, e))
                        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                        unrecorded |= finished
                        for fut in finished:
                            record(fut)
                            unrecorded.discard(fut)
                except KeyboardInterrupt:  # Ctrl-C or SIGTERM (sensiplan.cli's Terminated)
                    # the shards already being simulated finish (the pool waits for them on
                    # exit anyway): record them, so a rerun does not simulate them again
                    running = [fut for fut in pending if not fut.cancel()]
                    if running:
                        print(f"dataset: finishing the {len(running)} shard(s) being simulated "
                              "(to stop at once, kill the process)", file=sys.stderr)
                    finished_now = wait(running).done if running else set()
                    for fut in [*unrecorded, *finished_now]:
                        if not fut.cancelled() and fut.exception() is None:
                            record(fut)
                    raise
    finally:
        bar.close()
    return manifest


# --------------------------------------------------------------------------- loading
@dataclass
class LoadedDataset:
    """All shards of a dataset, padded to one length P.

    inputs (N, P, F) float32 (the features of `feature_set`); labels (N, P, 11) float32;
    mask (N, P) bool (real samples); length (N,); index (N,); t_s (N, P); boundary (N, S)
    (-1 pad); manifest dict."""

    inputs: np.ndarray
    labels: np.ndarray
    mask: np.ndarray
    length: np.ndarray
    index: np.ndarray
    t_s: np.ndarray
    boundary: np.ndarray
    manifest: dict
    directory: str
    feature_set: str = "world"

    @property
    def size(self) -> int:
        return int(self.inputs.shape[0])

    def subset(self, rows: Sequence[int] | np.ndarray) -> LoadedDataset:
        rows = np.asarray(rows)
        return LoadedDataset(self.inputs[rows], self.labels[rows], self.mask[rows],
                             self.length[rows], self.index[rows], self.t_s[rows],
                             self.boundary[rows], self.manifest, self.directory,
                             self.feature_set)


def _pad_to(a: np.ndarray, length: int, axis: int = 1, edge: bool = True) -> np.ndarray:
    extra = length - a.shape[axis]
    if extra <= 0:
        return a
    widths = [(0, 0)] * a.ndim
    widths[axis] = (0, extra)
    if edge:
        return np.pad(a, widths, mode="edge")
    return np.pad(a, widths, mode="constant", constant_values=-1)


def load_dataset(directory, require_complete: bool = False,
                 feature_set: str = "world") -> LoadedDataset:
    """Read every shard listed in the manifest of `directory`; the inputs are the features of
    `feature_set` (gru.FEATURE_SETS), computed from the shards' desired reference. "world" of a
    format-1 shard (no reference) is its stored inputs; other feature sets need the reference
    (DatasetError: re-run the dataset command, which adds it)."""
    from sensiplan.learning.gru import FEATURE_SETS

    directory = Path(directory)
    manifest = read_manifest(directory)
    shards = manifest.get("shards", [])
    if not shards:
        raise DatasetError(f"{directory / MANIFEST_FILE}: field 'shards' is empty (no data yet)")
    if require_complete and not manifest.get("complete"):
        raise DatasetError(f"{directory / MANIFEST_FILE}: field 'complete' is false; resume the "
                           "generation with the same command first")
    if feature_set not in FEATURE_SETS:
        raise DatasetError(f"feature set must be one of {sorted(FEATURE_SETS)}, "
                           f"got {feature_set!r}")
    parts = [read_shard(directory / s["file"]) for s in shards]
    for s, p in zip(shards, parts, strict=True):
        if "reference" in p:
            p["inputs"] = features_from_reference(p.pop("reference"), feature_set)
        elif feature_set != "world":
            raise DatasetError(
                f"{directory / s['file']}: no desired reference in this shard (format 1), so "
                f"feature set {feature_set!r} cannot be computed; re-run the `sensiplan dataset` "
                "command that made it (it adds the references without simulating)")
    pad = max(p["inputs"].shape[1] for p in parts)
    segs = max(p["boundary"].shape[1] for p in parts)
    cat = lambda key, length, axis=1, edge=True: np.concatenate(
        [_pad_to(p[key], length, axis, edge) for p in parts])
    length = np.concatenate([p["length"] for p in parts])
    mask = np.arange(pad)[None, :] < length[:, None]
    return LoadedDataset(
        inputs=cat("inputs", pad), labels=cat("labels", pad), mask=mask, length=length,
        index=np.concatenate([p["index"] for p in parts]), t_s=cat("t_s", pad),
        boundary=cat("boundary", segs, edge=False), manifest=manifest, directory=str(directory),
        feature_set=feature_set,
    )
