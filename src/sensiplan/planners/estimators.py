"""Tube estimators: how a planner learns whether an edge is valid from its parent node.

Every estimator evaluates a batch of candidate edges with one jitted call per batch (rollout,
tubes and the robust check of every sample, from the edge's first sample on, fused), returning
per edge the verdict, the first failing sample and the child node's state. Shapes are fixed so
that compilations are few: the batch is padded to a few sizes by repeating its first edge; the
nominal estimator pads each edge to a bucket length (repeating the last sample, masked); the
rollout estimators cut edges into chunks of 21 samples (one 1 s extension, so an extension is a
single call) carried chunk to chunk, which serves every edge length with one compilation per
batch size (see ``BatchedEstimator``).

Estimators (``make_estimator(name, context)``; ``register_estimator`` adds more, e.g. ``gru``):

- ``nominal``: the desired states themselves, robot box at the desired position in the attitude
  implied by the desired acceleration and yaw (Lee's feed-forward rotation), no tubes, inside the
  workspace (the authors' RRT). Stateless (``path_dependent = False``), NodeState is None.
- ``exact``: the closed loop with sensitivity (paper eq. 3) from the parent's ``RolloutState``
  (q, xi, Pi, Pi_xi); tubes (paper eq. 4, the context's ``tube_method``: ellipsoid
  sqrt(diag(Pi W Pi^T)), W = diag(delta_p^2), or box). Checked in continuous time
  (``evaluation.robustness.continuous_pose_flags``): at every RK4 substep the robot box grown by
  the position tube r_pos, the orientation tube r_rot (through the posed-box bound) and the
  motion margin to the neighbouring substeps is collision-free and inside the workspace; at every
  sample u - r_u >= u_min and u + r_u <= u_max. The child stores the final RolloutState.
- ``particles``: RandUP (paper ref. [8]) with 20 particles, the nominal parameters plus 19 drawn
  once per plan uniformly in the delta_p box (``reseed``); each particle's closed loop is carried
  in the node (a RolloutState stack with a leading particle axis, no sensitivity) and checked at
  the samples with the robot shape grown by ``padding_m`` on every world axis (RandUP's epsilon
  padding; 0 by default, as in the paper's Table II) and the input bounds.
"""

from __future__ import annotations

import abc
import functools
import importlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.evaluation.robustness import (
    continuous_robust_flags,
    poses_from_states,
    robust_sample_flags,
)
from sensiplan.planners.core import EdgeResult, NodeState, TubeEstimator, flat_vector
from sensiplan.scenes.collision import world_collision_free
from sensiplan.sensitivity.rollout import (
    NOMINAL_SAMPLE_TIME_S,
    RolloutState,
    batched_closed_loop_rollout,
    initial_rollout_state,
    substeps_per_interval,
)
from sensiplan.sensitivity.stiffness import (
    STEP_FACTOR,
    closed_loop_at_rest,
    stable_step_s,
)
from sensiplan.sensitivity.tubes import TUBE_METHODS, Tubes, tube_radii
from sensiplan.trajectory import DesiredTrajectory

#: Padded edge lengths (samples). 1 s edges at 0.05 s have 21 samples.
LENGTH_BUCKETS: tuple[int, ...] = (24, 64, 160, 400)
#: Padded batch sizes; a larger batch is split into chunks of the largest.
BATCH_BUCKETS: tuple[int, ...] = (1, 4, 16)
#: Batch sizes of the rollout estimators (each one costs a compilation of the rollout).
ROLLOUT_BATCH_BUCKETS: tuple[int, ...] = (1, 8)
#: Samples per rollout chunk: 20 intervals of 0.05 s, i.e. one 1 s extension.
ROLLOUT_CHUNK_SAMPLES = 21

#: RK4 substep bound of the planners' edge checks [s]: 2 substeps per 0.05 s sample. Against a
#: 1 ms reference rollout it changes tube radii by under 0.5 % of their largest value (tested in
#: tests/test_sensitivity.py; 0.01 s changes them by under 0.01 %) and costs 2.5x fewer RK4
#: stages than the 0.01 s of ``sensiplan tubes``; the continuous check covers the motion between
#: substeps at any spacing, so a coarser step only grows its margins.
PLANNING_MAX_STEP_S = 0.025
#: The smallest RK4 step the planners take for stiff gains [s] (``EstimatorContext.from_scene``
#: refuses gains that would need a smaller one: 50 steps per 0.05 s sample).
MIN_PLANNING_STEP_S = 0.001

