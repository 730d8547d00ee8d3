"""The report's figures beyond the paper, assembled from a task's artefacts: the 3D camera
trajectories over the scene, visible points and i* over time, the commanded twist, the
potential, and the animation of the proposed run's camera view."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from vismem.log import logger
from vismem.path import ImagePath
from vismem.report.figures import animation, mobile, series
from vismem.report.figures.figure import Drawing, Figure
from vismem.report.loading import PROPOSED, TaskData, _stored_config, lookup_int

#: the animation's frame budget
MAX_ANIM_FRAMES = 60


def figures(d: Drawing, base) -> list[Figure]:
    """The figures beyond the paper, in page order; ``base`` (or None) gives the scene."""
    t0 = time.perf_counter()
    scene, camera = _scene_and_camera(base)
    figs = [_traj3d(d, scene), *_floor_robot(d, scene), _visible(d), _twist(d), _potential(d)]
    logger.debug("other figures: %.2f s", time.perf_counter() - t0)
    t0 = time.perf_counter()
    figs.append(_animation(d, scene, camera))
    logger.debug("animation: %.2f s", time.perf_counter() - t0)
    return figs


def _series(d: Drawing) -> dict[str, dict[str, np.ndarray]]:
    return {m: r.steps for m, r in d.td.runs.items()}


def _traj3d(d: Drawing, scene) -> Figure:
    td = d.td
    xyz = {m: r.w_T_c[:, :3, 3] for m, r in td.runs.items() if r.w_T_c is not None}
    if not xyz:
        return Figure(
            "traj3d", "3D camera trajectories", "", [], note="No run stores ground-truth poses."
        )
    texture = extent = None
    if scene is not None:
        texture, extent = scene.texture, scene.texture_bounds_m
    return Figure(
        "traj3d",
        "3D camera trajectories over the scene",
        "Ground-truth camera centres of each run over the plane of photographs (simulator "
        "ground truth, for evaluation only); squares: the cameras of the path images.",
        series.traj3d(
            d.out("traj3d"),
            xyz,
            texture=texture,
            extent=extent,
            path_xyz=None if td.gt is None else td.gt[:, :3, 3],
            stopped=list(d.stopped),
        ),
        note="" if texture is not None else "No simulated base: the scene is not drawn.",
    )


def _unicycle_of(run):
    """The :class:`~vismem.sim.unicycle.UnicycleConfig` a floor robot's run was made with,
    or None for another robot."""
    if run.summary.get("robot") != "unicycle":
        return None
    from vismem.config import Config

    robot = _stored_config(run).get("robot")
    return Config({"robot": robot} if isinstance(robot, dict) else {}).robot.unicycle


def _floor_robot(d: Drawing, scene) -> list[Figure]:
    """A floor robot's trajectory on the floor and its wheel commands (docs/mobile.md)."""
    from vismem.geometry import pose_inv
    from vismem.sim.unicycle import camera_mount

    td = d.td
    mounts = {m: _unicycle_of(r) for m, r in td.runs.items()}
    mounts = {m: u for m, u in mounts.items() if u is not None}
    if not mounts:
        return []
    tracks, commands = {}, {}
    for m, u in mounts.items():
        r = td.runs[m]
        commands[m] = {k: r.steps.get(k) for k in ("t_s", "command", "phase")}
        if r.w_T_c is None:
            continue
        bases = np.asarray(r.w_T_c) @ pose_inv(camera_mount(u))
        tracks[m] = {
            "camera_xy": np.asarray(r.w_T_c)[:, :2, 3],
            "axle_xy": bases[:, :2, 3],
            "heading": np.arctan2(bases[:, 1, 0], bases[:, 0, 0]),
        }
    u = mounts.get(PROPOSED) or next(iter(mounts.values()))
    floor = Figure(
        "floor",
        "The robot on the floor",
        "Ground-truth tracks of each run's camera centre (solid) and wheel-axle centre "
        "(dashed) over the photos on the floor, with the path images' optical centres; arrows: "
        "the heading at the start and the end (simulator ground truth, for evaluation only).",
        mobile.floor_trajectories(
            d.out("floor"),
            photos=[] if scene is None else scene.photo_polygons(),
            runs=tracks,
            path_centres=None if td.gt is None else td.gt[:, :2, 3],
            stopped={m: m in d.stopped for m in tracks},
        ),
        note="" if tracks else "No run stores ground-truth poses.",
    )
    wheels = Figure(
        "wheels",
        "Wheel commands v and ω over time",
        "The forward speed of the axle centre and the turn rate the robot realised, within its "
        "speed limits (dotted); dashed vertical: the switch to the posture law.",
        mobile.wheel_commands(
            d.out("wheels"),
            commands,
            limits=(u.max_speed_mps, np.radians(u.max_turn_rate_deg_s)),
        ),
    )
    return [floor, wheels]


