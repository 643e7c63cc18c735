"""Nearest neighbours under the steering lower bound, without evaluating it on every node
(issue 14, item 4).

The planners rank tree nodes by ``SteeringMethod.duration_lower_bound`` (LB) before computing
exact steering durations. Evaluating LB on every node costs 1.7 ms at 1,000 nodes and 19 ms at
10,000 (the issue's measurement; it is about 40 numpy passes over (N, 4) arrays).
``NeighbourFilter`` returns the same nodes in the same order, evaluating LB only on the nodes
that a cheaper, provably smaller bound (the *travel bound*, one compiled pass) cannot rule out.

**Why not a k-d tree on positions / v_max.** LB >= max_i |p_b,i - p_a,i| / v_max,i holds (up
to LB's factor 1 - 1e-9, below), but it prunes little where it matters: in the 6 x 6 x
3 m benchmark room the whole room is 1.2 s across at 5 m/s, while the 4th smallest LB of a
sampled state against an RRT* tree is about 0.5 s and RRT*'s radius 2 s; the quadrotor never
gets near v_max there, it is acceleration-bound.
``benchmarks/nearest.py`` counts the nodes each pre-filter admits below the 4th smallest LB:
the speed bound most of them (an index on it would return those), the travel bound a few
in ten thousand. The travel bound couples position and mean velocity (v_mean T below), so no
fixed distance between embedded points - a k-d tree's metric - reproduces it; it is evaluated
instead on every node in one compiled pass (numba).

**The travel bound is below LB** (proof from ``steering.kinospline``; neither
``KinosplineSteering`` nor ``RuckigSteering`` overrides ``duration_lower_bound``). LB is
``(1 - 1e-9) * max over DOFs of max(T_di, T_acc)`` with, per DOF (bounds v_max, a_max, j_max,
s_max),

- T_di = ``double_integrator_min_time(d, clip(v_a), clip(v_b))``, d = p_b - p_a, velocities
  clipped to +-v_max. Every candidate it can return is the duration of a feasible profile:
  va -> peak -> vb at +-a_max (``time_free``, taken only with max(va, vb) <= peak <= v_max, the
  distance d by construction), or va -> v_max, a cruise, v_max -> vb (``time_cruise``, taken
  only when the peak would exceed v_max, i.e. the cruise distance is positive); and the
  ``isfinite`` fallback to 0 is never taken for finite states (when the "+a then -a" order has
  no consistent peak, a d < (va^2 - vb^2) / 2 with va >= vb, the mirrored order's squared peak
  exceeds vb^2 >= 0, and vice versa). Any profile of duration T with |v| <= v_max, |dv/dt| <=
  a_max from (0, va) to (d, vb) has |d| <= v_max T, |vb - va| <= a_max T, and - its velocity
  lies under the tent min(va + a t, vb + a (T - t)) and above the mirrored one - the tent
  inequality |d - (va + vb) T / 2| <= a_max T^2 / 4 - (vb - va)^2 / (4 a_max). So T_di is at
  least T0 = max(|d| / v_max, |dv| / a_max) and at least the first T >= T0 that meets both
  sides of the tent inequality (each side, a quadratic in T, fails only between its two roots,
  so that T is found by at most two jumps to a larger root). Not the first such T above T_acc:
  LB takes the two minima separately, and a double integrator's feasible durations can have a
  gap (``test_the_travel_bound_is_not_combined_across_terms``).
- T_acc = ``transition_duration(|a_b - a_a|)`` (snap-bounded) or |a_b - a_a| / j_max (ruckig);
  the travel bound uses the same function.

The travel bound is the largest of max(that T, T_acc) over x, y, z (yaw left out). For
LB(node -> target), which the planners compute with both states time-reversed, it is taken
with both velocities negated (``towards``). ``tests/test_neighbours.py`` checks travel <= LB /
(1 - 1e-9) (to rounding) on random pairs 3 m and 30 m apart (cruising at v_max) and on bound
states, in both directions, for both steering methods, and the brief's |dp| / v_max form
(which fails without the 1e-9 factor: cruising at v_max, LB = (1 - 1e-9) d / v_max).

**The query** (``NeighbourFilter.ordered``): nodes in (LB, index) order - the order of
``lower_bound_order`` on a sweep of every node - lazily, with LB <= ``limit``. The travel bound
is evaluated on every usable node and lowered by margins (``certified``: relative 1e-6 and
1e-9 s, over LB's 1e-9 factor and rounding, also of the roots near a double root). With tau
the m-th smallest of them, every node outside the pool {certified <= tau} has LB > tau, so the
pool's nodes with LB <= tau come, in their order, before every other node. LB is evaluated
on the pool and those are yielded; only when the consumer wants more (``_nearest`` takes 4,
RRT*'s ``_near`` stops at k nodes within the radius) is m quadrupled. Dead and goal nodes are
left out by the tree's masks; node states never change (RRT* rewiring keeps them, SARRT only
kills subtrees).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np

from sensiplan.steering.snap_profile import njit

#: Node indices (n,) -> their lower bounds [s] (n,).
LowerBounds = Callable[[np.ndarray], np.ndarray]

#: The travel bound is below LB / (1 - 1e-9) up to rounding: a node whose travel bound is T has
#: LB >= T (1 - RELATIVE_MARGIN) - ABSOLUTE_MARGIN_S.
RELATIVE_MARGIN = 1e-6
ABSOLUTE_MARGIN_S = 1e-9


def lower_bound_order(indices: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Positions that sort the nodes by (lower bound, node index): the one order the sweep and
    the filter share, so ties between equal bounds fall the same way in both."""
    return np.lexsort((indices, bounds))


