"""Robust collision checks of a 20-sample edge in the window scene: jax (jitted) vs coal.

Target (issue 3): one 20-sample robust edge check under 0.1 ms. Also times raw box-box queries in
coal and python-fcl (the faster one is the library path of CollisionChecker's "coal" backend).
Run: .venv/bin/python benchmarks/collision.py
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

import sensiplan
from sensiplan.evaluation.robustness import robust_edge_check, robust_samples_ok
from sensiplan.scenes import CollisionChecker, load_scene

TARGET_S = 1e-4
SAMPLES = 20


def _best_of(fn, repeats: int, inner: int) -> float:
    """Best mean time per call [s] over ``repeats`` rounds of ``inner`` calls."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - start) / inner)
    return best


def main() -> None:
    sensiplan.configure_jax()
    scene = load_scene("window")
    rng = np.random.default_rng(0)
    x = np.linspace(-1.5, 1.5, SAMPLES)
    positions = np.stack([x, np.full(SAMPLES, 0.6), np.full(SAMPLES, 1.055)], -1)
    positions += rng.normal(0, 0.01, positions.shape)
    rotations = Rotation.from_euler("xyz", rng.normal(0, 0.05, (SAMPLES, 3))).as_matrix()
    r_pos = np.full((SAMPLES, 3), 0.03)
    u = np.full((SAMPLES, 4), 4627.0)
    r_u = np.full((SAMPLES, 4), 50.0)
    u_min, u_max = np.zeros(4), np.full(4, 2.0e4)
    rows = []

    noop = jax.jit(lambda p: p[0, 0] > 0)
    noop(jnp.asarray(positions)).block_until_ready()
    dispatch = _best_of(lambda: noop(jnp.asarray(positions)).block_until_ready(), 5, 2000)
    rows.append(("jax jit, trivial function (dispatch floor)", dispatch))

    jc = CollisionChecker(scene, "jax")

    def edge_ok(p, r, rp, uu, ru):
        return robust_samples_ok(
            jc.jax_obstacle_free,
            jc.jax_inside_workspace,
            p,
            r,
            rp,
            uu,
            ru,
            jnp.asarray(u_min),
            jnp.asarray(u_max),
            None,
        )

    single = jax.jit(edge_ok)
    args = [jnp.asarray(a) for a in (positions, rotations, r_pos, u, r_u)]
    assert bool(single(*args))
    t = _best_of(lambda: single(*args).block_until_ready(), 5, 2000)
    rows.append(("jax jit, 1 edge per call (incl. dispatch)", t))

    batch = 512
    batched = jax.jit(jax.vmap(edge_ok))
    bargs = [jnp.broadcast_to(a, (batch,) + a.shape) for a in args]
    batched(*bargs).block_until_ready()
    t = _best_of(lambda: batched(*bargs).block_until_ready(), 5, 20) / batch
    rows.append((f"jax jit, {batch} edges per call (vmap)", t))

    cc = CollisionChecker(scene, "coal")
    assert robust_edge_check(cc, positions, rotations, r_pos, u, r_u, u_min, u_max).valid
    t = _best_of(
        lambda: robust_edge_check(cc, positions, rotations, r_pos, u, r_u, u_min, u_max), 3, 50
    )
    rows.append(("coal, 1 edge (python loop over samples)", t))
    fc = CollisionChecker(scene, "fcl")
    assert robust_edge_check(fc, positions, rotations, r_pos, u, r_u, u_min, u_max).valid
    t = _best_of(
        lambda: robust_edge_check(fc, positions, rotations, r_pos, u, r_u, u_min, u_max), 3, 50
    )
    rows.append(("python-fcl, 1 edge (python loop over samples)", t))

    print(f"robust check of a {SAMPLES}-sample edge, window scene ({len(scene.obstacles)} boxes)")
    print(f"{'path':<46} {'time/edge [ms]':>15} {'edges/s':>12} {'ratio to 0.1 ms':>16}")
    for name, seconds in rows:
        print(f"{name:<46} {seconds * 1e3:>15.4f} {1 / seconds:>12.0f} {seconds / TARGET_S:>16.2f}")

    # Raw box-box queries: coal vs python-fcl (same boxes, same poses, 2,000 queries).
    import coal
    import fcl

    n = 2000
    pa = rng.uniform(-1, 1, (n, 3))
    ra = Rotation.random(n, random_state=1).as_matrix()
    box_a_coal, box_b_coal = coal.Box(0.5, 0.5, 0.19), coal.Box(0.2, 1.8, 2.5)
    tf_b = coal.Transform3s(np.eye(3), np.zeros(3))
    req = coal.CollisionRequest()
    tfs = [coal.Transform3s(r, p) for r, p in zip(ra, pa, strict=True)]

    def coal_queries():
        return sum(
            coal.collide(box_a_coal, tf, box_b_coal, tf_b, req, coal.CollisionResult())
            for tf in tfs
        )

    obj_b = fcl.CollisionObject(fcl.Box(0.2, 1.8, 2.5), fcl.Transform())
    objs_a = [
        fcl.CollisionObject(fcl.Box(0.5, 0.5, 0.19), fcl.Transform(r, p))
        for r, p in zip(ra, pa, strict=True)
    ]
    fcl_req = fcl.CollisionRequest()

    def fcl_queries():
        return sum(fcl.collide(o, obj_b, fcl_req, fcl.CollisionResult()) for o in objs_a)

    hits_coal = sum(
        1
        for tf in tfs
        if coal.collide(box_a_coal, tf, box_b_coal, tf_b, req, coal.CollisionResult())
    )
    hits_fcl = sum(1 for o in objs_a if fcl.collide(o, obj_b, fcl_req, fcl.CollisionResult()))
    t_coal, t_fcl = np.inf, np.inf
    for _ in range(5):  # interleaved rounds: the two see the same machine load
        t_coal = min(t_coal, _best_of(coal_queries, 1, 1) / n)
        t_fcl = min(t_fcl, _best_of(fcl_queries, 1, 1) / n)
    print(f"\nbox-box collide, {n} poses (hits coal {hits_coal}, python-fcl {hits_fcl})")
    print(f"{'library':<12} {'time/query [us]':>16}")
    print(f"{'coal':<12} {t_coal * 1e6:>16.2f}")
    print(f"{'python-fcl':<12} {t_fcl * 1e6:>16.2f}")
    print(f"faster: {'coal' if t_coal < t_fcl else 'python-fcl'}")


if __name__ == "__main__":
    main()