def _visible(d: Drawing) -> Figure:
    N_M = lookup_int(d.td.runs[PROPOSED], ("N_M", "n_m", "min_visible_selected"))
    return Figure(
        "visible",
        "Visible points and i* over time",
        "Top: visible points of the selected matching set M_i* (solid), tracked points "
        "(dotted) and, where recorded, the points the potential attracts (dashed). "
        "Bottom: the index i* of the selected set (−1 once the final 2.5D law runs).",
        series.visible_istar(d.out("visible"), _series(d), N_M=N_M),
    )


def _twist(d: Drawing) -> Figure:
    return Figure(
        "twist",
        "Commanded camera twist over time",
        "Camera velocity (v in m/s, ω in rad/s) in the camera frame, as commanded.",
        series.twist_plot(d.out("twist"), _series(d)),
    )


def _potential(d: Drawing) -> Figure:
    return Figure(
        "potential",
        "Potential over time",
        "The visibility potential V the controller descends, and the error |X_t| of the final "
        "law after the switch.",
        series.potential_plot(d.out("potential"), _series(d)),
    )


# ---------------------------------------------------------------------------- animation
def _animation(d: Drawing, scene, camera) -> Figure:
    frames, tracked, predicted, steps, note = _anim_frames(d.td, scene, camera)
    backend = animation.gif_backend()
    files = animation.animation(
        d.out("anim"),
        frames,
        tracked_uv=tracked,
        predicted_uv=predicted,
        C_free=d.C_free,
        size=d.size,
        titles=_frame_titles(d.td.runs[PROPOSED].steps, steps),
        backend=backend,
    )
    if backend == "png":
        note += (
            " Neither pillow nor imageio is installed: the animation is a folder of "
            "numbered PNG frames."
        )
    return Figure(
        "anim",
        "The camera view during the proposed run",
        f"{len(frames)} frames of the proposed run: tracked points (green), predicted points "
        "(orange ×) and the free area C_free (yellow).",
        files,
        note=note.strip(),
    )


def _frame_titles(record: dict[str, np.ndarray], steps: list[int]) -> list[str]:
    """Each frame's step, time and phase (or i*), from the run's per-step record."""
    t_s, i_star, phase = record.get("t_s"), record.get("i_star"), record.get("phase")
    titles = []
    for s in steps:
        parts = [f"step {s}"]
        if t_s is not None and s < len(t_s):
            parts.append(f"t = {float(t_s[s]):.2f} s")
        if phase is not None and s < len(phase) and int(phase[s]) == 1:
            parts.append("final 2.5D law")
        elif i_star is not None and s < len(i_star):
            parts.append(f"i* = {int(i_star[s])}")
        titles.append(", ".join(parts))
    return titles


def _scene_and_camera(base):
    """(Scene, CameraConfig) of a simulated base, or (None, None)."""
    if base is None or not base.scene_yaml:
        return None, None
    from vismem.config import config_from_yaml
    from vismem.sim.scene import Scene

    cfg = config_from_yaml(base.scene_yaml)
    return Scene.from_config(cfg.scene), cfg.camera


def _anim_frames(td: TaskData, scene, camera) -> tuple[list, list, list, list[int], str]:
    """(frames, tracked, predicted, step indices, note) for the proposed run's animation."""
    run = td.runs[PROPOSED]
    steps = np.asarray(run.anim_steps, np.int64)
    tracked, predicted = list(run.anim_tracked_uv), list(run.anim_predicted_uv)
    T = len(next(iter(run.steps.values()))) if run.steps else 0
    if not len(steps):
        steps = np.unique(np.linspace(0, max(T - 1, 0), min(T, MAX_ANIM_FRAMES)).astype(np.int64))
        tracked = predicted = [np.zeros((0, 2))] * len(steps)
    keep = np.unique(np.linspace(0, len(steps) - 1, min(len(steps), MAX_ANIM_FRAMES)).astype(int))
    steps = steps[keep]
    tracked = [tracked[i] if i < len(tracked) else np.zeros((0, 2)) for i in keep]
    predicted = [predicted[i] if i < len(predicted) else np.zeros((0, 2)) for i in keep]
    note = ""
    if scene is not None and run.w_T_c is not None:
        from vismem.sim.render import Renderer

        camera = _camera_like(camera, td.path)
        renderer = Renderer(scene, camera)
        n = len(run.w_T_c)
        frames = [renderer.render(run.w_T_c[min(int(s), n - 1)]) for s in steps]
        note = "Frames re-rendered from the run's ground-truth camera poses."
    else:
        frames = [None] * len(steps)
        note = "No simulated base or no ground-truth poses: the points are drawn on a blank frame."
    return frames, tracked, predicted, [int(s) for s in steps], note


def _camera_like(camera, path: ImagePath):
    """The base's camera, with the path's intrinsics and size (what the run's camera saw)."""
    w, h = path.images[0].size
    K = path.images[0].K
    try:
        return replace(
            camera,
            width=w,
            height=h,
            fx=float(K[0, 0]),
            fy=float(K[1, 1]),
            cx=float(K[0, 2]),
            cy=float(K[1, 2]),
        )
    except (TypeError, ValueError):
        return camera
