"""Size of a self-contained interactive 3-D plan page: plotly (``plots/html.py``) against viser.

Builds one plan view of the `window` scene (the straight edge through the window of the README's
library example, its exact tubes and a 30-run Monte Carlo at the seed given), writes it with
``sensiplan.plots.html.write_plan_html`` (plotly, plotly.js embedded) and, when the ``viser``
package can be imported, the same content with viser (the scene's triangle meshes, the tube
boxes, the paths and runs as line segments, markers as point clouds, and one playback frame per
sample recorded with ``StateSerializer.insert_sleep``, then ``as_html()``). Prints the sizes.
viser is not a dependency of sensiplan: install it beside for the measurement.

    python benchmarks/html_size.py [--out DIR] [--runs 30] [--seed 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np


def build_view(runs: int, seed: int):
    import sensiplan

    sensiplan.configure_jax()
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.evaluation import monte_carlo_verdict
    from sensiplan.plots.html import PlanView
    from sensiplan.scenes import load_scene
    from sensiplan.sensitivity import compute_tubes
    from sensiplan.sensitivity.montecarlo import monte_carlo_rollouts, sample_parameters
    from sensiplan.steering import FlatState, KinosplineSteering

    system = make_quadrotor_system()
    scene = load_scene("window")
    steering = KinosplineSteering(scene.bounds)
    traj = steering.steer(FlatState.from_position([-1.0, 0.6, 1.0]),
                          FlatState.from_position([1.0, 0.6, 1.0]))  # fmt: skip
    tubes = compute_tubes(system, traj)
    params = np.asarray(sample_parameters(system, runs, seed, "box"), float)
    states, _ = monte_carlo_rollouts(system, traj, params)
    verdict = monte_carlo_verdict(system, scene, traj, runs=runs, seed=seed).to_dict()
    first = verdict["first_collision_time_s"]
    elapsed = traj.t_s - traj.t_s[0]
    return PlanView(
        scene=scene, t_s=traj.t_s, desired_position=traj.position,
        nominal_states=np.asarray(tubes.q), position_radii=np.asarray(tubes.r_q)[:, 0:3],
        runs_position=np.asarray(states)[:, :, 0:3], runs_success=[t is None for t in first],
        runs_first_collision=[None if t is None else int(np.searchsorted(elapsed, t - 1e-9))
                              for t in first],
        title="window, straight edge through the window",
    )  # fmt: skip


def write_viser(view, path: Path) -> Path:
    import viser

    from sensiplan.plots.html import _robot_box
    from sensiplan.plots.plan import tube_magnification
    from sensiplan.plots.primitives import BOX_TRIANGLES, boxes_mesh, quaternion_rotation
    from sensiplan.plots.primitives import scene_primitives as prims_of

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    prims = prims_of(view.scene)
    scene_api = server.scene
    scene_api.add_line_segments("/workspace", prims.workspace_edges, colors=(190, 190, 190))
    for i, mesh in enumerate(prims.obstacles):
        scene_api.add_mesh_simple(f"/obstacles/{i}", mesh.vertices.astype(np.float32),
                                  mesh.triangles.astype(np.uint32), color=(140, 140, 150),
                                  opacity=0.35)  # fmt: skip
    scene_api.add_point_cloud("/start_goal", np.stack([prims.start, prims.goal]),
                              colors=np.array([[0, 0, 0], [255, 187, 0]], np.uint8),
                              point_size=0.05)  # fmt: skip

    def segments(points: np.ndarray) -> np.ndarray:
        return np.stack([points[:-1], points[1:]], axis=1)

    scene_api.add_line_segments("/desired", segments(view.desired_position), colors=(0, 0, 0))
    nominal = np.asarray(view.nominal_states)
    scene_api.add_line_segments("/nominal", segments(nominal[:, 0:3]), colors=(31, 119, 180))
    lo, hi = view.scene.workspace_min, view.scene.workspace_max
    factor = tube_magnification(view.position_radii, float(np.max(hi - lo)))
    vertices, triangles = boxes_mesh(nominal[:, 0:3], factor * view.position_radii)
    scene_api.add_mesh_simple("/tube", vertices.astype(np.float32), triangles.astype(np.uint32),
                              color=(31, 119, 180), opacity=0.18)  # fmt: skip
    for i, run in enumerate(view.runs_position):
        color = (44, 160, 44) if view.runs_success[i] else (214, 39, 40)
        scene_api.add_line_segments(f"/runs/{i}", segments(run), colors=color)
    serializer = server.get_scene_serializer()
    t_s = np.asarray(view.t_s)
    robot = None
    for k in range(len(t_s)):
        corners = _robot_box(view.scene, nominal[k, 0:3], quaternion_rotation(nominal[k, 6:10]))
        robot = scene_api.add_mesh_simple("/robot", corners.astype(np.float32),
                                          BOX_TRIANGLES.astype(np.uint32), color=(23, 190, 207))
        scene_api.add_point_cloud("/runs_at_t", view.runs_position[:, k], colors=(200, 0, 0),
                                  point_size=0.03)  # fmt: skip
        if k + 1 < len(t_s):
            serializer.insert_sleep(float(t_s[k + 1] - t_s[k]))
    del robot
    html = serializer.as_html()
    path.write_text(html, encoding="utf-8")
    server.stop()
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=None, help="folder for the two pages")
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="sensiplan-html-size-"))
    out.mkdir(parents=True, exist_ok=True)
    from sensiplan.plots.html import write_plan_html

    view = build_view(args.runs, args.seed)
    plotly_path = write_plan_html(out / "plan-plotly.html", view)
    import plotly

    samples = len(view.t_s)
    print(f"plan view of window: {samples} samples, {args.runs} Monte Carlo runs, "
          f"{len(view.scene.obstacles)} obstacles")  # fmt: skip
    print(f"plotly {plotly.__version__}: {plotly_path.stat().st_size / 1e6:.2f} MB ({plotly_path})")
    try:
        import viser
    except ImportError:
        print("viser: not installed (pip install viser beside sensiplan to measure it)")
        return 0
    viser_path = write_viser(view, out / "plan-viser.html")
    print(f"viser {viser.__version__}: {viser_path.stat().st_size / 1e6:.2f} MB ({viser_path})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
