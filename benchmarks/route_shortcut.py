"""A taught route and a shortcut off it (issue 15, docs/mobile.md): the task of
``configs/mobile-route.yaml``, whose image base is a route the robot was driven along.

Run: ``.venv/bin/python benchmarks/route_shortcut.py [--workspace WS] [--figure PNG]``.

Builds the pipeline (capture-base, build-graph, index, plan-path, servo-sim) in ``WS`` if its
artefacts are missing, then prints how the run relates to the taught route: which route
views the image path kept, the largest distance of the robot's axle centre from the route,
and the length of its track against the route's between the same start and goal. With
``--figure`` it draws the floor with the route and the tracks.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "mobile-route.yaml"


def distance_to_polyline(P: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point of P (n, 2) to the polyline ``line`` (m, 2)."""
    best = np.full(len(P), np.inf)
    for a, b in zip(line[:-1], line[1:], strict=True):
        ab = b - a
        s = np.clip(((P - a) @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(P - (a + s[:, None] * ab), axis=1))
    return best


def polyline_length(line: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1)))


def build(ws: Path, cfg) -> None:
    from vismem.stages import build_graph, capture_base, index, plan_path, servo_sim

    if not (ws / "base.h5").exists():
        capture_base.run_simulated(cfg, ws)
    if not (ws / "graph.h5").exists():
        build_graph.run(cfg.replace("graph", dataclasses.replace(cfg.graph, jobs=2)), ws)
    if not (ws / "index.h5").exists():
        index.run(cfg, ws)
    if not (ws / "paths" / f"{cfg.task.name}.h5").exists():
        plan_path.run(cfg, ws)
    if not (ws / "runs" / cfg.task.name / "potential.h5").exists():
        servo_sim.run(cfg, ws)


def measure(ws: Path, cfg) -> dict:
    from vismem.geometry import pose_inv
    from vismem.path_io import read_path
    from vismem.run_io import read_run
    from vismem.sim.unicycle import camera_mount

    path, gt, _ = read_path(ws / "paths" / f"{cfg.task.name}.h5")
    run = read_run(ws / "runs" / cfg.task.name / "potential.h5")
    c_T_b = pose_inv(camera_mount(cfg.robot.unicycle))
    bases = np.array([T @ c_T_b for T in run.w_T_c])
    axle = bases[:, :2, 3]
    route = np.asarray(cfg.base.route_waypoints_m, float)
    dist = distance_to_polyline(axle, route)
    # the route between the points nearest the run's start and end
    start, end = axle[0], axle[-1]
    dense = np.concatenate(
        [np.linspace(a, b, 200, endpoint=False) for a, b in zip(route[:-1], route[1:], strict=True)]
        + [route[-1:]]
    )
    i0 = int(np.argmin(np.linalg.norm(dense - start, axis=1)))
    i1 = int(np.argmin(np.linalg.norm(dense - end, axis=1)))
    return {
        "task": cfg.task.name,
        "converged": bool(run.summary["converged"]),
        "final_error_mm": float(run.summary["final_error_mm"]),
        "final_error_deg": float(run.summary["final_error_deg"]),
        "path_images": [im.name for im in path.images],
        "route_views": len([n for n in path.images if n.name.startswith("route")]),
        "axle_track_m": polyline_length(axle),
        "route_between_m": polyline_length(dense[min(i0, i1) : max(i0, i1) + 1]),
        "max_off_route_m": float(dist.max()),
        "off_route_frac": float(np.mean(dist > 0.01)),
        "axle": axle,
        "heading": np.arctan2(bases[:, 1, 0], bases[:, 0, 0]),
        "route": route,
        "run": run,
        "gt": gt,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--workspace", type=Path, help="workspace (default: a temporary one)")
    ap.add_argument("--figure", type=Path, help="draw the floor with the route to this PNG")
    args = ap.parse_args()
    from vismem.config import load_config

    cfg = load_config(CONFIG)
    with tempfile.TemporaryDirectory(prefix="vismem-route-") as tmp:
        ws = args.workspace or Path(tmp) / "ws"
        build(ws, cfg)
        m = measure(ws, cfg)
        if args.figure:
            from vismem.report.figures.mobile import floor_trajectories
            from vismem.sim.scene import Scene

            W = np.asarray(m["run"].w_T_c)
            floor_trajectories(
                args.figure,
                photos=Scene.from_config(cfg.scene).photo_polygons(),
                runs={
                    "potential": {
                        "camera_xy": W[:, :2, 3],
                        "axle_xy": m["axle"],
                        "heading": m["heading"],
                    }
                },  # fmt: skip
                path_centres=np.asarray(m["gt"])[:, :2, 3],
                route=m["route"],
            )
    print(
        f"task {m['task']}: converged {m['converged']} ({m['final_error_mm']:.2f} mm, "
        f"{m['final_error_deg']:.2f}°); image path {' '.join(m['path_images'])} "
        f"({m['route_views']} of the route's views); axle track {m['axle_track_m']:.3f} m "
        f"against {m['route_between_m']:.3f} m of route between the same points; up to "
        f"{m['max_off_route_m'] * 100:.1f} cm off the route, "
        f"{m['off_route_frac']:.0%} of the steps more than 1 cm off"
    )


if __name__ == "__main__":
    sys.exit(main())
