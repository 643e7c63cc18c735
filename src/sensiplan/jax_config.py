"""JAX settings for sensiplan, applied on request (importing sensiplan changes nothing).

Sensitivities need float64 (finite-difference checks at 1e-5 relative error and radii of
1e-4 m on 10 m trajectories); the rollouts refuse to run without it. A persistent compilation
cache keeps repeated commands and the test suite from recompiling. The command line calls
``configure_jax()`` first thing; library users call it once before their first computation:

    import sensiplan
    sensiplan.configure_jax()
"""

from __future__ import annotations

import os

#: The XLA flags set when the user has none. Rollouts are long chains of tiny kernels, and
#: Eigen's intra-op thread pool only adds hand-off cost to them (measured on 2 cores: 1 s
#: sensitivity edge 6.4 -> 2.4 ms, 30-run Monte Carlo 101 -> 25 ms); batched calls still use
#: the cores through XLA's own parallelism. XLA:CPU's LLVM IR emitter instead of its MLIR
#: fusion emitters compiles in 40-70 % of the CPU time and runs as fast or faster (the
#: planners' exact edge check in a batch of 8: compile 8 against 20 s of CPU, 1.51 against
#: 1.72-1.95 ms per edge, load 1-4, 2026-12-21). Per-edge checks on the window scene,
#: alternately in one process, load 5-9: nominal batch of 8 0.054 against 0.078 ms, gru 0.41
#: against 0.48 ms, particles 2.59 against 3.01 ms; nominal batch of one 0.40 against 0.37 ms.
XLA_FLAGS_DEFAULT = "--xla_cpu_multi_thread_eigen=false --xla_cpu_use_fusion_emitters=false"
#: Where compiled programs are cached unless SENSIPLAN_JAX_CACHE says otherwise ("off": none).
DEFAULT_CACHE_DIR = os.path.join("~", ".cache", "sensiplan", "jax")


def configure_jax(cache_dir: str | None = None, one_core: bool = False) -> None:
    """float64, XLA's flags (when the user set none) and the persistent compilation cache.

    cache_dir: the compilation cache folder (default: $SENSIPLAN_JAX_CACHE, else
    ~/.cache/sensiplan/jax, none when the home folder does not exist; "off" for none; a folder
    that cannot be made is skipped). It is
    set as its real absolute path: JAX puts the folder's name into every program's cache key
    (as XLA's autotune-cache option), so two spellings of one folder (``tests/../.jax_cache``
    and ``.jax_cache``) would never share a compiled program between processes, such as Dask
    workers and the process that started them.
    one_core: also run XLA's CPU thread pool on one pinned core (``run_xla_on_one_core``), as
    the single-process commands do. Call it before the first JAX computation: XLA reads its
    flags when the backend starts. Calling it again is harmless.
    """
    if "XLA_FLAGS" not in os.environ:
        os.environ["XLA_FLAGS"] = XLA_FLAGS_DEFAULT
    import jax

    jax.config.update("jax_enable_x64", True)
    if cache_dir is None:
        cache_dir = os.environ.get("SENSIPLAN_JAX_CACHE", DEFAULT_CACHE_DIR)
        if cache_dir == DEFAULT_CACHE_DIR and not os.path.isdir(os.path.expanduser("~")):
            cache_dir = "off"  # no home folder: do not create one (as root, from "/")
    if cache_dir and cache_dir.lower() != "off":
        try:
            cache_dir = os.path.realpath(os.path.expanduser(cache_dir))
            os.makedirs(cache_dir, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", cache_dir)
            # every program, however fast it compiles: the many small ones (gathers, slices,
            # pads around the rollouts) otherwise compile again in every process (test_dynamics
            # warm: 62 of 173 programs compiled at a 0.2 s threshold, 0 at 0)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        except OSError:  # read-only home: run without the cache
            pass
    if one_core:
        run_xla_on_one_core()


def require_float64(what: str) -> None:
    """Raise a clear RuntimeError when JAX runs in float32 (configure_jax() not called)."""
    import jax

    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"{what} needs float64: call sensiplan.configure_jax() (or set "
            "jax.config.update('jax_enable_x64', True)) before the first computation"
        )


def _idlest_core(allowed: set[int]) -> int:
    """The allowed core with the most idle time over ~30 ms (/proc/stat), else the lowest."""
    import time

    def idle() -> dict[int, int]:
        out = {}
        try:
            with open("/proc/stat") as stat:
                for line in stat:
                    name, *fields = line.split()
                    if name.startswith("cpu") and name[3:].isdigit():
                        out[int(name[3:])] = int(fields[3]) + int(fields[4])
        except OSError:
            pass
        return out

    before = idle()
    time.sleep(0.03)
    after = idle()
    scores = {c: after.get(c, 0) - before.get(c, 0) for c in allowed}
    return max(sorted(allowed), key=lambda c: (scores[c], -c))


def run_xla_on_one_core() -> None:
    """Create JAX's CPU backend with a one-thread pool pinned to the idlest core.

    XLA:CPU sizes its thread pool by the process's CPU affinity and runs each executable on it;
    with two pool threads a rollout's thousands of tiny kernels bounce between cores (measured:
    1 s sensitivity edge 3.5-4.0 ms, with one pinned pool thread 2.2-2.6 ms; 5 s trajectory
    19 -> 10 ms). Only the pool is pinned: the caller's affinity is restored afterwards. Must be
    called before the first JAX computation to have an effect (later it only initialises
    nothing new); single-process commands call it, multi-process ones (dataset) do not.
    """
    if not hasattr(os, "sched_getaffinity"):
        return
    try:
        allowed = os.sched_getaffinity(0)
        if len(allowed) > 1:
            os.sched_setaffinity(0, {_idlest_core(allowed)})
        try:
            import jax

            jax.devices()
            jax.numpy.zeros(1).block_until_ready()
        finally:
            os.sched_setaffinity(0, allowed)
    except OSError:  # affinity not permitted here: run as is
        pass


#: JAX's monitoring events whose durations are compilation work (tracing, lowering, XLA).
_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_compile_clock = {"seconds": 0.0, "listening": False}


def _on_event_duration(event: str, duration_s: float, **_: object) -> None:
    if event in _COMPILE_EVENTS:
        _compile_clock["seconds"] += duration_s


def compile_seconds() -> float:
    """Seconds this process has spent tracing, lowering and compiling JAX programs since the
    first call (a listener on JAX's monitoring events, registered on that call): the planners
    subtract what accrued inside ``solve`` from their planning time."""
    if not _compile_clock["listening"]:
        import jax

        jax.monitoring.register_event_duration_secs_listener(_on_event_duration)
        _compile_clock["listening"] = True
    return float(_compile_clock["seconds"])

