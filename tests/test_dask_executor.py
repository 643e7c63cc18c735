"""`--executor dask` (issue 10 item 4): a small dataset and a 2-plan benchmark on a 2-worker
LocalCluster on loopback give the local run's results (dataset shards byte for byte; plan
records equal except the measured times).

The dataset, benchmark and optimise tests reach one module-wide 2-worker LocalCluster through
`--scheduler`, so its workers start (and import JAX) once for all three; the embedded
LocalCluster (no address) is checked on its own with one worker."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from sensiplan.cli import main

pytest.importorskip("distributed", reason="dask distributed is a dev dependency")
# one pytest-xdist worker runs this module (`--dist loadgroup` in the Makefile), so the
# module-wide cluster starts once
pytestmark = pytest.mark.xdist_group("dask-cluster")


@pytest.fixture(scope="module")
def scheduler() -> str:
    """The address of a 2-worker LocalCluster on loopback, with the environment the embedded
    cluster gives its workers (XLA flags, compilation cache)."""
    from distributed import LocalCluster

    from sensiplan.jax_config import XLA_FLAGS_DEFAULT

    env = {"XLA_FLAGS": os.environ.get("XLA_FLAGS", XLA_FLAGS_DEFAULT)}
    if "SENSIPLAN_JAX_CACHE" in os.environ:
        env["SENSIPLAN_JAX_CACHE"] = os.path.abspath(os.environ["SENSIPLAN_JAX_CACHE"])
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, env=env, silence_logs=40)  # fmt: skip
    yield cluster.scheduler_address
    cluster.close()


def _without_times(value):
    """A record without its measured durations (keys ending in time_s)."""
    if isinstance(value, dict):
        return {k: _without_times(v) for k, v in value.items() if not k.endswith("time_s")}
    if isinstance(value, list):
        return [_without_times(v) for v in value]
    return value


def test_the_embedded_local_cluster_applies_sensiplans_jax_settings_in_its_workers() -> None:
    from sensiplan.cli.executor import dask_executor

    def settings():  # runs in the worker process (pickled by value)
        import os

        import jax

        return bool(jax.config.jax_enable_x64), os.environ.get("XLA_FLAGS")

    with dask_executor(None, 1) as executor:
        x64, flags = executor.submit(settings).result(timeout=120)
    assert x64 and flags, (x64, flags)


def test_workers_load_the_programs_this_process_compiled(scheduler: str) -> None:
    """A program compiled here is a persistent-cache hit in a worker of the module cluster,
    whose cache folder is spelled differently (an absolute path; tests/conftest.py's is
    tests/../.jax_cache): JAX hashes the folder's name into every cache key, so before
    configure_jax() took the folder's real path every worker compiled again."""
    import jax
    import jax.numpy as jnp

    from sensiplan.cli.executor import dask_executor

    salt = float(np.random.default_rng().uniform())  # a new program on every run (in the HLO)

    def program(x):  # a fresh jit in the worker (pickled by value): the same module here
        return jnp.cumsum(jnp.sin(x) * jnp.arange(x.shape[0]) + salt) @ x

    def hits_in_a_worker():
        import jax
        import numpy as np

        hits = []

        def listen(event: str, **_) -> None:
            if event == "/jax/compilation_cache/cache_hits":
                hits.append(event)

        jax.monitoring.register_event_listener(listen)
        try:
            jax.jit(program)(np.linspace(0.0, 1.0, 7)).block_until_ready()
        finally:
            jax.monitoring.unregister_event_listener(listen)
        return len(hits), jax.config.jax_compilation_cache_dir

    threshold = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # write it however fast
    try:
        jax.jit(program)(jnp.linspace(0.0, 1.0, 7)).block_until_ready()
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", threshold)
    with dask_executor(scheduler, 2) as executor:  # its plugin configures the workers' JAX
        hits, folder = executor.submit(hits_in_a_worker).result(timeout=120)
    assert hits == 1, ("the worker compiled the program again instead of loading it", folder)
    assert folder == jax.config.jax_compilation_cache_dir, (folder, "the same folder")


def test_dataset_on_a_local_dask_cluster_equals_the_local_run(
    scheduler: str, tmp_path: Path, capsys
) -> None:
    # Seed 5: both trajectories pad to 32 samples, so the local run traces one rollout (seed 4
    # padded one to 64: two); the 0.025 s step is the one tests/test_learning.py's dataset uses,
    # whose batch-of-1 program is then in the compilation cache.
    common = ["dataset", "--n", "2", "--shard-size", "1", "--duration", "1.0", "--seed", "5",
              "--max-step", "0.025", "--no-progress"]  # fmt: skip
    assert main([*common, "--workers", "1", "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--executor", "dask", "--scheduler", scheduler,
                 "--out", str(tmp_path / "dask")]) == 0  # fmt: skip
    capsys.readouterr()
    names = sorted(p.name for p in (tmp_path / "local").glob("shard_*.npz"))
    assert names == ["shard_00000.npz", "shard_00001.npz"]
    assert names == sorted(p.name for p in (tmp_path / "dask").glob("shard_*.npz"))
    for name in names:
        local = (tmp_path / "local" / name).read_bytes()
        assert local == (tmp_path / "dask" / name).read_bytes(), f"{name} byte for byte"
        with np.load(tmp_path / "local" / name) as arrays:
            assert arrays["inputs"].shape[0] == 1 and np.all(np.isfinite(arrays["labels"]))
    manifests = [json.loads((tmp_path / d / "manifest.json").read_text())
                 for d in ("local", "dask")]
    for manifest in manifests:
        for shard in manifest["shards"]:
            shard.pop("seconds")
        manifest.pop("generation_seconds")
        manifest.pop("code_version")  # the working tree's state when each run started
    assert manifests[0] == manifests[1]


