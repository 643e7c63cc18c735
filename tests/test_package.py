"""The package as a library: importing it changes nothing; JAX settings are explicit."""

import os
import subprocess
import sys

SUBPACKAGES = (
    "sensiplan", "sensiplan.dynamics", "sensiplan.sensitivity", "sensiplan.steering",
    "sensiplan.scenes", "sensiplan.evaluation", "sensiplan.planners", "sensiplan.learning",
    "sensiplan.optimisation", "sensiplan.plots", "sensiplan.cli",
)  # fmt: skip


def _python(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "SENSIPLAN_JAX_CACHE")}
    env["HOME"] = os.environ.get("HOME", "/tmp")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env=env)  # fmt: skip


def test_import_has_no_side_effects_and_configure_jax_applies_the_settings(tmp_path):
    # The suite's compilation cache (tests/conftest.py), named explicitly: the rollout below is
    # then compiled once, not on every run into a fresh folder.
    cache = os.path.realpath(os.environ.get("SENSIPLAN_JAX_CACHE") or tmp_path / "cache")
    code = f"""
import importlib, os
for name in {SUBPACKAGES!r}:
    importlib.import_module(name)
import jax
assert not jax.config.jax_enable_x64, "float64 switched on by an import"
assert "XLA_FLAGS" not in os.environ, os.environ.get("XLA_FLAGS")
assert jax.config.jax_compilation_cache_dir in (None, ""), jax.config.jax_compilation_cache_dir
import numpy as np
from sensiplan.dynamics import make_quadrotor_system
from sensiplan.sensitivity import compute_tubes
from sensiplan.steering import FlatState, KinosplineSteering
traj = KinosplineSteering().steer(FlatState.from_position([0, 0, 1]),
                                  FlatState.from_position([1, 0, 1]))
try:
    compute_tubes(make_quadrotor_system(), traj)
except RuntimeError as error:
    assert "sensiplan.configure_jax()" in str(error), error
else:
    raise AssertionError("a float32 rollout was not refused")
import sensiplan
sensiplan.configure_jax(cache_dir={str(cache)!r})
assert jax.config.jax_enable_x64
assert os.environ["XLA_FLAGS"] == (
    "--xla_cpu_multi_thread_eigen=false --xla_cpu_use_fusion_emitters=false"
)
assert jax.config.jax_compilation_cache_dir == {str(cache)!r}
# a float64 rollout now runs (the double integrator: compiling the quadrotor's rollout into
# an empty cache would take this test 30 s; the refusal above is the same generic check)
from sensiplan.dynamics import make_double_integrator_system
tubes = compute_tubes(make_double_integrator_system(), traj)
assert tubes.r_q.dtype == np.float64 and tubes.r_q[:, :3].max() > 0
print("ok")
"""
    run = _python(code)
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr[-2000:]


def test_a_user_xla_flag_is_kept():
    run = subprocess.run(
        [sys.executable, "-c", "import os, sensiplan; sensiplan.configure_jax(cache_dir='off'); "
         "print(os.environ['XLA_FLAGS'])"],
        capture_output=True, text=True, timeout=120,
        env={**os.environ, "XLA_FLAGS": "--xla_dump_to=/dev/null"},
    )  # fmt: skip
    assert run.stdout.strip() == "--xla_dump_to=/dev/null", run.stderr


def test_the_top_level_names_are_the_subpackages_objects_imported_on_first_use() -> None:
    """`import sensiplan` imports no JAX module (its re-exports load on first use), and every
    name in sensiplan.__all__ is the object its module defines (listed in a subpackage's
    __all__ where it comes from one)."""
    code = """
import importlib, sys
import sensiplan
assert "jax" not in sys.modules, "import sensiplan imported jax"
assert set(sensiplan._EXPORTS) <= set(dir(sensiplan)), "dir() lists the lazy names"
for name in sensiplan.__all__:
    if name in ("__version__", "configure_jax"):
        continue
    module = importlib.import_module(sensiplan._EXPORTS[name])
    assert getattr(sensiplan, name) is getattr(module, name), name
    assert name in getattr(module, "__all__", [name]), name
try:
    sensiplan.no_such_name
except AttributeError as error:
    assert "no_such_name" in str(error)
else:
    raise AssertionError("an unknown name resolved")
print("ok", len(sensiplan.__all__))
"""
    run = _python(code)
    assert run.returncode == 0 and run.stdout.startswith("ok "), run.stderr[-2000:]
    assert int(run.stdout.split()[1]) > 20


def test_python_dash_m_runs_the_command_line_and_no_home_gets_no_cache(tmp_path):
    # an install review: `python -m sensiplan` did not work, and as root a HOME that does not
    # exist had its whole path created for the cache
    env = {k: v for k, v in os.environ.items() if k != "SENSIPLAN_JAX_CACHE"}
    env["HOME"] = str(tmp_path / "no" / "such" / "home")
    run = subprocess.run([sys.executable, "-m", "sensiplan", "--help"], capture_output=True,
                         text=True, timeout=120, env=env, cwd=tmp_path)  # fmt: skip
    assert run.returncode == 0 and "usage: sensiplan" in run.stdout, run.stderr[-2000:]
    assert not (tmp_path / "no").exists()