REASON_OK, REASON_COLLISION, REASON_INPUTS = 0, 1, 2
_REASONS = {REASON_OK: "", REASON_COLLISION: "collision", REASON_INPUTS: "input bounds"}


def bucket_size(n: int, buckets: Sequence[int]) -> int:
    """The smallest bucket >= n; beyond the largest, the next multiple of the largest."""
    for b in buckets:
        if n <= b:
            return b
    largest = buckets[-1]
    return int(math.ceil(n / largest) * largest)


@dataclass
class EstimatorContext:
    """What every estimator is built from.

    system: the closed-loop system; scene: obstacles, workspace and robot box; checker: its
    ``CollisionChecker`` (``jax_collision_free`` is used inside jitted calls); gains (nk,);
    delta_p (np,) the half-ranges the true parameters are drawn from (the Monte Carlo verdict's,
    before the scene's events fire); event_margin (np,) what the planners add to them for the
    scene's events (``planning_delta_p``, the box the estimators' tubes and particles cover;
    None: zeros); input_min/max (nu,); seed: draws made by estimators
    (RandUP particles); max_step_s [s]: RK4 substep bound (every substep is checked; default
    PLANNING_MAX_STEP_S);
    tube_method: "ellipsoid" (eq. 4, the paper's) or "box" (sum_j |Pi_ij| delta_p_j, the whole
    parameter box); options: estimator-specific extras.
    """

    system: ClosedLoopSystem
    scene: Any
    checker: Any
    gains: np.ndarray
    delta_p: np.ndarray
    input_min: np.ndarray
    input_max: np.ndarray
    seed: int = 0
    max_step_s: float = PLANNING_MAX_STEP_S
    tube_method: str = "ellipsoid"
    options: dict[str, Any] = field(default_factory=dict)
    event_margin: np.ndarray | None = None
    fastest_mode_per_s: float | None = None

    def __post_init__(self) -> None:
        if self.event_margin is None:
            self.event_margin = np.zeros_like(np.asarray(self.delta_p, dtype=float))
        if self.tube_method not in TUBE_METHODS:
            raise ValueError(
                f"tube_method must be one of {TUBE_METHODS}, got {self.tube_method!r}"
            )
        system = self.system
        for name, length, non_negative in (
            ("gains", len(np.asarray(system.default_gains)), False),
            ("delta_p", system.param_dim, True),
            ("event_margin", system.param_dim, True),
            ("input_min", system.input_dim, False),
            ("input_max", system.input_dim, False),
        ):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (length,):
                raise ValueError(f"EstimatorContext: {name} must have shape ({length},) for "
                                 f"{system.name!r}, got {value.shape}")
            if not np.all(np.isfinite(value)) or (non_negative and np.any(value < 0)):
                what = "finite non-negative" if non_negative else "finite"
                raise ValueError(f"EstimatorContext: {name} must be {what} numbers, got "
                                 f"{value.tolist()}")
        if not (math.isfinite(self.max_step_s) and self.max_step_s > 0):
            raise ValueError(f"EstimatorContext: max_step_s must be a positive number of s, "
                             f"got {self.max_step_s!r}")
        found = system.parameter_bound_violation(self.planning_delta_p)
        if found is not None:
            _, index, value = found
            _, bound = system.parameter_bound_text(index, value)
            raise ValueError(
                f"EstimatorContext: the box delta_p + event_margin takes the true "
                f"{system.param_names[index]} to {value:.6g}; {bound}"
            )

    @classmethod
    def from_scene(
        cls,
        scene: Any,
        *,
        system: ClosedLoopSystem,
        gains: np.ndarray | None = None,
        delta_p: np.ndarray | None = None,
        seed: int = 0,
        max_step_s: float | None = None,
        tube_method: str = "ellipsoid",
        events_as_uncertainty: bool = True,
    ) -> EstimatorContext:
        """``system`` with, unless given, the scene's gains, delta_p and input bounds where the
        scene overrides them, else the system's defaults. events_as_uncertainty: event_margin
        is the scene's (``scenes.scene.event_margin``), so the estimators' tubes cover the true
        parameters whichever events have fired (else zeros: the events are not planned for).

        max_step_s [s]: the RK4 substep bound; None: PLANNING_MAX_STEP_S, or less where the
        closed loop at rest at the start is stiffer (``sensitivity.stiffness``: h |lambda| <=
        1 for its fastest mode), rounded down to 0.05 s / n so that contexts of different gains
        with the same substep count share one compiled edge check. Raises ValueError for
        non-finite gains, gains that would need a step below MIN_PLANNING_STEP_S, and input
        bounds that the robot at rest at the start does not fit
        (``sensitivity.stiffness.closed_loop_at_rest``: no trajectory can start)."""
        from sensiplan.scenes import CollisionChecker
        from sensiplan.scenes.scene import check_scene_parameters, event_margin

        def pick(given: Any, scene_value: Any, default: Any) -> np.ndarray:
            value = given if given is not None else scene_value
            return np.asarray(default if value is None else value, dtype=float)

        box = pick(delta_p, scene.delta_p, system.delta_p)
        if box.shape == (system.param_dim,):
            # the box and the scene's events keep the true parameters physical (SceneError,
            # naming the scene field); then the planners' box widened for the events
            check_scene_parameters(scene, system, box, "overrides.delta_p"
                                   if delta_p is None and scene.delta_p is not None
                                   else "delta_p")
        margin = event_margin(scene, len(box)) if events_as_uncertainty else np.zeros(len(box))
        found = None
        if box.shape == margin.shape:
            found = system.parameter_bound_violation(box + margin)
        if found is not None:
            _, index, value = found
            _, bound = system.parameter_bound_text(index, value)
            raise ValueError(
                f"{scene.source or scene.name}: events: the planners cover the scene's box "
                f"widened by the events' changes (delta_p + {margin.tolist()}), whose corner "
                f"takes the true {system.param_names[index]} to {value:.6g}; {bound}"
            )
        gains = pick(gains, scene.gains, system.default_gains)
        if not np.all(np.isfinite(gains)):
            raise ValueError(f"gains: expected finite numbers, got {gains.tolist()}")
        input_min = pick(None, scene.input_min, system.input_min)
        input_max = pick(None, scene.input_max, system.input_max)
        if system.input_lower_bounds is not None:
            lowest = np.asarray(system.input_lower_bounds, float)
            below = input_min < lowest
            if below.any():
                k = int(np.argmax(below))
                raise ValueError(
                    f"input_min: {system.input_names[k]} = {input_min[k]:.6g} is below the "
                    f"lowest input the robot can produce ({lowest[k]:g}), got "
                    f"{input_min.tolist()}"
                )
        crossed = input_min >= input_max
        if crossed.any():
            k = int(np.argmax(crossed))
            side = "input_min" if scene.input_min is not None else "input_max"
            raise ValueError(
                f"{side}: input_min must be below input_max on every input, but "
                f"{system.input_names[k]} has [{input_min[k]:.6g}, {input_max[k]:.6g}] "
                f"(input_min {input_min.tolist()}, input_max {input_max.tolist()})"
            )
        rate, growth, at_rest = closed_loop_at_rest(
            system, scene.start.position, scene.start.yaw, gains
        )
        if growth > 1e-6 * max(rate, 1.0):
            raise ValueError(
                f"gains: the closed loop at rest at the start is unstable: a mode grows at "
                f"{growth:.4g} 1/s (largest real part of the linearised loop's eigenvalues), "
                f"got gains {gains.tolist()}"
            )
        outside = (at_rest < input_min) | (at_rest > input_max)
        if outside.any():
            k = int(np.argmax(outside))
            side = "input_max" if at_rest[k] > input_max[k] else "input_min"
            raise ValueError(
                f"{side}: the robot at rest at the start needs {system.input_names[k]} = "
                f"{at_rest[k]:.6g} (nominal model), outside the input bounds "
                f"[{input_min[k]:.6g}, {input_max[k]:.6g}]: no trajectory can start "
                f"(inputs at rest {np.round(at_rest, 6).tolist()})"
            )
        if max_step_s is None:
            max_step_s = min(PLANNING_MAX_STEP_S, stable_step_s(rate))
            if max_step_s >= MIN_PLANNING_STEP_S:
                max_step_s = NOMINAL_SAMPLE_TIME_S / substeps_per_interval(max_step_s)
            else:
                raise ValueError(
                    f"the gains make the closed loop too stiff to plan with: its fastest mode "
                    f"at rest at the start is {rate:.4g} 1/s, so the planners' RK4 checks would "
                    f"need steps of {max_step_s:.2g} s (h |lambda| <= {STEP_FACTOR:g}); at most "
                    f"{STEP_FACTOR / MIN_PLANNING_STEP_S:g} 1/s is planned (steps down to "
                    f"{MIN_PLANNING_STEP_S:g} s), got gains {np.asarray(gains).tolist()}"
                )
        return cls(
            system=system,
            scene=scene,
            checker=CollisionChecker(scene, backend="jax"),
            gains=gains,
            delta_p=box,
            event_margin=margin,
            input_min=input_min,
            input_max=input_max,
            seed=int(seed),
            max_step_s=float(max_step_s),
            tube_method=str(tube_method),
            fastest_mode_per_s=rate,
        )

    @property
    def planning_delta_p(self) -> np.ndarray:
        """(np,) the half-ranges the estimators cover: delta_p + event_margin."""
        return np.asarray(self.delta_p, dtype=float) + np.asarray(self.event_margin, dtype=float)

    def describe(self) -> dict[str, Any]:
        """JSON-ready record of the settings the estimators use."""
        return {
            "system": self.system.name,
            # the nominal model the controller and the tubes use (scene files set its box
            # delta_p, not these values)
            "nominal_params": dict(zip(self.system.param_names,
                                       np.asarray(self.system.nominal_params, float).tolist(),
                                       strict=True)),
            "gains": self.gains.tolist(),
            "delta_p": np.asarray(self.delta_p).tolist(),
            "event_margin": np.asarray(self.event_margin).tolist(),
            "planning_delta_p": self.planning_delta_p.tolist(),
            "input_min": self.input_min.tolist(),
            "input_max": self.input_max.tolist(),
            "max_step_s": self.max_step_s,
            "fastest_mode_per_s": self.fastest_mode_per_s,
            "tube_method": self.tube_method,
        }


# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------

EstimatorFactory = Callable[..., Any]
_REGISTRY: dict[str, EstimatorFactory] = {}
#: Estimators provided by other modules: importing the module registers the name.
_LAZY_MODULES: dict[str, str] = {"gru": "sensiplan.learning.estimator"}


def register_estimator(name: str, factory: EstimatorFactory) -> None:
    """Make ``make_estimator(name, context, **options)`` call ``factory(context, **options)``."""
    _REGISTRY[name] = factory


def available_estimators() -> list[str]:
    """Registered names plus the lazily importable ones."""
    return sorted(set(_REGISTRY) | set(_LAZY_MODULES))


def make_estimator(name: str, context: EstimatorContext, **options: Any) -> Any:
    """Build the estimator registered under ``name``; ValueError names the known ones."""
    if name not in _REGISTRY and name in _LAZY_MODULES:
        try:
            importlib.import_module(_LAZY_MODULES[name])
        except ModuleNotFoundError as error:
            raise ValueError(
                f"estimator {name!r} is not available in this build ({error.name} is missing)"
            ) from error
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown tube estimator {name!r}; known: {', '.join(available_estimators())}"
        )
    return _REGISTRY[name](context, **options)


# ----------------------------------------------------------------------------------------------
# Padding and batching
# ----------------------------------------------------------------------------------------------