def test_benchmark_on_a_local_dask_cluster_equals_the_local_run(
    scheduler: str, tmp_path: Path, capsys
) -> None:
    common = ["benchmark", "window", "--planners", "rrt", "--plans", "2", "--mc-runs", "2",
              "--max-iterations", "40", "--seed", "5"]  # fmt: skip
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--executor", "dask", "--scheduler", scheduler,
                 "--out", str(tmp_path / "dask")]) == 0  # fmt: skip
    capsys.readouterr()
    records = [
        [json.loads(line) for line in (tmp_path / d / "records.jsonl").read_text().splitlines()]
        for d in ("local", "dask")
    ]
    assert [(r["planner"], r["plan_index"], r["seed"]) for r in records[1]] == [
        ("rrt", 0, 5), ("rrt", 1, 6)], "written in the local run's order"
    assert _without_times(records[0]) == _without_times(records[1])
    assert all(r["status"] in ("exact_solution", "timeout") for r in records[0])
    table = json.loads((tmp_path / "dask" / "table.json").read_text())
    assert table["metadata"]["parameters"]["executor"] == "dask"
    # resumable as before: the same command finds every plan done
    assert main([*common, "--executor", "dask", "--scheduler", scheduler,
                 "--out", str(tmp_path / "dask")]) == 0  # fmt: skip
    assert "0 plans to run (2 already" in capsys.readouterr().err


def test_scheduler_needs_the_dask_executor(tmp_path: Path, capsys) -> None:
    assert main(["benchmark", "window", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(tmp_path / "b")]) == 2  # fmt: skip
    assert "--scheduler is only used with --executor dask" in capsys.readouterr().err


def test_optimise_monte_carlo_on_a_local_dask_cluster_equals_the_local_run(
    scheduler: str, monkeypatch, tmp_path: Path, capsys
) -> None:
    """The Monte Carlo sweeps of `optimise` (verdicts, catch rates, the radius curve) as Dask
    tasks on a 2-worker LocalCluster: result.json's catch fields and verdicts equal the local
    run's exactly. The leg planner is replaced by direct steering in this process (as in
    tests/test_rasamp.py) and A-Optim by a stub that keeps the trajectory and scales the gains
    by 1.2 (tests/test_aoptim.py checks A-Optim itself; 4 real candidates here were all rejected,
    so "after" equalled "before"), so only the sweeps run on the workers, and the "after" phase
    differs from "before": results sent to the wrong phase would show."""
    import sensiplan.experiments.benchmark as benchmark
    from sensiplan.optimisation import AOptim
    from sensiplan.optimisation.aoptim import AOptimResult, TrajectoryScore

    class Leg:
        planning_time_s = 0.01
        status = "exact_solution"
        solved = True

        def __init__(self, trajectory) -> None:
            self.trajectory = trajectory

        def to_dict(self) -> dict:
            return {"status": self.status, "duration_s": self.trajectory.duration_s}

    def plan_once(name, scene, leg_problem, context, **kwargs):
        return Leg(leg_problem.steering.steer(leg_problem.start, leg_problem.goal)), None

    def optimise(self, trajectory, waypoints, gains=None, **kwargs):
        k = len(waypoints)
        score = TrajectoryScore(True, 0.01, np.full(k, 0.01), np.zeros((k, 2)))
        return AOptimResult(trajectory, 1.2 * np.asarray(gains), np.asarray(waypoints), score,
                            score, [(0, 0.01)], self.parameters.iterations, 1)  # fmt: skip

    monkeypatch.setattr(benchmark, "plan_once", plan_once)
    monkeypatch.setattr(benchmark, "warm_up", lambda estimators, **options: 0.0)
    monkeypatch.setattr(AOptim, "optimise", optimise)
    common = ["optimise", "rings", "--iterations", "4", "--mc-runs", "4", "--seed", "3",
              "--curve-radii", "0.02,0.05"]  # fmt: skip
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--executor", "dask", "--scheduler", scheduler,
                 "--out", str(tmp_path / "dask")]) == 0  # fmt: skip
    capsys.readouterr()
    local, dask = (json.loads((tmp_path / d / "result.json").read_text())
                   for d in ("local", "dask"))  # fmt: skip
    assert dask["options"]["executor"] == "dask" and local["options"]["executor"] == "local"
    for field in ("catch", "catch_vs_radius", "verdicts", "verdict", "verdict_initial"):
        assert local[field] == dask[field], field
    assert set(local["catch"]) == {"rrt-star", "ra-samp"}
    assert [c["radius_m"] for c in dask["catch_vs_radius"]["ra-samp"]["after"]] == [0.02, 0.05]
    assert local["gains_final"] == dask["gains_final"]
    for field in ("catch", "verdicts"):
        assert dask[field]["ra-samp"]["after"] != dask[field]["ra-samp"]["before"], field


def test_optimise_scheduler_needs_the_dask_executor(tmp_path: Path, capsys) -> None:
    assert main(["optimise", "rings", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(tmp_path / "o")]) == 2  # fmt: skip
    assert "--scheduler is only used with --executor dask" in capsys.readouterr().err
