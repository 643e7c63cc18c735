"""The `gru` tube estimator (paper Alg. 2 with learned tubes) and GRU tubes for one trajectory.

Node state (`GruNodeState`): the GRU hidden state h (H,) float32 after the node's desired
state and the network's output y (11,) at the node (used for the edge's first sample, which is
the parent's last one). No rollout state: the estimator does not simulate.

Edge evaluation, rollout-free: edges are cut into 1 s chunks of 21 samples carried by the
hidden state (like the rollout estimators' edges), and one jitted call checks up to
``CHUNK_BUCKETS[-1]`` chunks of every edge of a batch (one program per (batch bucket, chunk
bucket), one packed array in and one out; `GruEstimator.evaluate`), with the verdicts of one
call per chunk (`evaluate_chunk_by_chunk`, tested). Per chunk:
1. The nominal motion is the desired one: with the full Lee feed-forward the nominal closed loop
   (p = p_c) tracks its reference within 1e-6 m (measured in tests/test_learning.py), so the
   poses checked are the reference poses (`ClosedLoopSystem.reference_poses`) at every RK4
   substep of the interpolated reference, and the nominal inputs those of the closed loop on its
   reference (the flatness state `system.initial_state(ref)` through the controller's output).
   ``NOMINAL_DEVIATION_M`` (0.1 mm) is added to the position radii to cover the difference.
   (The paper's SimulateExecution is thus replaced by a closed form; the network is not asked to
   predict a deviation six orders of magnitude below its own error.)
2. GRU(pi_d, h_0): the network reads the features its card declares (`card_feature_set`:
   "world" or "yaw_frame", gru.features_from_reference) of the desired states of samples
   1..T-1 (sample 0 is the parent's last, already read) starting from the parent's hidden
   state, and returns the radii and h_F. Chaining edges therefore equals one prediction over
   the joined trajectory.
3. IsRobust, in continuous time (`evaluation.robustness.continuous_pose_flags`): at every
   substep the robot box grown by r_q + offset (the radii of the sample ending the substep's
   interval, the larger of the neighbours') and the motion margin to the neighbouring substeps
   is collision-free and inside the workspace, and at every sample u -/+ (r_u + offset) is within
   the input bounds (u from step 1; the GRU's own u is not used for the check). The network
   predicts no orientation tube, so the attitude deviation is not in the growth (the `exact`
   estimator has it).

The safety offset (card "safety_offset": per output, chosen on the validation set; its "rule"
says how, e.g. a one-sided quantile of the under-prediction) is applied unless the estimator is
built with `offset=False`. A model whose card differs from the context in delta_p, gains, sample
time, system or steering is refused (ModelError naming the field).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from sensiplan.dynamics.system import REF_DIM
from sensiplan.evaluation.robustness import continuous_pose_flags
from sensiplan.learning.gru import (
    R_Q,
    R_U,
    GruModel,
    ModelError,
    U,
    card_feature_set,
    check_card,
    features_from_reference,
    load_model,
    predict_jit,
)
from sensiplan.planners.core import EdgeResult, flat_vector
from sensiplan.planners.estimators import (
    _REASONS,
    ROLLOUT_CHUNK_SAMPLES,
    BatchedEstimator,
    _rest_edge,
    bucket_size,
    edge_outcome,
    reference_from_flat,
    register_estimator,
)
from sensiplan.scenes.collision import world_collision_free
from sensiplan.sensitivity.rollout import (
    closed_loop_rollout,
    dense_reference,
    initial_rollout_state,
    sample_references,
    substeps_per_interval,
)

DEFAULT_MODEL_DIR = Path(__file__).resolve().parent.parent / "models" / "default"


#: Added to the GRU's position radii [m]: covers the distance between the nominal closed loop
#: and the desired motion the estimator checks instead of simulating it. With the full Lee
#: feed-forward the loop tracks within 1e-6 m (tests/test_learning.py measures it on random
#: edges); this is 100x that.
NOMINAL_DEVIATION_M = 1e-4

#: Chunks of 21 samples (1 s) one gru call checks per edge: with snap steering half of the
#: extensions in the empty room of benchmarks/iterations.py are cut after 1 s (22-57
#: samples), and one call of 3 chunks costs less than two of one (the network and the check
#: are a few hundred kernels whatever the length). Longer edges take further calls.
CHUNK_BUCKETS: tuple[int, ...] = (1, 2, 3)


class GruNodeState(NamedTuple):
    """What a tree node stores for the gru estimator (a pytree): no rollout state."""

    hidden: Any  # (H,) float32
    output: Any  # (11,) float32, physical units


def resolve_model_dir(model: str | Path | None) -> Path:
    """The model directory to use: `model`, or the shipped default."""
    path = DEFAULT_MODEL_DIR if model is None else Path(model)
    if not (path / "card.json").is_file():
        raise ModelError(f"{path}: no GRU model here (card.json missing)")
    return path


def load_checked_model(model_dir, *, delta_p=None, gains=None, sample_time_s=None,
                       system_name=None, steering=None, bounds=None):
    """load_model + check_card against the scene/system values (ModelError naming the field)."""
    path = resolve_model_dir(model_dir)
    model, card = load_model(path)
    check_card(card, delta_p=delta_p, gains=gains, sample_time_s=sample_time_s,
               source=str(path / "card.json"), system_name=system_name, steering=steering,
               bounds=bounds)
    return model, card


def _offsets(card: dict, use_offset: bool) -> tuple[np.ndarray, np.ndarray]:
    values = np.asarray(card.get("safety_offset", {}).get("values", np.zeros(11)), float)
    if values.shape != (11,):
        raise ModelError(f"model card: field 'safety_offset.values' must hold 11 numbers, got "
                         f"{values.shape}")
    if not use_offset:
        values = np.zeros(11)
    return values[R_Q], values[R_U]


class GruEstimator(BatchedEstimator):
    """GRU tubes from the parent's hidden state around the desired motion, no simulation
    (paper Alg. 2 with learned tubes; module docstring)."""

    name = "gru"
    path_dependent = True
    # Edges are cut into 1 s chunks carried by the hidden state (as the rollouts carry theirs):
    # one compilation per (batch bucket, chunk bucket) serves every edge length, so the warm-up
    # covers every shape a plan can need.
    chunk_samples = ROLLOUT_CHUNK_SAMPLES

    def __init__(self, context, model: str | Path | None = None, offset: bool = True,
                 sample_time_s: float = 0.05) -> None:
        self.context = context
        self.model_dir = resolve_model_dir(model)
        self.model, self.card = load_checked_model(
            self.model_dir, delta_p=context.planning_delta_p, gains=context.gains,
            sample_time_s=sample_time_s, system_name=context.system.name,
            steering=context.options.get("steering"),
            bounds=None if context.scene is None else context.scene.bounds.to_dict())
        self.sample_time_s = float(sample_time_s)
        self.feature_set = feature_set = card_feature_set(self.card)
        off_q, off_u = _offsets(self.card, offset)
        system = context.system

        n_sub = substeps_per_interval(context.max_step_s)

        def nominal_input(ref, p_c, gains):
            # The input of the closed loop on its reference (the flatness state).
            q, xi = system.initial_state(ref, p_c)
            return system.controller_output(xi, q, ref, p_c, gains)

        # The network's arrays are a jit argument and its structure is closed over: a plain
        # jax.jit dispatches in a few microseconds, eqx.filter_jit re-partitions the model on
        # every call.
        weights, structure = eqx.partition(self.model, eqx.is_array)

        def outputs(net, hidden, out0, ref, mask):
            # The network over samples 1..T-1 of (B, T) chunks from the parent's state:
            # outputs (B, T, 11) (sample 0: the parent's last) and the hidden state after.
            x = features_from_reference(ref[:, 1:], feature_set, xp=jnp)
            y, h_final = net.predict(x, hidden, mask[:, 1:])
            return jnp.concatenate([out0[:, None, :], y], axis=1), h_final

        def verdicts(y, ref, intervals, mask, gains, p_c, u_min, u_max, world):
            # IsRobust of (N, T) chunks with their GRU outputs: (valid, first, reason) (N,).
            collision = functools.partial(world_collision_free, world)
            half_extents, center = world.robot_half_extents, world.robot_center
            t = mask.shape[1]
            r_pos = (y[..., R_Q] + off_q).astype(jnp.float64) + NOMINAL_DEVIATION_M
            r_u = (y[..., R_U] + off_u).astype(jnp.float64)
            # Continuous check of the desired poses at every substep; each substep takes
            # the radii of the sample ending its interval (and the neighbours' max). The
            # GRU predicts no orientation tube: r_rot = 0.
            positions, rotations = system.reference_poses(
                dense_reference(ref, intervals, n_sub)
            )
            sample_of = jnp.concatenate(
                [jnp.zeros(1, int), 1 + jnp.arange((t - 1) * n_sub) // n_sub]
            )
            r_dense = r_pos[:, sample_of]
            pose_ok = continuous_pose_flags(
                collision, positions, rotations, r_dense, jnp.zeros_like(r_dense),
                half_extents, center, n_sub,
            )
            # the input on both sides of each sample, with the interpolant's reference the
            # closed loop flies there (sensitivity.sample_references: the snap jumps)
            flown, before = jax.vmap(sample_references)(ref, intervals)
            inputs = jax.vmap(jax.vmap(nominal_input, (0, None, None)), (0, None, None))
            u, u_before = inputs(flown, p_c, gains), inputs(before, p_c, gains)
            inputs_ok = jnp.all(
                (u - r_u >= u_min) & (u + r_u <= u_max)
                & (u_before - r_u >= u_min) & (u_before + r_u <= u_max),
                axis=-1,
            )
            return edge_outcome(pose_ok, inputs_ok, mask)

        def last_output(y, mask):
            last = jnp.maximum(jnp.sum(mask, axis=1) - 1, 0)
            return jnp.take_along_axis(y, last[:, None, None], 1)[:, 0]

        @jax.jit
        def chunk_batch(weights, hidden, out0, ref, intervals, mask, *constants):
            # One chunk per row and call: the reference path (evaluate_chunk_by_chunk).
            y, h_final = outputs(eqx.combine(weights, structure), hidden, out0, ref, mask)
            valid, first, reason = verdicts(y, ref, intervals, mask, *constants)
            return valid, first, reason, GruNodeState(h_final, last_output(y, mask))

        chunk, step, ref_dim = self.chunk_samples, self.chunk_samples - 1, REF_DIM
        hidden_size = self.model.hidden_size

        constants = (
            *(jnp.asarray(x, dtype=jnp.float64)
              for x in (context.gains, system.nominal_params, context.input_min,
                        context.input_max)),
            context.checker.world,  # the scene as an argument
        )
        # The network's arrays and the constants (38 arrays) as one float64 vector, unpacked
        # inside the program (float32, bool: exact): the dispatch of a jitted call costs about
        # 1-2 us per array (measured: 0.15 against 0.18 ms for a whole one-chunk call).
        params, unravel = ravel_pytree((weights, constants))

        @jax.jit
        def packed_batch(params, rows):
            # C chunks of each of B edges in one call (C from the row length, layout of
            # _pack_rows), one array in and one out: a host round trip costs about as much as
            # the network. The network runs chunk after chunk on the per-chunk call's shapes,
            # carrying its state, and each chunk is checked as a call of its own checks it
            # (its first sample is the previous chunk's last; neighbour max and motion margins
            # stop at the chunk's ends), all B * C chunks in one batch: the verdicts, first
            # failing samples and children of chunk_batch called chunk by chunk.
            weights, constants = unravel(params)
            net = eqx.combine(weights, structure)
            b = rows.shape[0]
            n_chunks = (rows.shape[1] - hidden_size - 11) // (ref_dim + 1) // step
            length = n_chunks * step + 1
            at = length * ref_dim
            ref = rows[:, :at].reshape(b, length, ref_dim)
            intervals = rows[:, at : at + length - 1]
            at += length - 1
            hidden = rows[:, at : at + hidden_size].astype(jnp.float32)
            out0 = rows[:, at + hidden_size : at + hidden_size + 11].astype(jnp.float32)
            n_real = rows[:, at + hidden_size + 11].astype(jnp.int32)
            mask = jnp.arange(length)[None, :] < n_real[:, None]
            index = step * jnp.arange(n_chunks)[:, None] + jnp.arange(chunk)[None, :]
            ref_c, mask_c, dt_c = ref[:, index], mask[:, index], intervals[:, index[:, :-1]]
            h, y0, ys = hidden, out0, []
            for c in range(n_chunks):  # a chunk past the edge's end is masked: h is kept
                y, h = outputs(net, h, y0, ref_c[:, c], mask_c[:, c])
                ys.append(y)
                y0 = last_output(y, mask_c[:, c])
            flat = lambda a: a.reshape((b * n_chunks,) + a.shape[2:])
            valid, first, reason = (
                a.reshape(b, n_chunks)
                for a in verdicts(flat(jnp.stack(ys, 1)), flat(ref_c), flat(dt_c),
                                  flat(mask_c), *constants)
            )
            failed = jnp.any(~valid, axis=1)
            worst = jnp.argmax(~valid, axis=1)  # the first failing chunk
            pick = lambda a: jnp.take_along_axis(a, worst[:, None], 1)[:, 0]
            # the child: h after the last chunk (= after the last real one), y at the edge's
            # last real sample (= the last real chunk's last output, carried in y0)
            columns = [~failed, jnp.where(failed, worst * step + pick(first), -1),
                       jnp.where(failed, pick(reason), 0)]
            return jnp.concatenate(
                [jnp.stack(columns, 1).astype(jnp.float64), h.astype(jnp.float64),
                 y0.astype(jnp.float64)], axis=1)

        self._chunk_batch = chunk_batch
        self._batch = packed_batch
        self._params = params
        self._weights = weights
        self._constants = constants

    def root(self, start: Any) -> GruNodeState:
        """h = the GRU after reading the start state (the robot rests on it)."""
        ref0 = reference_from_flat(flat_vector(start))
        x = features_from_reference(ref0[None, None], self.feature_set)  # (1, 1, input_dim)
        # one jitted call (an eager predict compiles each of its operations on first use)
        y, h = predict_jit(self.model, x, np.zeros((1, self.model.hidden_size), np.float32),
                           np.ones((1, 1), bool))  # fmt: skip
        return GruNodeState(np.asarray(h[0]), np.asarray(y[0, 0]))

    def evaluate(self, parents: Sequence[GruNodeState], edges) -> list:
        """Verdicts of `edges` from `parents` (EdgeResult each): every edge's first
        CHUNK_BUCKETS[-1] chunks in one call, grouped by chunk bucket and batch bucket, longer
        edges in further rounds from the carried state. The same verdicts, first failing
        samples and children as `evaluate_chunk_by_chunk` (tests/test_gru_path.py)."""
        self._check_sample_time(edges)
        if len(parents) != len(edges):
            raise ValueError(f"{len(parents)} parent states for {len(edges)} edges")
        step = self.chunk_samples - 1
        refs = [e.reference_samples() for e in edges]
        dts = [e.intervals_s() for e in edges]
        n_chunks = [max(1, math.ceil((len(r) - 1) / step)) for r in refs]
        done = [0] * len(edges)  # chunks checked so far
        states = list(parents)
        results: list[EdgeResult | None] = [None] * len(edges)
        largest, most = self.batch_buckets[-1], CHUNK_BUCKETS[-1]
        while True:
            groups: dict[int, list[int]] = {}
            for i, result in enumerate(results):
                if result is None:
                    todo = min(n_chunks[i] - done[i], most)
                    groups.setdefault(bucket_size(todo, CHUNK_BUCKETS), []).append(i)
            if not groups:
                return results  # type: ignore[return-value]
            for chunks, members in sorted(groups.items()):
                for start in range(0, len(members), largest):
                    group = members[start : start + largest]
                    rows = self._pack_rows(
                        [(refs[i], dts[i], done[i] * step, states[i]) for i in group], chunks,
                        bucket_size(len(group), self.batch_buckets))
                    out = np.asarray(self._batch(self._params, rows))
                    for row, i in zip(out, group, strict=False):
                        verdict = self._verdict(row, done[i] * step)
                        if not verdict.valid:
                            results[i] = verdict
                            continue
                        states[i] = verdict.child
                        done[i] = min(done[i] + chunks, n_chunks[i])
                        if done[i] == n_chunks[i]:
                            results[i] = verdict

    def _verdict(self, row: np.ndarray, offset: int) -> EdgeResult:
        # a row of packed_batch's output: [valid, first, reason, h (H), y (11)]
        if row[0] < 0.5:
            return EdgeResult(False, None, _REASONS[int(row[2])], offset + int(row[1]))
        hidden_size = self.model.hidden_size
        return EdgeResult(True, GruNodeState(row[3 : 3 + hidden_size].astype(np.float32),
                                             row[3 + hidden_size :].astype(np.float32)), "", -1)

    def _pack_rows(self, items, chunks: int, batch: int) -> np.ndarray:
        """(batch, L REF_DIM + L - 1 + H + 11 + 1) float64 rows, L = chunks * 20 + 1: from
        sample `offset` of each (ref, intervals, offset, parent state), the reference
        samples (the last one repeated past the edge's end), the intervals (0 there), the
        parent's hidden state and output (float32, exact in float64) and the number of real
        samples. Rows past the items repeat the first."""
        step = self.chunk_samples - 1
        length = chunks * step + 1
        hidden_size = self.model.hidden_size
        at_dt = length * REF_DIM
        at_h = at_dt + length - 1
        rows = np.zeros((batch, at_h + hidden_size + 12))
        for row, (ref, dts, offset, state) in zip(rows, items, strict=False):
            piece = ref[offset : offset + length]
            n = len(piece)
            block = row[:at_dt].reshape(length, REF_DIM)
            block[:n] = piece
            block[n:] = piece[-1]
            piece_dt = dts[offset : offset + length - 1]
            row[at_dt : at_dt + len(piece_dt)] = piece_dt
            row[at_h : at_h + hidden_size] = state.hidden
            row[at_h + hidden_size : at_h + hidden_size + 11] = state.output
            row[-1] = n
        rows[len(items) :] = rows[0]
        return rows

    def evaluate_chunk_by_chunk(self, parents: Sequence[GruNodeState], edges) -> list:
        """The reference evaluation: one jitted call per 21-sample chunk and batch
        (BatchedEstimator's chunked path), five arrays in and out; `evaluate` gives its
        results in fewer calls."""
        self._check_sample_time(edges)
        return super().evaluate(parents, edges)

    def _check_sample_time(self, edges) -> None:
        for edge in edges:
            if edge.num_samples >= 3:
                dt = float(edge.t_s[1] - edge.t_s[0])
                if abs(dt - self.sample_time_s) > 1e-6:
                    raise ModelError(
                        f"{self.model_dir / 'card.json'}: field 'sample_time_s' is "
                        f"{self.sample_time_s} but an edge is sampled every {dt} s")

    def warmup(self, batches: Sequence[int] | None = None, lengths: Sequence[int] = ()) -> None:
        """Compile the call of every chunk bucket for the given batch sizes (default: every
        batch bucket); they serve every edge length (`lengths` is accepted for the shared
        signature and not needed)."""
        root = self.root(np.r_[0.0, 0.0, 1.0, np.zeros(9)])
        for b in batches if batches is not None else self.batch_buckets:
            for chunks in CHUNK_BUCKETS:
                edge = _rest_edge(chunks * (self.chunk_samples - 1) + 1)
                self.evaluate([root] * b, [edge] * b)

    def _call(self, parents, ref, intervals, mask):
        # host arrays go to the jitted call as they are: a jnp.asarray each would be an eager
        # device_put dispatch (5 of them cost about 0.25 ms per call, a fifth of an edge)
        return self._chunk_batch(self._weights, np.asarray(parents.hidden),
                                 np.asarray(parents.output), ref, intervals, mask,
                                 *self._constants)


register_estimator("gru", lambda context, **options: GruEstimator(context, **options))


# ---------------------------------------------------------------------------- one trajectory
class GruTubes(NamedTuple):
    """GRU tubes of one trajectory, in the `Tubes` layout (what write_tubes_csv needs).

    t_s (T,) [s]; q (T, 13) nominal simulated state; u (T, 4) GRU nominal inputs [(rad/s)^2];
    r_q (T, 13) [state units]: GRU radii for x, y, z, NaN for states the GRU does not predict;
    r_u (T, 4) GRU input radii; u_simulated (T, 4) the nominal simulation's inputs;
    offset_applied: whether the card's safety offset was added to the radii; r_rot, u_dense,
    r_u_dense, substeps, u_before, r_u_before: None (the GRU predicts no orientation radii,
    and only at the samples; the fields keep the `Tubes` layout)."""

    t_s: np.ndarray
    q: np.ndarray
    u: np.ndarray
    r_q: np.ndarray
    r_u: np.ndarray
    u_simulated: np.ndarray
    offset_applied: bool
    r_rot: np.ndarray | None = None
    u_dense: np.ndarray | None = None
    r_u_dense: np.ndarray | None = None
    substeps: int | None = None
    u_before: np.ndarray | None = None
    r_u_before: np.ndarray | None = None


def predict_tubes(model: GruModel, card: dict, system, traj, *, gains=None,
                  max_step_s: float = 0.01, offset: bool = False) -> GruTubes:
    """GRU-predicted tubes along a desired trajectory starting from the root (h_0 = 0), and
    the nominal states from a rollout without sensitivity. Checks the card against `system`'s
    delta_p, the gains used and the trajectory's sample time (ModelError naming the field)."""
    gains = np.asarray(system.default_gains if gains is None else gains, float)
    dt = float(traj.t_s[1] - traj.t_s[0]) if traj.num_samples >= 3 else None
    check_card(card, delta_p=system.delta_p, gains=gains, sample_time_s=dt)
    ref = traj.reference_samples()
    init = initial_rollout_state(system, jnp.asarray(ref[0]))
    out = closed_loop_rollout(system, jnp.asarray(ref), jnp.asarray(traj.intervals_s()), init,
                              gains=jnp.asarray(gains), max_step_s=max_step_s,
                              with_sensitivity=False)
    y, _ = model.predict(jnp.asarray(features_from_reference(ref, card_feature_set(card))))
    y = np.asarray(y, dtype=np.float64)
    off_q, off_u = _offsets(card, offset)
    q = np.asarray(out.q)
    r_q = np.full(q.shape, np.nan)
    r_q[:, 0:3] = y[:, R_Q] + off_q
    return GruTubes(t_s=np.asarray(traj.t_s), q=q, u=y[:, U], r_q=r_q, r_u=y[:, R_U] + off_u,
                    u_simulated=np.asarray(out.u), offset_applied=bool(offset))


def gru_tubes(system, traj, *, gains=None, delta_p=None, method: str = "ellipsoid",
              max_step_s: float = 0.01, model: str | Path | None = None,
              offset: bool = False) -> GruTubes:
    """`sensiplan tubes --tubes gru`: load `model` (default: the shipped one), refuse a card
    whose delta_p / gains / sample time differ from the ones in use, and predict the tubes.
    Only the ellipsoid radii were learned; method "box" is refused (ModelError)."""
    if method != "ellipsoid":
        raise ModelError(f"--method {method}: the GRU was trained on ellipsoid radii (eq. 4) only")
    dt = float(traj.t_s[1] - traj.t_s[0]) if traj.num_samples >= 3 else None
    net, card = load_checked_model(
        model, delta_p=system.delta_p if delta_p is None else delta_p,
        gains=system.default_gains if gains is None else gains, sample_time_s=dt,
        system_name=system.name)
    return predict_tubes(net, card, system, traj, gains=gains, max_step_s=max_step_s,
                         offset=offset)