def _padded_reference(
    edge: DesiredTrajectory, length: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(length, REF_DIM) reference, (length-1,) intervals and (length,) mask of one edge."""
    ref = edge.reference_samples()
    intervals = edge.intervals_s()
    extra = length - len(ref)
    mask = np.zeros(length, dtype=bool)
    mask[: len(ref)] = True
    ref = np.concatenate([ref, np.repeat(ref[-1:], extra, axis=0)])
    intervals = np.concatenate([intervals, np.zeros(extra)])
    return ref, intervals, mask


def _batches(
    edges: Sequence[DesiredTrajectory], batch_buckets: Sequence[int]
) -> list[tuple[int, int, list[int]]]:
    """Groups (padded length, padded batch size, edge indices) covering every edge."""
    by_length: dict[int, list[int]] = {}
    for i, edge in enumerate(edges):
        by_length.setdefault(bucket_size(edge.num_samples, LENGTH_BUCKETS), []).append(i)
    groups = []
    largest = batch_buckets[-1]
    for length, members in sorted(by_length.items()):
        for start in range(0, len(members), largest):
            chunk = members[start : start + largest]
            groups.append((length, bucket_size(len(chunk), batch_buckets), chunk))
    return groups


def _stack(states: Sequence[Any]) -> Any:
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *states)


def _unstack(batched: Any, count: int) -> list[Any]:
    host = jax.tree_util.tree_map(np.asarray, batched)
    return [jax.tree_util.tree_map(lambda x, i=i: x[i], host) for i in range(count)]


def edge_outcome(
    pose_ok: jax.Array, inputs_ok: jax.Array, mask: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(valid (B,), first failing sample (B,) or -1, reason code (B,)) of per-sample flags
    (B, T) over the masked samples, pure JAX: the last step every estimator shares. The reason
    is REASON_COLLISION when the first failing sample's pose fails, else REASON_INPUTS."""
    valid, first = _first_failure(pose_ok & inputs_ok, mask)
    first_pose_ok = jnp.take_along_axis(pose_ok, jnp.maximum(first, 0)[:, None], 1)[:, 0]
    reason = jnp.where(valid, REASON_OK, jnp.where(first_pose_ok, REASON_INPUTS, REASON_COLLISION))
    return valid, first, reason


def _first_failure(ok: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(valid, first failing sample or -1) of per-sample flags over the masked samples."""
    bad = mask & ~ok
    valid = ~jnp.any(bad, axis=-1)
    first = jnp.where(valid, -1, jnp.argmax(bad, axis=-1))
    return valid, first


def _results(valid, first, reason, children: list[Any] | None, count: int) -> list[EdgeResult]:
    valid, first, reason = np.asarray(valid), np.asarray(first), np.asarray(reason)
    out = []
    for i in range(count):
        if bool(valid[i]):
            out.append(EdgeResult(True, None if children is None else children[i], "", -1))
        else:
            out.append(EdgeResult(False, None, _REASONS[int(reason[i])], int(first[i])))
    return out


class BatchedEstimator(TubeEstimator):
    """Shared evaluate() (abstract): bucket, pad, call the subclass's jitted batch, unpack.

    Stateless estimators (``chunk_samples = None``) pad each edge to a length bucket. Stateful
    ones (rollouts) cut every edge into chunks of ``chunk_samples`` samples (the last sample of a
    chunk is the first of the next) and run all edges of a call chunk by chunk, carrying each
    edge's state: every jitted call then has the same (batch bucket, chunk) shape, so one
    compilation per batch bucket serves every edge length. A 1 s edge (21 samples) is exactly
    one chunk, i.e. one jitted call per batch of extensions; an edge that fails in a chunk is
    not simulated further.
    """

    chunk_samples: ClassVar[int | None] = None
    batch_buckets: ClassVar[tuple[int, ...]] = BATCH_BUCKETS

    @abc.abstractmethod
    def _call(self, parents: Any, ref: np.ndarray, intervals: np.ndarray, mask: np.ndarray):
        """(valid (B,), first (B,), reason (B,), children pytree with leading B or None)."""

    def evaluate(
        self, parents: Sequence[NodeState], edges: Sequence[DesiredTrajectory]
    ) -> list[EdgeResult]:
        if len(parents) != len(edges):
            raise ValueError(f"{len(parents)} parent states for {len(edges)} edges")
        if not edges:
            return []
        if self.chunk_samples is not None:
            return self._evaluate_chunked(parents, edges)
        results: list[EdgeResult | None] = [None] * len(edges)
        for length, batch, members in _batches(edges, self.batch_buckets):
            padded = members + [members[0]] * (batch - len(members))
            packed = [_padded_reference(edges[i], length) for i in padded]
            ref = np.stack([p[0] for p in packed])
            intervals = np.stack([p[1] for p in packed])
            mask = np.stack([p[2] for p in packed])
            parent_batch = _stack([parents[i] for i in padded]) if self.path_dependent else None
            valid, first, reason, children = self._call(parent_batch, ref, intervals, mask)
            child_list = None if children is None else _unstack(children, len(members))
            for i, result in zip(
                members, _results(valid, first, reason, child_list, len(members)), strict=True
            ):
                results[i] = result
        return results  # type: ignore[return-value]

    def _evaluate_chunked(
        self, parents: Sequence[NodeState], edges: Sequence[DesiredTrajectory]
    ) -> list[EdgeResult]:
        chunk = int(self.chunk_samples)
        step = chunk - 1
        refs = [e.reference_samples() for e in edges]
        intervals = [e.intervals_s() for e in edges]
        n_chunks = [max(1, math.ceil((len(r) - 1) / step)) for r in refs]
        states = list(parents)
        results: list[EdgeResult | None] = [None] * len(edges)
        largest = self.batch_buckets[-1]
        for k in range(max(n_chunks)):
            active = [i for i in range(len(edges)) if results[i] is None and k < n_chunks[i]]
            for start in range(0, len(active), largest):
                members = active[start : start + largest]
                batch = bucket_size(len(members), self.batch_buckets)
                padded = members + [members[0]] * (batch - len(members))
                ref = np.empty((batch, chunk, refs[0].shape[1]))
                dts = np.zeros((batch, step))
                mask = np.zeros((batch, chunk), dtype=bool)
                for row, i in enumerate(padded):
                    piece = refs[i][k * step : k * step + chunk]
                    ref[row, : len(piece)] = piece
                    ref[row, len(piece) :] = piece[-1]
                    piece_dt = intervals[i][k * step : k * step + step]
                    dts[row, : len(piece_dt)] = piece_dt
                    mask[row, : len(piece)] = True
                valid, first, reason, children = self._call(
                    _stack([states[i] for i in padded]), ref, dts, mask
                )
                valid, first, reason = np.asarray(valid), np.asarray(first), np.asarray(reason)
                child_list = _unstack(children, len(members))
                for row, i in enumerate(members):
                    if not bool(valid[row]):
                        results[i] = EdgeResult(
                            False, None, _REASONS[int(reason[row])], k * step + int(first[row])
                        )
                        continue
                    states[i] = child_list[row]
                    if k == n_chunks[i] - 1:
                        results[i] = EdgeResult(True, states[i], "", -1)
        return results  # type: ignore[return-value]

    def warmup(self, batches: Sequence[int] | None = None, lengths: Sequence[int] = (21,)) -> None:
        """Compile the jitted call for the given batch sizes (default: every batch bucket) and,
        for padded estimators, edge sample counts."""
        root = self.root(_rest_state())
        for n in lengths:
            edge = _rest_edge(n)
            for b in batches if batches is not None else self.batch_buckets:
                self.evaluate([root] * b, [edge] * b)


def _rest_state() -> np.ndarray:
    state = np.zeros(12)
    state[2] = 1.0
    return state


def _rest_edge(n: int) -> DesiredTrajectory:
    t = np.arange(n) * 0.05
    zeros = np.zeros((n, 3))
    position = np.tile([0.0, 0.0, 1.0], (n, 1))
    return DesiredTrajectory(
        t, position, zeros, zeros, zeros, np.zeros(n), np.zeros(n), np.zeros(n)
    )


def reference_from_flat(flat: np.ndarray) -> np.ndarray:
    """The reference vector (REF_DIM,) of a flat 12-vector (zero jerk and snap)."""
    from sensiplan.dynamics.system import (
        REF_ACCELERATION,
        REF_DIM,
        REF_POSITION,
        REF_VELOCITY,
        REF_YAW,
        REF_YAW_ACC,
        REF_YAW_RATE,
    )

    ref = np.zeros(REF_DIM)
    ref[REF_POSITION] = flat[0:3]
    ref[REF_YAW] = flat[3]
    ref[REF_VELOCITY] = flat[4:7]
    ref[REF_YAW_RATE] = flat[7]
    ref[REF_ACCELERATION] = flat[8:11]
    ref[REF_YAW_ACC] = flat[11]
    return ref


# ----------------------------------------------------------------------------------------------
# nominal
# ----------------------------------------------------------------------------------------------


@functools.cache
def _nominal_edge_check(system: ClosedLoopSystem) -> Callable:
    """The jitted nominal edge check of ``system`` (one per system: estimators of other scenes
    share its traces, the scene being an argument)."""

    def batch(ref, mask, world):
        positions, rotations = system.reference_poses(ref.reshape(-1, ref.shape[-1]))
        zero = jnp.zeros_like(positions)
        ok = world_collision_free(world, positions, rotations, zero).reshape(mask.shape)
        valid, first = _first_failure(ok, mask)
        return valid, first, jnp.where(valid, REASON_OK, REASON_COLLISION)

    return jax.jit(batch)


class NominalEstimator(BatchedEstimator):
    """Desired states checked with the robot shape, no tubes, no dynamics (stateless)."""

    name = "nominal"
    path_dependent = False

    def __init__(self, context: EstimatorContext) -> None:
        self.context = context
        self._world = context.checker.world
        self._batch = _nominal_edge_check(context.system)

    def root(self, start: Any) -> NodeState:
        return None

    def _call(self, parents, ref, intervals, mask):
        valid, first, reason = self._batch(ref, mask, self._world)
        return valid, first, reason, None


register_estimator("nominal", lambda context, **options: NominalEstimator(context, **options))


# ----------------------------------------------------------------------------------------------
# exact
# ----------------------------------------------------------------------------------------------


@functools.cache
def _exact_edge_check(system: ClosedLoopSystem, max_step_s: float, method: str) -> Callable:
    """The jitted exact edge check (rollout with sensitivity, tubes, continuous robust check),
    one per (system, RK4 step, tube method): estimators of other scenes, gains or bounds share
    its traces (those are arguments)."""
    n_sub = substeps_per_interval(max_step_s)

    def batch(init, ref, intervals, mask, gains, p_c, delta_p, u_min, u_max, world):
        collision = functools.partial(world_collision_free, world)
        half_extents, center = world.robot_half_extents, world.robot_center
        out = batched_closed_loop_rollout(
            system,
            ref,
            intervals,
            init,
            None,
            gains,
            p_c,
            max_step_s=max_step_s,
            with_sensitivity=True,
            dense=True,
        )
        # Continuous-time check of poses and inputs at every substep
        # (evaluation.robustness.continuous_robust_flags, shared with A-Optim).
        pose_ok, inputs_ok, r_pos, r_rot = continuous_robust_flags(
            system, out, delta_p, method, collision, half_extents, center, u_min, u_max
        )
        valid, first, reason = edge_outcome(pose_ok, inputs_ok, mask)
        samples = (
            out.q,
            out.u,
            tube_radii(out.Pi, delta_p, method),
            tube_radii(out.Theta, delta_p, method),
            r_pos[:, ::n_sub],
            r_rot[:, ::n_sub],
        )
        return valid, first, reason, out.final, samples

    # One program per batch bucket, all with the process's XLA options (configure_jax: the LLVM
    # IR emitter). XLA's MLIR fusion emitters, once used for batches > 1, compiled the batch of
    # 8 in 20 s of CPU against 8 s and ran it slower (1.72-1.95 against 1.51 ms per edge;
    # docs/results.md).
    return jax.jit(batch)


class ExactEstimator(BatchedEstimator):
    """Closed loop + sensitivity from the parent's RolloutState; robust check with exact tubes."""

    name = "exact"
    path_dependent = True
    chunk_samples = ROLLOUT_CHUNK_SAMPLES
    batch_buckets = ROLLOUT_BATCH_BUCKETS

    def __init__(self, context: EstimatorContext) -> None:
        self.context = context
        system = context.system
        self._batch = _exact_edge_check(system, context.max_step_s, context.tube_method)
        self._constants = (
            *(
                jnp.asarray(x, dtype=jnp.float64)
                for x in (
                    context.gains,
                    system.nominal_params,
                    context.planning_delta_p,
                    context.input_min,
                    context.input_max,
                )
            ),
            context.checker.world,  # the scene as an argument: no constants baked in
        )

    def root(self, start: Any) -> NodeState:
        state = initial_rollout_state(self.context.system, reference_from_flat(flat_vector(start)))
        return jax.tree_util.tree_map(np.asarray, state)

    def _call(self, parents, ref, intervals, mask):
        return self._batch(parents, ref, intervals, mask, *self._constants)[:4]

    def tubes(self, trajectory: DesiredTrajectory) -> Any:
        """Exact tubes (``sensitivity.tubes.Tubes``, the context's tube method, with the pose
        radii r_pos and r_rot) of a whole trajectory from rest on
        its first sample, computed chunk by chunk with this estimator's compiled call (no new
        compilation for a new trajectory length)."""
        ref = trajectory.reference_samples()
        dts = trajectory.intervals_s()
        chunk = self.chunk_samples
        step = chunk - 1
        state = initial_rollout_state(self.context.system, ref[0])
        state = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], state)
        pieces: list[list[np.ndarray]] = [[], [], [], [], [], []]
        n = len(ref)
        n_chunks = max(1, math.ceil((n - 1) / step))
        for k in range(n_chunks):
            piece = ref[k * step : k * step + chunk]
            padded = np.concatenate([piece, np.repeat(piece[-1:], chunk - len(piece), 0)])
            piece_dt = dts[k * step : k * step + step]
            padded_dt = np.concatenate([piece_dt, np.zeros(step - len(piece_dt))])
            mask = np.zeros((1, chunk), dtype=bool)
            mask[0, : len(piece)] = True
            *_, final, samples = self._batch(
                state, padded[None], padded_dt[None], mask, *self._constants
            )
            # a chunk's last sample is the next chunk's first (the same state): its input is
            # the next chunk's, for the interval after it (sensitivity.rollout._join_chunks)
            keep = slice(0, len(piece) if k == n_chunks - 1 else len(piece) - 1)
            for store, value in zip(pieces, samples, strict=True):
                store.append(np.asarray(value)[0, keep])
            state = jax.tree_util.tree_map(np.asarray, final)
        q, u, r_q, r_u, r_pos, r_rot = (np.concatenate(p) for p in pieces)
        positions, rotations = (np.asarray(a) for a in poses_from_states(self.context.system, q))
        return Tubes(
            t_s=np.asarray(trajectory.t_s),
            q=q,
            u=u,
            r_q=r_q,
            r_u=r_u,
            Pi=np.zeros((0,)),
            Theta=np.zeros((0,)),
            method=self.context.tube_method,
            final=jax.tree_util.tree_map(lambda x: x[0], state),
            positions=positions,
            rotations=rotations,
            r_pos=r_pos,
            r_rot=r_rot,
        )