def certified(travel: np.ndarray) -> np.ndarray:
    """Travel bounds lowered by the margins: never above LB (module doc) [s]."""
    return np.asarray(travel) * (1.0 - RELATIVE_MARGIN) - ABSOLUTE_MARGIN_S


class TravelBound:
    """The travel bound of the module doc for one steering method's x, y, z bounds.

    v_max, a_max, j_max (4,) or (3,): the steering bounds (yaw, if given, is not used);
    s_max: the snap bounds of snap-bounded steering, None for jerk-limited steering.
    """

    def __init__(
        self,
        v_max: np.ndarray,
        a_max: np.ndarray,
        j_max: np.ndarray,
        s_max: np.ndarray | None,
    ) -> None:
        self.v_max = np.asarray(v_max, dtype=float)[:3].copy()
        self.a_max = np.asarray(a_max, dtype=float)[:3].copy()
        self.j_max = np.asarray(j_max, dtype=float)[:3].copy()
        self.s_max = None if s_max is None else np.asarray(s_max, dtype=float)[:3].copy()

    @classmethod
    def for_steering(cls, steering: object) -> TravelBound | None:
        """The bound of a steering method whose lower bound is the one proved in the module doc
        (any ``SteeringMethod`` that keeps the shared ``duration_lower_bound``); None for
        others, which the planners then sweep."""
        from sensiplan.steering import SteeringMethod

        if not isinstance(steering, SteeringMethod):
            return None
        if type(steering).duration_lower_bound is not SteeringMethod.duration_lower_bound:
            return None
        bounds = steering.bounds
        s_max = bounds.s_max if steering.snap_bounded else None
        return cls(bounds.v_max, bounds.a_max, bounds.j_max, s_max)

    def states(self, flats: np.ndarray) -> np.ndarray:
        """(n, 9): position, velocity clipped to +-v_max (as LB clips it), acceleration."""
        flats = np.asarray(flats, dtype=float).reshape(-1, 12)
        out = np.empty((len(flats), 9))
        out[:, 0:3] = flats[:, 0:3]
        out[:, 3:6] = np.clip(flats[:, 4:7], -self.v_max, self.v_max)
        out[:, 6:9] = flats[:, 8:11]
        return out

    def acceleration_time(self, change: np.ndarray) -> np.ndarray:
        """Time to change the acceleration by |change| [s]: ``transition_duration`` (snap-bounded)
        or |change| / j_max, per axis (last axis of size 3)."""
        change = np.abs(change)
        if self.s_max is None:
            return change / self.j_max
        trapezoid = change * self.s_max >= self.j_max**2
        return np.where(
            trapezoid, change / self.j_max + self.j_max / self.s_max,
            2.0 * np.sqrt(change / self.s_max),
        )  # fmt: skip

    def between(self, states: np.ndarray, query: np.ndarray, towards: bool) -> np.ndarray:
        """Travel bounds [s] from the query (9,) to each of states (n, 9) (``states``), or from
        each of them to the query when ``towards``; one compiled pass (numba)."""
        s_max = self.j_max if self.s_max is None else self.s_max
        return _travel_bounds(
            np.ascontiguousarray(states, dtype=float), np.ascontiguousarray(query, dtype=float),
            -1.0 if towards else 1.0, self.v_max, self.a_max, self.j_max, s_max,
            self.s_max is not None,
        )  # fmt: skip

    def pair(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Travel bounds from flat states a to b (n, 12) row by row [s] (for tests)."""
        sa, sb = self.states(a), self.states(b)
        return np.array(
            [self.between(sb[i : i + 1], sa[i], towards=False)[0] for i in range(len(sa))]
        )


class NeighbourFilter:
    """Nodes in lower-bound order with LB evaluated on few of them (module doc).

    bound: the steering's ``TravelBound``. first_pool: the size m of the first pool (then 4x
    each time the consumer wants more nodes than are certified).
    """

    def __init__(self, bound: TravelBound, first_pool: int = 32) -> None:
        self.bound = bound
        self.first_pool = max(1, int(first_pool))
        self._states = np.zeros((64, 9))
        self._count = 0  # nodes taken in so far
        self.stats = {"queries": 0, "expansions": 0, "bound_evaluations": 0}

    def sync(self, flats: np.ndarray, count: int) -> None:
        """Take in nodes ``_count .. count - 1`` (rows of ``flats`` (N, 12))."""
        if count > len(self._states):
            grown = np.zeros((max(count, 2 * len(self._states)), 9))
            grown[: self._count] = self._states[: self._count]
            self._states = grown
        if count > self._count:
            self._states[self._count : count] = self.bound.states(flats[self._count : count])
            self._count = count

    def ordered(
        self,
        query_flat: np.ndarray,
        usable: np.ndarray,
        lower_bounds: LowerBounds,
        towards: bool,
        limit: float = math.inf,
    ) -> Iterator[tuple[int, float]]:
        """(node, lower bound) of the usable nodes with lower bound <= ``limit``, in (bound,
        index) order, lazily: the same sequence as sorting a sweep of every usable node.

        usable (count,) bool: the nodes that may be returned (alive and searchable), for the
        ``count`` nodes last passed to ``sync``. lower_bounds: node indices -> their lower
        bounds of duration(node -> query) if ``towards``, else of duration(query -> node).
        """
        self.stats["queries"] += 1
        indices = np.flatnonzero(usable[: self._count])
        if len(indices) == 0:
            return
        query = self.bound.states(query_flat)[0]
        # every node in one compiled pass (cheaper than gathering the usable rows first)
        floor = certified(self.bound.between(self._states[: self._count], query, towards))[indices]
        evaluated = np.zeros(len(indices), dtype=bool)
        pool = np.zeros(0, dtype=np.int64)  # node indices whose LB is known, in order
        pool_bounds = np.zeros(0)
        yielded = 0
        size = self.first_pool
        while True:
            complete = size >= len(indices)
            # every node outside {floor <= tau} has LB >= floor > tau
            tau = math.inf if complete else float(np.partition(floor, size - 1)[size - 1])
            fresh = ~evaluated & (floor <= tau)
            if fresh.any():
                evaluated |= fresh
                new = indices[fresh]
                self.stats["bound_evaluations"] += len(new)
                pool = np.concatenate([pool, new])
                pool_bounds = np.concatenate([pool_bounds, lower_bounds(new)])
                order = lower_bound_order(pool, pool_bounds)
                pool, pool_bounds = pool[order], pool_bounds[order]
            while yielded < len(pool) and (complete or pool_bounds[yielded] <= tau):
                if not pool_bounds[yielded] <= limit:  # NaN too, sorted last, as the sweep
                    return
                yield int(pool[yielded]), float(pool_bounds[yielded])
                yielded += 1
            if complete or tau >= limit:
                return  # every node not yet evaluated is beyond the limit
            size *= 4
            self.stats["expansions"] += 1


@njit(cache=True)
def _later_root(quadratic, linear, constant):
    """The larger root of quadratic T^2 + linear T + constant (quadratic > 0), stable form."""
    root = math.sqrt(max(linear * linear - 4.0 * quadratic * constant, 0.0))
    if linear <= 0.0:
        return (root - linear) / (2.0 * quadratic)
    denominator = linear + root
    return -2.0 * constant / denominator if denominator > 0.0 else 0.0


@njit(cache=True)
def _travel_bounds(states, query, direction, v_max, a_max, j_max, s_max, snap_bounded):
    """``TravelBound.between`` compiled (module doc): per node and axis the smallest T >=
    max(|d| / v_max, |dv| / a_max) meeting both sides of the tent inequality |d - v_mean T|
    <= a_max T^2 / 4 - dv^2 / (4 a_max), then at least the acceleration change time; the
    largest over axes. (Reciprocals instead of divisions: ulp-sized, within the margins.)"""
    inv_v = 1.0 / v_max
    inv_a = 1.0 / a_max
    inv_j = 1.0 / j_max
    inv_s = 1.0 / s_max
    out = np.empty(states.shape[0])
    for n in range(states.shape[0]):
        best = 0.0
        for i in range(3):
            d = states[n, i] - query[i]
            change = states[n, 3 + i] - query[3 + i]
            mean = 0.5 * direction * (states[n, 3 + i] + query[3 + i])
            quadratic = 0.25 * a_max[i]
            t = max(abs(d) * inv_v[i], abs(change) * inv_a[i])
            # |e| <= R with e = d - v_mean T, R = a T^2 / 4 - dv^2 / (4 a) (>= 0 from here on).
            # e > R and -e > R are quadratics in T negative only between their roots, so the
            # first T meeting both is reached by jumping past the larger roots. (Not from the
            # acceleration time below: LB takes the double integrator's own minimum, and the
            # feasible durations of a double integrator can have a gap.)
            base = -0.25 * change * change * inv_a[i]
            for _ in range(3):
                e = d - mean * t
                r = quadratic * t * t + base
                slack = 1e-10 * (quadratic * t * t + abs(mean) * t + abs(base) + abs(d))
                if e > r + slack:
                    t = max(t, _later_root(quadratic, mean, base - d))
                elif -e > r + slack:
                    t = max(t, _later_root(quadratic, -mean, base + d))
                else:
                    break
            jump = abs(states[n, 6 + i] - query[6 + i])
            if not snap_bounded:
                t = max(t, jump * inv_j[i])
            elif jump * s_max[i] >= j_max[i] * j_max[i]:
                t = max(t, jump * inv_j[i] + j_max[i] * inv_s[i])
            else:
                t = max(t, 2.0 * math.sqrt(jump * inv_s[i]))
            best = max(best, t)
        out[n] = best
    return out