register_estimator("exact", lambda context, **options: ExactEstimator(context, **options))


# ----------------------------------------------------------------------------------------------
# particles (RandUP)
# ----------------------------------------------------------------------------------------------


@functools.cache
def _particle_edge_check(system: ClosedLoopSystem, max_step_s: float) -> Callable:
    """The jitted RandUP edge check (particle rollouts, sample check), one per (system, RK4
    step): estimators of other scenes or particle draws share its traces."""

    def batch(init, ref, intervals, mask, params, padding, gains, p_c, u_min, u_max, world):
        collision = functools.partial(world_collision_free, world)
        b, t = mask.shape
        n = params.shape[0]
        flat_init = jax.tree_util.tree_map(lambda x: x.reshape((b * n,) + x.shape[2:]), init)
        rep = lambda x: jnp.repeat(x, n, axis=0)
        out = batched_closed_loop_rollout(
            system,
            rep(ref),
            rep(intervals),
            flat_init,
            jnp.tile(params, (b, 1)),
            gains,
            p_c,
            max_step_s=max_step_s,
            with_sensitivity=False,
        )
        positions, rotations = system.poses(out.q.reshape(b * n * t, -1))
        u = out.u.reshape(b * n * t, -1)
        pose_ok, inputs_ok = robust_sample_flags(
            collision,
            None,
            positions,
            rotations,
            jnp.full_like(positions, padding),
            u,
            jnp.zeros_like(u),
            u_min,
            u_max,
        )
        pose_ok = jnp.all(pose_ok.reshape(b, n, t), axis=1)
        inputs_ok = jnp.all(inputs_ok.reshape(b, n, t), axis=1)
        valid, first, reason = edge_outcome(pose_ok, inputs_ok, mask)
        final = jax.tree_util.tree_map(lambda x: x.reshape((b, n) + x.shape[1:]), out.final)
        return valid, first, reason, final

    return jax.jit(batch)


class ParticleEstimator(BatchedEstimator):
    """RandUP: nominal + (num_particles - 1) uniform parameter draws in the delta_p box."""

    name = "particles"
    path_dependent = True
    chunk_samples = ROLLOUT_CHUNK_SAMPLES
    batch_buckets = (1, 4)

    def __init__(
        self, context: EstimatorContext, num_particles: int = 20, padding_m: float = 0.0
    ) -> None:
        if num_particles < 1:
            raise ValueError(f"num_particles must be >= 1, got {num_particles}")
        if not (padding_m >= 0.0 and math.isfinite(padding_m)):
            raise ValueError(f"padding_m must be a finite number >= 0 [m], got {padding_m!r}")
        self.context = context
        self.num_particles = int(num_particles)
        self.padding_m = float(padding_m)
        system = context.system
        self._batch = _particle_edge_check(system, context.max_step_s)
        self._constants = (
            *(
                jnp.asarray(x, dtype=jnp.float64)
                for x in (
                    context.gains,
                    system.nominal_params,
                    context.input_min,
                    context.input_max,
                )
            ),
            context.checker.world,
        )
        self.reseed(context.seed)

    def reseed(self, seed: int) -> None:
        """Draw the particles' parameters again (once per plan): row 0 is p_c."""
        system = self.context.system
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5A4D]))
        p_c = np.asarray(system.nominal_params, float)
        draws = rng.uniform(-1.0, 1.0, size=(self.num_particles - 1, len(p_c)))
        self.parameters = np.concatenate([p_c[None], p_c + draws * self.context.planning_delta_p])

    def root(self, start: Any) -> NodeState:
        state = initial_rollout_state(self.context.system, reference_from_flat(flat_vector(start)))
        return jax.tree_util.tree_map(
            lambda x: np.repeat(np.asarray(x)[None], self.num_particles, axis=0), state
        )

    def _call(self, parents, ref, intervals, mask):
        return self._batch(
            parents,
            ref,
            intervals,
            mask,
            jnp.asarray(self.parameters),
            jnp.asarray(self.padding_m, dtype=jnp.float64),
            *self._constants,
        )


register_estimator("particles", lambda context, **options: ParticleEstimator(context, **options))

__all__ = [
    "BATCH_BUCKETS",
    "LENGTH_BUCKETS",
    "EstimatorContext",
    "ExactEstimator",
    "NominalEstimator",
    "ParticleEstimator",
    "RolloutState",
    "available_estimators",
    "bucket_size",
    "edge_outcome",
    "make_estimator",
    "reference_from_flat",
    "register_estimator",
]
