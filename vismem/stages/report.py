"""Stage ``report``: one HTML page with the paper's Fig. 3–8 regenerated from this workspace's
artefacts, the figures beyond the paper, the metrics table and what was run.

``run(workspace, task)`` reads only artefacts (``paths/<task>.h5``,
``runs/<task>/<method>.h5``, ``base.h5`` for the scene's texture and the
animation's frames, and the other artefacts' attributes for provenance) and
writes ``report/index.html`` with the figures beside it under stable names
(:data:`FIGURES`), plus ``metrics.json`` and ``metrics.csv``. It never
recomputes the method's results: the metrics are the runs' own summaries and
the curves their per-step records. The only numbers computed here compare
artefacts: ratios of each baseline to the proposed method, and the mean
distance between the trajectories with and without the rotated images.

Experiment B's task (Fig. 8) is, unless ``rotated_task`` is given: the task
``<task>-rotated`` if it exists, else the only task in ``paths/`` whose
``rotations`` attribute is non-empty and whose path has the same image names as
``<task>``, else (if several) the first of them by name. If ``<task>`` is itself
the rotated one, its unrotated partner is found by the same rules reversed.

The report is built in a temporary folder beside its destination and renamed
into place, so an interrupted build leaves the previous report (or none).
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import html
import json
import math
import os
import platform
import shlex
import shutil
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np
import yaml

from vismem import __version__
from vismem.artefacts import open_artefact, read_attrs
from vismem.errors import ArtefactError, BadInput
from vismem.log import logger
from vismem.path import ImagePath
from vismem.path_io import read_path
from vismem.run_io import SUMMARY_KEYS, RunRecord, read_run
from vismem.workspace import Workspace

#: methods in display order; the first is the proposed one the others are compared to
METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
PROPOSED = "potential"
#: stable file names of the figures (PNG; an SVG beside the line plots)
FIGURES = {
    "fig3": "fig3_potential.png",
    "fig4": "fig4_path.png",
    "fig5": "fig5_points_psi0.png",
    "fig6": "fig6_pp_trajectory.png",
    "fig7": "fig7_methods.png",
    "fig8": "fig8_rotated.png",
    "traj3d": "traj3d.png",
    "visible": "visible_istar.png",
    "twist": "twist.png",
    "potential": "potential.png",
    "anim": "anim_potential.gif",
}
#: paper-faithful defaults of the potential, used when the run does not store them
DEFAULT_K = 0.05
DEFAULT_T = 0.5
DEFAULT_MARGIN_PX = 40.0
#: the animation's frame budget
MAX_ANIM_FRAMES = 60
#: the summary columns of the metrics table, with their headings
METRIC_COLUMNS = {
    "converged": "converged",
    "reason": "reason",
    "steps": "steps",
    "final_error_mm": "final error (mm)",
    "final_error_deg": "final error (°)",
    "path_length_m": "3D path (m)",
    "pp_path_length_px": "principal point path in ψ0 (px)",
    "rotation_deg": "rotation traversed (°)",
    "max_tilt_deg": "max tilt (°)",
    "min_visible": "min visible of M_i*",
    "blind_steps": "blind steps (no direct t_H_i)",
    "median_step_ms": "median step (ms)",
}
#: columns where "baseline / proposed" is meaningful
RATIO_COLUMNS = ("steps", "path_length_m", "pp_path_length_px", "rotation_deg", "median_step_ms")
MARKER = ".vismem-report"


# ============================================================================ reading
@dataclass
class TaskData:
    """One task's path and runs, as read from the workspace."""

    name: str
    file: Path
    path: ImagePath
    gt: np.ndarray | None
    attrs: dict
    fig5: dict[str, np.ndarray]
    runs: dict[str, RunRecord] = field(default_factory=dict)
    run_files: dict[str, Path] = field(default_factory=dict)

    @property
    def rotations(self) -> dict:
        return dict(self.attrs.get("rotations") or {})


def list_tasks(ws: Workspace) -> list[str]:
    """Names of the tasks with a path in ``paths/``."""
    folder = ws.root / "paths"
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.h5") if not p.name.startswith("."))


def _path_attrs(file: Path) -> dict:
    """Root attributes of a path artefact (JSON values decoded), without reading the images."""
    with open_artefact(file, "vismem.path") as f:
        out = read_attrs(f)
        out["_names"] = (
            [v.decode() if isinstance(v, bytes) else str(v) for v in f["names"][()]]
            if "names" in f
            else []
        )
        return out


def _ws_arg(ws: Workspace) -> str:
    return shlex.quote(str(ws.root))


def resolve_task(ws: Workspace, task: str | None) -> str:
    """The task to report: ``task``, or the workspace's only unrotated task (first by name)."""
    tasks = list_tasks(ws)
    if task is not None:
        if not ws.path(task).exists():
            known = f" Tasks in this workspace: {', '.join(tasks)}." if tasks else ""
            raise ArtefactError(
                f"{ws.path(task)} does not exist: there is no path for task {task!r}.{known} "
                f"Make it with `vismem plan-path -w {_ws_arg(ws)} --config CONFIG --task {task}`."
            )
        return task
    if not tasks:
        raise ArtefactError(
            f"{ws.root / 'paths'} holds no path (paths/<task>.h5). Make one with "
            f"`vismem plan-path -w {_ws_arg(ws)} --config CONFIG`, then "
            f"`vismem servo-sim -w {_ws_arg(ws)} --config CONFIG`."
        )
    plain = [t for t in tasks if not _path_attrs(ws.path(t)).get("rotations")]
    with_runs = [t for t in (plain or tasks) if (ws.root / "runs" / t).is_dir()]
    chosen = (with_runs or plain or tasks)[0]
    if len(tasks) > 1:
        logger.info(
            "reporting task %s (others: %s; pick one with --task)",
            chosen,
            ", ".join(t for t in tasks if t != chosen),
        )
    return chosen


def find_partner(
    ws: Workspace, task: str, rotated_task: str | None = None
) -> tuple[str, str] | None:
    """(unrotated, rotated) task names for Fig. 8, by the rule in the module docstring."""
    attrs = {t: _path_attrs(ws.path(t)) for t in list_tasks(ws)}
    if rotated_task is not None:
        if rotated_task not in attrs:
            raise ArtefactError(
                f"{ws.path(rotated_task)} does not exist (--rotated-task {rotated_task}). Make it "
                f"with `vismem plan-path -w {_ws_arg(ws)} --config CONFIG --task {rotated_task} "
                "--rotate-image 1:180 --rotate-image 5:180`."
            )
        return task, rotated_task
    me = attrs.get(task, {})
    if me.get("rotations"):  # the reported task is experiment B's: find the plain one
        base_name = task.removesuffix("-rotated")
        if base_name != task and base_name in attrs and not attrs[base_name].get("rotations"):
            return base_name, task
        same = [
            t for t, a in attrs.items() if not a.get("rotations") and a["_names"] == me["_names"]
        ]
        return (same[0], task) if same else None
    if f"{task}-rotated" in attrs:
        return task, f"{task}-rotated"
    same = [
        t
        for t, a in attrs.items()
        if t != task and a.get("rotations") and a["_names"] == me.get("_names")
    ]
    return (task, same[0]) if same else None


def _read_fig5(file: Path, path: ImagePath) -> dict[str, np.ndarray]:
    with open_artefact(file, "vismem.path") as f:
        if "fig5" in f:
            return {k: f["fig5"][k][()] for k in f["fig5"]}
    from vismem.path_io import fig5_data

    return fig5_data(path)


def load_task(ws: Workspace, task: str, *, require_proposed: bool = True) -> TaskData:
    """Read ``paths/<task>.h5`` and every ``runs/<task>/<method>.h5`` that exists."""
    file = ws.path(task)
    path, gt, attrs = read_path(file)
    data = TaskData(task, file, path, gt, attrs, _read_fig5(file, path))
    for m in METHODS:
        rf = ws.run(task, m)
        if rf.exists():
            data.runs[m] = read_run(rf)
            data.run_files[m] = rf
    folder = ws.root / "runs" / task
    if folder.is_dir():  # methods beyond the three known ones are shown too
        for rf in sorted(folder.glob("*.h5")):
            if rf.stem not in data.runs and not rf.name.startswith("."):
                data.runs[rf.stem] = read_run(rf)
                data.run_files[rf.stem] = rf
    if require_proposed and PROPOSED not in data.runs:
        raise ArtefactError(
            f"{ws.run(task, PROPOSED)} does not exist: the report needs the proposed method's "
            f"run. Make it with `vismem servo-sim -w {_ws_arg(ws)} --config CONFIG --task {task} "
            f"--method {PROPOSED}` (or --method all for the baselines too)."
        )
    return data


# ============================================================================ numbers
def _num(v) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, int | float | np.integer | np.floating):
        return float(v)
    return None


def fmt(value) -> str:
    """How a metric is shown: yes/no, integers as such, floats to 4 significant digits."""
    if value is None:
        return "—"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        if not math.isfinite(v):
            return "—"
        return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.4g}"
    return str(value)


def ratios(runs: dict[str, RunRecord]) -> dict[str, dict[str, float | None]]:
    """baseline → column → baseline value / proposed value (None when undefined)."""
    if PROPOSED not in runs:
        return {}
    ref = runs[PROPOSED].summary
    out = {}
    for m, r in runs.items():
        if m == PROPOSED:
            continue
        row = {}
        for c in RATIO_COLUMNS:
            a, b = _num(r.summary.get(c)), _num(ref.get(c))
            row[c] = a / b if a is not None and b not in (None, 0.0) else None
        out[m] = row
    return out


def _point_to_polyline(points: np.ndarray, line: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance of each of ``points`` (n, d) to the polyline through ``line`` (m, d)."""
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    a, b = line[:-1], line[1:]
    ab = b - a
    ab2 = np.maximum((ab * ab).sum(axis=1), 1e-300)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk, None, :]
        tau = np.clip(((p - a) * ab).sum(axis=2) / ab2, 0.0, 1.0)
        d = np.linalg.norm(p - (a + tau[..., None] * ab), axis=2)
        out[s : s + chunk] = d.min(axis=1)
    return out


def trajectory_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance between two trajectories: the symmetric mean of point-to-polyline
    distances (each sample of one to the other's polyline)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a, b = a[np.isfinite(a).all(axis=1)], b[np.isfinite(b).all(axis=1)]
    if not len(a) or not len(b):
        return float("nan")
    return 0.5 * float(_point_to_polyline(a, b).mean() + _point_to_polyline(b, a).mean())


def servo_params(run: RunRecord, size: tuple[int, int]) -> tuple[float, float, tuple, str]:
    """(k, t, C_free = (u_m, u_M, v_m, v_M), where they came from) for Fig. 3 and the animation.

    Looked up in the run's attributes (``C_free``, ``potential_k``, ``potential_t``), then in
    the ``servo`` section of its stored config (``k``, ``t``, ``C_free`` or a margin key
    such as ``C_free_margin_px``), else the defaults k = 0.05, t = 0.5, margin 40 px.
    """
    w, h = size
    cfg = {}
    with contextlib.suppress(yaml.YAMLError, AttributeError):
        cfg = yaml.safe_load(run.extra.get("config_yaml") or "") or {}
    sections = [cfg.get(s) for s in ("servo", "potential", "control") if isinstance(cfg, dict)]
    sections = [s for s in sections if isinstance(s, dict)]

    def lookup(keys, attr_keys=()):
        for key in attr_keys:
            if key in run.extra and run.extra[key] is not None:
                return run.extra[key], "the run's attributes"
        for sec in sections:
            for key in keys:
                if key in sec and sec[key] is not None:
                    return sec[key], "the run's config"
        return None, None

    k, src_k = lookup(("k", "potential_k", "k_potential"), ("potential_k",))
    t, src_t = lookup(("t", "potential_t", "t_potential"), ("potential_t",))
    C, src_c = lookup(("C_free", "C_free_px", "c_free_px", "free_area_px"), ("C_free", "C_free_px"))
    if C is None:
        margin, src_c = lookup(
            ("C_free_margin_px", "c_free_margin_px", "margin_px", "free_margin_px", "C_free_margin")
        )
        if margin is not None:
            m = (
                np.broadcast_to(np.asarray(margin, float).ravel(), (4,))
                if np.size(margin) in (1, 4)
                else np.repeat(np.asarray(margin, float).ravel()[:2], 2)
            )
            C = (m[0], w - 1 - m[1], m[2], h - 1 - m[3])
    used = [s for s in (src_k, src_t, src_c) if s]
    source = ", ".join(sorted(set(used))) if used else ""
    defaults = []
    if k is None:
        k, _ = DEFAULT_K, defaults.append(f"k = {DEFAULT_K}")
    if t is None:
        t, _ = DEFAULT_T, defaults.append(f"t = {DEFAULT_T}")
    if C is None:
        m = DEFAULT_MARGIN_PX
        C = (m, w - 1 - m, m, h - 1 - m)
        defaults.append(f"C_free margin {m:g} px")
    if defaults:
        source = (f"from {source}; " if source else "") + "defaults: " + ", ".join(defaults)
    else:
        source = f"from {source}"
    return float(k), float(t), tuple(float(c) for c in C), source


# ============================================================================ provenance
def _attrs_of(file: Path, schema: str) -> dict:
    try:
        with open_artefact(file, schema) as f:
            return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
    except ArtefactError as e:
        return {"_error": str(e)}


def _stored_command(attrs: dict) -> str | None:
    for key in ("command", "cli", "argv"):
        v = attrs.get(key)
        if v is None or (isinstance(v, str) and not v):  # library callers store ""
            continue
        if isinstance(v, str) and v.startswith("["):
            with contextlib.suppress(json.JSONDecodeError):
                v = json.loads(v)
        if isinstance(v, list | tuple | np.ndarray):
            return shlex.join(str(x) for x in v)
        return str(v)
    return None


def provenance(ws: Workspace, tasks: list[TaskData]) -> list[dict]:
    """One row per artefact: file, schema, created, vismem version, config sha256, command."""
    W = _ws_arg(ws)
    entries: list[tuple[Path, str, str]] = []
    for file, schema, stage in (
        (ws.base, "vismem.base", "capture-base"),
        (ws.features, "vismem.features", "build-graph"),
        (ws.graph, "vismem.graph", "build-graph"),
        (ws.index, "vismem.index", "index"),
    ):
        if file.exists():
            entries.append((file, schema, stage))
    for td in tasks:
        entries.append((td.file, "vismem.path", f"plan-path:{td.name}"))
        for m, rf in td.run_files.items():
            entries.append((rf, "vismem.run", f"servo-sim:{td.name}:{m}"))
    rows = []
    seen_graph_cmd = False
    for file, schema, stage in entries:
        attrs = _attrs_of(file, schema)
        cmd = _stored_command(attrs)
        reconstructed = cmd is None
        if cmd is None:
            kind, *rest = stage.split(":")
            if kind == "capture-base":
                src = "--config CONFIG"
                with contextlib.suppress(yaml.YAMLError, AttributeError, TypeError):
                    rec = yaml.safe_load(attrs.get("config_yaml") or "") or {}
                    if isinstance(rec, dict) and rec.get("images_dir"):
                        src = f"--images {shlex.quote(str(rec['images_dir']))}"
                cmd = f"vismem capture-base -w {W} {src}"
            elif kind == "build-graph":
                cmd = (
                    "(same command)"
                    if seen_graph_cmd
                    else f"vismem build-graph -w {W} --config CONFIG"
                )
                seen_graph_cmd = True
            elif kind == "index":
                cmd = f"vismem index -w {W} --config CONFIG"
            elif kind == "plan-path":
                cmd = f"vismem plan-path -w {W} --config CONFIG --task {shlex.quote(rest[0])}"
                rot = next((t.rotations for t in tasks if t.name == rest[0]), {})
                for i, a in sorted(rot.items(), key=lambda kv: int(kv[0])):
                    cmd += f" --rotate-image {i}:{float(a):g}"
            else:
                task_name, method = rest
                robot = next(
                    (
                        t.runs[method].summary.get("robot")
                        for t in tasks
                        if t.name == task_name and method in t.runs
                    ),
                    None,
                )
                cmd = (
                    f"vismem servo-sim -w {W} --config CONFIG --task {shlex.quote(task_name)} "
                    f"--method {method}" + (f" --robot {robot}" if robot else "")
                )
        rows.append(
            {
                "file": str(file.relative_to(ws.root))
                if file.is_relative_to(ws.root)
                else str(file),
                "schema": schema,
                "created": str(attrs.get("created", "")),
                "vismem_version": str(attrs.get("vismem_version", "")),
                "config_sha256": str(attrs.get("config_sha256", "")),
                "command": cmd,
                "reconstructed": reconstructed,
                "error": attrs.get("_error", ""),
            }
        )
    return rows


def _version(*dists: str) -> str:
    for d in dists:
        with contextlib.suppress(metadata.PackageNotFoundError):
            return metadata.version(d)
    return "not installed"


def environment() -> dict:
    """Versions and machine of the environment building the report."""
    return {
        "vismem": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": _version("opencv-python-headless", "opencv-python", "opencv-contrib-python"),
        "pinocchio": _version("pin", "pinocchio", "cmeel-pinocchio"),
        "pybullet": _version("pybullet"),
        "matplotlib": _version("matplotlib"),
        "h5py": h5py.__version__,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or "unknown",
        "cpu_count": os.cpu_count(),
    }


# ============================================================================ figures
@dataclass
class Figure:
    key: str
    title: str
    caption: str
    files: list[Path]
    note: str = ""


def _size(path: ImagePath) -> tuple[int, int]:
    return path.images[0].size


def _path_centres(path: ImagePath) -> np.ndarray:
    """Each path image's principal point predicted into ψ0 through the path's homographies."""
    out = []
    for k, im in enumerate(path.images):
        G = path.i_G_k(0, k)
        q = G @ np.array([im.K[0, 2], im.K[1, 2], 1.0])
        out.append(q[:2] / q[2] if abs(q[2]) > 1e-12 else [np.nan, np.nan])
    return np.asarray(out, float)


def _series(run: RunRecord) -> dict[str, np.ndarray]:
    return run.steps


def _stopped(td: TaskData) -> dict[str, str]:
    return {
        m: str(r.summary.get("reason", ""))
        for m, r in td.runs.items()
        if not r.summary.get("converged", False)
    }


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
    from dataclasses import replace

    w, h = _size(path)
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


def build_figures(folder: Path, td: TaskData, partner: TaskData | None, base) -> list[Figure]:
    """Draw every figure into ``folder``; return them in page order."""
    from vismem import figures

    figs: list[Figure] = []
    path = td.path
    size = _size(path)
    names = [im.name for im in path.images]
    borders = np.asarray(td.fig5["borders_uv_in_psi0"], float)
    centres = _path_centres(path)
    proposed = td.runs[PROPOSED]
    stopped = _stopped(td)
    k, t, C_free, src = servo_params(proposed, size)

    t0 = time.perf_counter()
    figs.append(
        Figure(
            "fig3",
            "Fig. 3 — the visibility potential for a single point",
            f"V = Σ g(u−u_M) + g(v−v_M) + g(u_m−u) + g(v_m−v), g(x) = x (atan(kπx)/π + t), for one "
            f"point over the image plane; k = {k:g}, t = {t:g}, C_free = [{C_free[0]:g}, "
            f"{C_free[1]:g}] × [{C_free[2]:g}, {C_free[3]:g}] px ({src}). V is flat inside C_free "
            "and grows about linearly outside it.",
            figures.fig3_potential(folder / FIGURES["fig3"], k=k, t=t, C_free=C_free, size=size),
        )
    )
    notes = {int(i): f"rotated {float(a):g}°" for i, a in td.rotations.items()}
    figs.append(
        Figure(
            "fig4",
            "Fig. 4 — the image path",
            f"The {len(names)} images ψ0 … ψ{path.N} of the path extracted by plan-path, labelled "
            "a, b, c, … (ψ0 = initial view, last = desired view).",
            figures.fig4_path(
                folder / FIGURES["fig4"], [im.image for im in path.images], names, notes=notes
            ),
        )
    )
    figs.append(
        Figure(
            "fig5",
            "Fig. 5 — points and image borders projected onto ψ0",
            f"All {len(td.fig5['points_uv_in_psi0'])} points of all path images and every image "
            "border, predicted into the first image plane by the path's composed homographies "
            "(0_H_k, paper eq. 2); ψ0's own frame in black. Most points are not visible in ψ0.",
            figures.fig5_points(
                folder / FIGURES["fig5"],
                td.fig5["points_uv_in_psi0"],
                td.fig5["points_image"],
                borders,
                names=names,
            ),
        )
    )
    pp = proposed.steps.get("pp_in_psi0")
    if pp is not None:
        figs.append(
            Figure(
                "fig6",
                "Fig. 6 — principal point trajectory of the proposed method",
                "The principal point of the current image ψt projected onto ψ0 through the "
                "homographies the controller estimated (from images alone), over the path images' "
                "borders; squares: the path images' principal points. "
                f"Length {fmt(proposed.summary.get('pp_path_length_px'))} px.",
                figures.pp_trajectories(
                    folder / FIGURES["fig6"],
                    {PROPOSED: pp},
                    borders,
                    title="Principal point trajectory projected onto ψ0",
                    path_centres_uv=centres,
                    stopped=stopped,
                ),
            )
        )
    else:
        figs.append(
            Figure(
                "fig6",
                "Fig. 6 — principal point trajectory",
                "",
                [],
                note="The proposed run has no pp_in_psi0 record.",
            )
        )
    trajs = {m: r.steps["pp_in_psi0"] for m, r in td.runs.items() if "pp_in_psi0" in r.steps}
    missing = [m for m in METHODS if m not in td.runs]
    figs.append(
        Figure(
            "fig7",
            "Fig. 7 — the three methods compared",
            "Principal point trajectories in ψ0 of the methods that were run; ✗ marks where a "
            "failed run stopped." + (f" Not run: {', '.join(missing)}." if missing else ""),
            figures.pp_trajectories(
                folder / FIGURES["fig7"],
                trajs,
                borders,
                title="2D trajectories for the path of Fig. 4",
                path_centres_uv=centres,
                stopped=stopped,
            ),
        )
    )
    if partner is not None:
        figs.append(_fig8(folder, td, partner, borders))
    logger.debug("paper figures: %.2f s", time.perf_counter() - t0)

    t0 = time.perf_counter()
    scene, camera = _scene_and_camera(base)
    xyz = {m: r.w_T_c[:, :3, 3] for m, r in td.runs.items() if r.w_T_c is not None}
    if xyz:
        texture = extent = None
        if scene is not None:
            texture, extent = scene.texture, scene.texture_bounds_m
        figs.append(
            Figure(
                "traj3d",
                "3D camera trajectories over the scene",
                "Ground-truth camera centres of each run over the plane of photographs (simulator "
                "ground truth, for evaluation only); squares: the cameras of the path images.",
                figures.traj3d(
                    folder / FIGURES["traj3d"],
                    xyz,
                    texture=texture,
                    extent=extent,
                    path_xyz=None if td.gt is None else td.gt[:, :3, 3],
                    stopped=list(stopped),
                ),
                note="" if texture is not None else "No simulated base: the scene is not drawn.",
            )
        )
    else:
        figs.append(
            Figure(
                "traj3d", "3D camera trajectories", "", [], note="No run stores ground-truth poses."
            )
        )
    N_M = _lookup_int(proposed, ("N_M", "n_m", "min_visible_selected"))
    figs.append(
        Figure(
            "visible",
            "Visible points and i* over time",
            "Top: visible points of the selected matching set M_i* (solid), tracked points "
            "(dotted) and, where recorded, the points the potential attracts (dashed). "
            "Bottom: the index i* of the selected set (−1 once the final 2.5D law runs).",
            figures.visible_istar(
                folder / FIGURES["visible"], {m: _series(r) for m, r in td.runs.items()}, N_M=N_M
            ),
        )
    )
    figs.append(
        Figure(
            "twist",
            "Commanded camera twist over time",
            "Camera velocity (v in m/s, ω in rad/s) in the camera frame, as commanded.",
            figures.twist_plot(
                folder / FIGURES["twist"], {m: _series(r) for m, r in td.runs.items()}
            ),
        )
    )
    figs.append(
        Figure(
            "potential",
            "Potential over time",
            "The visibility potential V the controller descends, and the error |X_t| of the final "
            "law after the switch.",
            figures.potential_plot(
                folder / FIGURES["potential"], {m: _series(r) for m, r in td.runs.items()}
            ),
        )
    )
    logger.debug("other figures: %.2f s", time.perf_counter() - t0)

    t0 = time.perf_counter()
    frames, tracked, predicted, steps, note = _anim_frames(td, scene, camera)
    t_s = proposed.steps.get("t_s")
    i_star = proposed.steps.get("i_star")
    phase = proposed.steps.get("phase")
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
    backend = figures.gif_backend()
    files = figures.animation(
        folder / FIGURES["anim"],
        frames,
        tracked_uv=tracked,
        predicted_uv=predicted,
        C_free=C_free,
        size=size,
        titles=titles,
        backend=backend,
    )
    if backend == "png":
        note += (
            " Neither pillow nor imageio is installed: the animation is a folder of "
            "numbered PNG frames."
        )
    figs.append(
        Figure(
            "anim",
            "The camera view during the proposed run",
            f"{len(frames)} frames of the proposed run: tracked points (green), predicted points "
            "(orange ×) and the free area C_free (yellow).",
            files,
            note=note.strip(),
        )
    )
    logger.debug("animation: %.2f s", time.perf_counter() - t0)
    return figs


def _lookup_int(run: RunRecord, keys) -> int | None:
    cfg = {}
    with contextlib.suppress(yaml.YAMLError, AttributeError):
        cfg = yaml.safe_load(run.extra.get("config_yaml") or "") or {}
    for sec in (run.extra, *(cfg.get(s) for s in ("servo", "potential") if isinstance(cfg, dict))):
        if isinstance(sec, dict):
            for key in keys:
                v = sec.get(key)
                if isinstance(v, int | np.integer) and not isinstance(v, bool):
                    return int(v)
    return None


def rotation_over_time(run: RunRecord) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(time, rotation traversed so far in degrees) of a run: the cumulated angle between
    consecutive ground-truth orientations, else the integral of the commanded |ω|."""
    t = run.steps.get("t_s")
    if run.w_T_c is not None and len(run.w_T_c) > 1:
        R = run.w_T_c[:, :3, :3]
        c = (np.einsum("tji,tji->t", R[:-1], R[1:]) - 1.0) / 2.0
        ang = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
        cum = np.concatenate([[0.0], np.cumsum(ang)])
    elif "twist" in run.steps and t is not None and len(t) > 1:
        w = np.linalg.norm(np.asarray(run.steps["twist"], float)[:, 3:], axis=1)
        cum = np.degrees(np.concatenate([[0.0], np.cumsum(w[:-1] * np.diff(t))]))
    else:
        return None, None
    if t is None or len(t) != len(cum):
        t = np.arange(len(cum), dtype=float)
    return np.asarray(t, float), cum


def comparison_b(td: TaskData, partner: TaskData) -> dict[str, dict]:
    """Per method run in both tasks: the numbers of experiment B."""
    plain, rot = (td, partner) if not td.rotations else (partner, td)
    out = {}
    for m in plain.runs:
        if m not in rot.runs:
            continue
        a, b = plain.runs[m], rot.runs[m]
        row = {
            "converged": (a.summary.get("converged"), b.summary.get("converged")),
            "rotation_deg": (a.summary.get("rotation_deg"), b.summary.get("rotation_deg")),
            "path_length_m": (a.summary.get("path_length_m"), b.summary.get("path_length_m")),
            "pp_path_length_px": (
                a.summary.get("pp_path_length_px"),
                b.summary.get("pp_path_length_px"),
            ),
            "mean_distance_mm": None,
            "mean_distance_pct": None,
        }
        if a.w_T_c is not None and b.w_T_c is not None:
            d = trajectory_distance(a.w_T_c[:, :3, 3], b.w_T_c[:, :3, 3])
            row["mean_distance_mm"] = 1000.0 * d
            L = _num(a.summary.get("path_length_m"))
            row["mean_distance_pct"] = 100.0 * d / L if L else None
        out[m] = row
    return out


def _fig8(folder: Path, td: TaskData, partner: TaskData, borders: np.ndarray) -> Figure:
    from vismem import figures

    plain, rot = (td, partner) if not td.rotations else (partner, td)
    comp = comparison_b(td, partner)
    data, captions = {}, {}
    for m in comp:
        a, b = plain.runs[m], rot.runs[m]
        data[m] = {}
        for suffix, r in (("", a), ("_rotated", b)):
            data[m]["pp" + suffix] = r.steps.get("pp_in_psi0")
            data[m]["xyz" + suffix] = None if r.w_T_c is None else r.w_T_c[:, :3, 3]
            data[m]["rot_t" + suffix], data[m]["rot_deg" + suffix] = rotation_over_time(r)
        c = comp[m]
        caption = f"rotation {fmt(c['rotation_deg'][0])}° → {fmt(c['rotation_deg'][1])}°"
        if c["mean_distance_mm"] is not None:
            caption += (
                f", mean distance {fmt(c['mean_distance_mm'])} mm "
                f"({fmt(c['mean_distance_pct'])} % of the path)"
            )
        failed = [w for w, r in (("plain", a), ("rotated", b)) if not r.summary.get("converged")]
        if failed:
            caption += f"\n{' and '.join(failed)} run failed"
        captions[m] = caption
    rot_txt = ", ".join(
        f"{figures.image_label(int(i))} by {float(a):g}°"
        for i, a in sorted(rot.rotations.items(), key=lambda kv: int(kv[0]))
    )
    files = (
        figures.fig8_rotated(
            folder / FIGURES["fig8"],
            data,
            borders,
            captions=captions,
            labels=(f"{plain.name}", f"{rot.name} ({rot_txt})"),
        )
        if data
        else []
    )
    return Figure(
        "fig8",
        "Fig. 8 — trajectories with and without the rotated images",
        f"Task {plain.name} (solid) against task {rot.name} (dashed), whose path images "
        f"{rot_txt or '(none)'} are rotated about their optical axis. Mean distance: symmetric "
        "mean of the distances from each camera position of one run to the other run's "
        "trajectory (ground truth).",
        files,
        note="" if data else "No method was run on both tasks.",
    )


# ============================================================================ HTML
CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0;
 color:#222;background:#fafafa;line-height:1.45}
main{max-width:1100px;margin:0 auto;padding:1em 2em 3em}
h1{font-size:1.6em;margin-bottom:.2em} h2{margin-top:2em;border-bottom:1px solid #ccc}
nav{font-size:.9em;background:#fff;border:1px solid #ddd;padding:.5em 1em}
nav a{margin-right:1em}
table{border-collapse:collapse;margin:.8em 0;font-size:.88em;background:#fff}
th,td{border:1px solid #ccc;padding:.25em .55em;text-align:right;vertical-align:top}
th{background:#eee} td.text,th.text{text-align:left}
tr.failed td{background:#fdecea} tr.proposed td{background:#eef6ee}
figure{margin:1.2em 0;background:#fff;border:1px solid #ddd;padding:.6em}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{font-size:.9em;color:#444;margin-top:.4em}
.note{color:#8a4b00;font-size:.9em} .small{font-size:.85em;color:#555}
code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.85em}
pre{background:#f3f3f3;padding:.5em;overflow-x:auto}
td.hash{word-break:break-all;max-width:16em;font-size:.8em}
.bad{color:#b00020;font-weight:600} .good{color:#1b6e20;font-weight:600}
"""


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _rel(folder: Path, p: Path) -> str:
    return p.relative_to(folder).as_posix()


def _metrics_table(td: TaskData, table_id: str) -> str:
    rows = [
        "<table class='metrics' id='"
        + _e(table_id)
        + "'><thead><tr><th class='text'>method</th>"
        + "".join(f"<th>{_e(h)}</th>" for h in METRIC_COLUMNS.values())
        + "</tr></thead><tbody>"
    ]
    for m, r in td.runs.items():
        cls = "proposed" if m == PROPOSED else ("failed" if not r.summary.get("converged") else "")
        cells = [f"<td class='text'>{_e(m)}</td>"]
        for key in METRIC_COLUMNS:
            v = r.summary.get(key)
            text = "text" if key == "reason" else ""
            data = "" if _num(v) is None else f" data-value='{_e(repr(float(v)))}'"
            if isinstance(v, bool | np.bool_):
                data = f" data-value='{'true' if v else 'false'}'"
            cells.append(f"<td class='{text}' data-key='{_e(key)}'{data}>{_e(fmt(v))}</td>")
        rows.append(f"<tr class='{cls}' data-method='{_e(m)}'>" + "".join(cells) + "</tr>")
    rows.append("</tbody></table>")
    rat = ratios(td.runs)
    if rat:
        rows.append(
            f"<p>Each baseline divided by the proposed method ({_e(PROPOSED)}); above 1 means "
            "the baseline needed more.</p><table class='ratios' id='"
            + _e(table_id + "-ratios")
            + "'><thead><tr><th class='text'>baseline / proposed</th>"
            + "".join(f"<th>{_e(METRIC_COLUMNS[c])}</th>" for c in RATIO_COLUMNS)
            + "</tr></thead><tbody>"
        )
        for m, row in rat.items():
            failed = not td.runs[m].summary.get("converged")
            cells = [
                f"<td class='text'>{_e(m)}"
                + (" (failed: stopped early)" if failed else "")
                + "</td>"
            ]
            for c in RATIO_COLUMNS:
                v = row[c]
                data = "" if v is None else f" data-value='{_e(repr(v))}'"
                cells.append(f"<td data-key='{_e(c)}'{data}>{_e(fmt(v))}</td>")
            rows.append(
                f"<tr class='{'failed' if failed else ''}' data-method='{_e(m)}'>"
                + "".join(cells)
                + "</tr>"
            )
        rows.append("</tbody></table>")
    return "\n".join(rows)


def _where_stopped(r: RunRecord) -> str:
    s = r.steps
    T = int(r.summary.get("steps") or (len(s["t_s"]) if "t_s" in s else 0))
    parts = [f"after {T} steps"]
    if "t_s" in s and len(s["t_s"]):
        parts.append(f"t = {float(s['t_s'][-1]):.2f} s")
    if "phase" in s and len(s["phase"]):
        parts.append(
            "in the final 2.5D law" if int(s["phase"][-1]) == 1 else "in the potential phase"
        )
    if "i_star" in s and len(s["i_star"]) and int(s["i_star"][-1]) >= 0:
        parts.append(f"i* = {int(s['i_star'][-1])}")
    if "visible_selected" in s and len(s["visible_selected"]):
        parts.append(f"{int(s['visible_selected'][-1])} visible points of the selected set")
    if "pp_in_psi0" in s and len(s["pp_in_psi0"]):
        u, v = s["pp_in_psi0"][-1]
        if np.isfinite(u) and np.isfinite(v):
            parts.append(f"principal point at ({u:.0f}, {v:.0f}) px in ψ0")
    if r.w_T_c is not None and len(r.w_T_c):
        x, y, z = r.w_T_c[-1][:3, 3]
        parts.append(f"camera at ({x:.3f}, {y:.3f}, {z:.3f}) m (ground truth)")
    return ", ".join(parts)


def _failures(td: TaskData) -> str:
    items = []
    for m, r in td.runs.items():
        if not r.summary.get("converged", False):
            items.append(
                f"<li><b>{_e(m)}</b> did not converge: <i>{_e(r.summary.get('reason', ''))}"
                f"</i>. It stopped {_e(_where_stopped(r))}.</li>"
            )
    if not items:
        return "<p>Every run converged.</p>"
    return (
        "<p>Failed runs are results: they are in the table and the figures, marked ✗ "
        "where they stopped.</p><ul>" + "".join(items) + "</ul>"
    )


def _experiment_a(td: TaskData) -> str:
    """Plain sentences of experiment A, read off the summaries."""
    runs = td.runs
    if PROPOSED not in runs:
        return ""
    p = runs[PROPOSED].summary
    out = []
    n = fmt(p.get("steps"))
    conv = (
        f"converged in {n} steps"
        if p.get("converged")
        else f"did not converge: it stopped after {n} steps ({p.get('reason', '')})"
    )
    out.append(
        f"The proposed method {conv}, final error "
        f"{fmt(p.get('final_error_mm'))} mm / {fmt(p.get('final_error_deg'))}°."
    )
    pp0, L0 = _num(p.get("pp_path_length_px")), _num(p.get("path_length_m"))

    def cmp(a, b):
        return "shorter than" if a < b else "longer than" if a > b else "as long as"

    for m, r in runs.items():
        if m == PROPOSED:
            continue
        s = r.summary
        pp1, L1 = _num(s.get("pp_path_length_px")), _num(s.get("path_length_m"))
        bits = []
        if pp0 is not None and pp1 is not None:
            bits.append(
                f"the proposed principal-point path in ψ0 is {cmp(pp0, pp1)} {m}'s "
                f"({fmt(pp0)} px against {fmt(pp1)} px)"
            )
        if L0 is not None and L1 is not None:
            bit = f"its 3D camera path is {cmp(L0, L1)} {m}'s ({fmt(L0)} m against {fmt(L1)} m)"
            if L0 > L1 and pp0 is not None and pp1 is not None and pp0 < pp1:
                bit += ": the potential lengthens the 3D path while it shortens the projected one"
            bits.append(bit)
        if not s.get("converged"):
            out.append(
                f"{m} failed ({s.get('reason', '')}), so its lengths only cover the way to "
                "where it stopped" + (": " + "; ".join(bits) if bits else "") + "."
            )
        elif bits:
            out.append(f"Against {m}: " + "; ".join(bits) + ".")
    return "<p>" + _e(" ".join(out)) + "</p>"


def _experiment_b(td: TaskData, partner: TaskData) -> str:
    comp = comparison_b(td, partner)
    if not comp:
        return "<p class='note'>No method was run on both tasks.</p>"
    plain, rot = (td, partner) if not td.rotations else (partner, td)
    head = [
        "method",
        "converged (plain / rotated)",
        "rotation traversed (°)",
        "3D path (m)",
        "principal point path in ψ0 (px)",
        "mean distance between the 3D trajectories (mm)",
        "… in % of the plain 3D path",
    ]
    rows = [
        "<table class='expb' id='expb'><thead><tr>"
        + "".join(
            f"<th class='text'>{_e(h)}</th>" if i == 0 else f"<th>{_e(h)}</th>"
            for i, h in enumerate(head)
        )
        + "</tr></thead><tbody>"
    ]
    for m, c in comp.items():

        def pair(key, c=c):
            a, b = c[key]
            return f"{fmt(a)} / {fmt(b)}"

        rows.append(
            f"<tr data-method='{_e(m)}'><td class='text'>{_e(m)}</td><td>{_e(pair('converged'))}"
            f"</td><td>{_e(pair('rotation_deg'))}</td><td>{_e(pair('path_length_m'))}</td>"
            f"<td>{_e(pair('pp_path_length_px'))}</td><td>{_e(fmt(c['mean_distance_mm']))}</td>"
            f"<td>{_e(fmt(c['mean_distance_pct']))}</td></tr>"
        )
    rows.append("</tbody></table>")
    text = (
        f"<p>Task <code>{_e(plain.name)}</code> against <code>{_e(rot.name)}</code> "
        f"(rotations {_e(json.dumps(rot.rotations))}). Expected, as in the paper: the "
        "proposed trajectory stays nearly the same (mean distance ≤ 1 % of the path "
        "length), while the baselines make the useless rotations.</p>"
    )
    if PROPOSED in comp and comp[PROPOSED]["mean_distance_pct"] is not None:
        pct = comp[PROPOSED]["mean_distance_pct"]
        ok = pct <= 1.0
        text += (
            f"<p>Measured for the proposed method: <span class='{'good' if ok else 'bad'}'>"
            f"{_e(fmt(pct))} %</span> ({'within' if ok else 'outside'} the 1 % bound).</p>"
        )
    return text + "\n".join(rows)


def _figure_html(folder: Path, fig: Figure) -> str:
    parts = [f"<figure id='{_e(fig.key)}'>"]
    pngs = [p for p in fig.files if p.suffix in (".png", ".gif")]
    if pngs and len(fig.files) <= 2:
        src = _rel(folder, pngs[0])
        parts.append(f"<img src='{_e(src)}' alt='{_e(fig.title)}'>")
    elif fig.files:  # PNG frames: show the first, link the folder's frames
        parts.append(f"<img src='{_e(_rel(folder, fig.files[0]))}' alt='{_e(fig.title)}'>")
        parts.append(
            "<p class='small'>Frames: "
            + " ".join(f"<a href='{_e(_rel(folder, p))}'>{i}</a>" for i, p in enumerate(fig.files))
            + "</p>"
        )
    cap = f"<b>{_e(fig.title)}.</b> {_e(fig.caption)}"
    links = [
        f"<a href='{_e(_rel(folder, p))}'>{_e(p.suffix[1:].upper())}</a>"
        for p in fig.files[:2]
        if p.suffix in (".png", ".svg", ".gif")
    ]
    if links:
        cap += " <span class='small'>[" + " · ".join(links) + "]</span>"
    parts.append(f"<figcaption>{cap}</figcaption>")
    if fig.note:
        parts.append(f"<p class='note'>{_e(fig.note)}</p>")
    parts.append("</figure>")
    return "\n".join(parts)


def render_html(
    folder: Path,
    td: TaskData,
    partner: TaskData | None,
    figs: list[Figure],
    prov: list[dict],
    env: dict,
    extra_files: list[Path],
) -> str:
    by = {f.key: f for f in figs}
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    h = [
        "<!DOCTYPE html>",
        "<html lang='en'><head><meta charset='utf-8'>",
        "<meta name='generator' content='vismem report'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>vismem report — {_e(td.name)}</title><style>{CSS}</style></head><body><main>",
    ]
    h.append(f"<h1>vismem report — task <code>{_e(td.name)}</code></h1>")
    h.append(
        "<p class='small'>Robot motion control from a visual memory (Remazeilles, "
        "Chaumette, Gros, ICRA 2004), reproduced on this workspace's artefacts. Built "
        f"{_e(now)} by vismem {_e(__version__)}.</p>"
    )
    nav = [
        ("results", "Results"),
        ("paper", "Paper figures"),
        ("beyond", "Beyond the paper"),
        ("run", "What was run"),
    ]
    if partner is not None:
        nav.insert(2, ("expb", "Experiment B"))
    h.append("<nav>" + "".join(f"<a href='#{a}'>{_e(b)}</a>" for a, b in nav) + "</nav>")

    h.append("<h2 id='results'>Results (experiment A)</h2>")
    h.append(
        f"<p>Path: {len(td.path.images)} images ("
        + _e(" → ".join(im.name for im in td.path.images))
        + ").</p>"
    )
    h.append(_experiment_a(td))
    h.append(_metrics_table(td, "metrics"))
    h.append(_failures(td))

    h.append("<h2 id='paper'>The paper's figures</h2>")
    for key in ("fig3", "fig4", "fig5", "fig6", "fig7"):
        if key in by:
            h.append(_figure_html(folder, by[key]))
    if partner is not None:
        other = partner
        h.append("<h2 id='expb'>Experiment B: rotated intermediate images (Fig. 8)</h2>")
        h.append(_experiment_b(td, partner))
        if "fig8" in by:
            h.append(_figure_html(folder, by["fig8"]))
        h.append(f"<h3>Metrics of task <code>{_e(other.name)}</code></h3>")
        h.append(_metrics_table(other, "metrics-partner"))
        h.append(_failures(other))
    else:
        h.append(
            "<p class='note'>Fig. 8 needs a task whose path has rotated images (e.g. "
            f"<code>{_e(td.name)}-rotated</code>, made by plan-path with --rotate-image) "
            "and its runs; none was found.</p>"
        )

    h.append("<h2 id='beyond'>Beyond the paper</h2>")
    for key in ("traj3d", "visible", "twist", "potential", "anim"):
        if key in by:
            h.append(_figure_html(folder, by[key]))

    h.append("<h2 id='run'>What was run</h2>")
    h.append(
        "<p class='small'>Commands marked * are reconstructed from the artefacts (they do "
        "not store their command line); CONFIG stands for the config file used, whose "
        "resolved content the artefact stores with its sha256.</p>"
    )
    h.append(
        "<table class='provenance'><thead><tr><th class='text'>artefact</th>"
        "<th class='text'>command</th><th class='text'>config sha256</th>"
        "<th class='text'>created</th><th class='text'>vismem</th></tr></thead><tbody>"
    )
    for row in prov:
        star = " *" if row["reconstructed"] else ""
        err = f"<br><span class='note'>{_e(row['error'])}</span>" if row["error"] else ""
        h.append(
            f"<tr><td class='text'><code>{_e(row['file'])}</code>{err}</td>"
            f"<td class='text'><code>{_e(row['command'])}</code>{star}</td>"
            f"<td class='text hash'><code>{_e(row['config_sha256'])}</code></td>"
            f"<td class='text'>{_e(row['created'])}</td>"
            f"<td class='text'>{_e(row['vismem_version'])}</td></tr>"
        )
    h.append("</tbody></table>")
    h.append("<p>Environment of this report:</p><table class='env'><tbody>")
    for k_, v in env.items():
        h.append(f"<tr><th class='text'>{_e(k_)}</th><td class='text'>{_e(v)}</td></tr>")
    h.append("</tbody></table>")
    machines = {str(r.extra.get("machine")) for r in td.runs.values() if r.extra.get("machine")}
    if machines:
        h.append("<p class='small'>Runs' machine: " + _e("; ".join(sorted(machines))) + "</p>")
    h.append(
        "<p class='small'>Files: "
        + " · ".join(f"<a href='{_e(_rel(folder, p))}'>{_e(p.name)}</a>" for p in extra_files)
        + "</p>"
    )
    h.append("</main></body></html>")
    return "\n".join(h)


# ============================================================================ outputs
def _metrics_json(td: TaskData, partner: TaskData | None) -> dict:
    def plain(v):
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    def task_block(t: TaskData) -> dict:
        return {
            "task": t.name,
            "rotations": t.rotations,
            "runs": {
                m: {k: plain(r.summary.get(k)) for k in SUMMARY_KEYS if k in r.summary}
                for m, r in t.runs.items()
            },
            "ratios_to_proposed": {
                m: {k: plain(v) for k, v in row.items()} for m, row in ratios(t.runs).items()
            },
        }

    out = task_block(td)
    if partner is not None:
        out["partner"] = task_block(partner)
        out["experiment_b"] = {
            m: {
                k: [plain(x) for x in v] if isinstance(v, tuple) else plain(v)
                for k, v in row.items()
            }
            for m, row in comparison_b(td, partner).items()
        }
    return out


def _write_csv(file: Path, td: TaskData) -> None:
    with open(file, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["task", "method", *METRIC_COLUMNS])
        for m, r in td.runs.items():
            w.writerow([td.name, m, *(r.summary.get(k, "") for k in METRIC_COLUMNS)])


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuse to replace something that is not a vismem report, or a report without
    ``overwrite``."""
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out} exists and is not a folder: --out expects a folder for the report.")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not (out / MARKER).exists():
        raise BadInput(
            f"{out} is a non-empty folder that is not a vismem report (it has no {MARKER} "
            "file); the report replaces its whole output folder, so give an empty or new "
            "folder with --out."
        )
    if not overwrite:
        raise BadInput(
            f"{out} already holds a report. Pass --overwrite to replace it (the old report "
            "stays untouched until the new one is complete)."
        )


def _publish(tmp: Path, out: Path) -> None:
    """Rename the finished ``tmp`` folder to ``out``, replacing an older report."""
    if out.exists():
        old = out.with_name(f".{out.name}.{os.getpid()}.old")
        os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:
            os.replace(old, out)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def run(
    workspace: Path,
    task: str | None = None,
    out: Path | None = None,
    *,
    rotated_task: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Build the report of ``task`` (see the module docstring); return its ``index.html``.

    An existing report in ``out`` is replaced only with ``overwrite``."""
    ws = Workspace(workspace)
    out = Path(out) if out is not None else ws.report
    _check_out(out, overwrite)
    task = resolve_task(ws, task)
    t0 = time.perf_counter()
    td = load_task(ws, task)
    partner = None
    pair = find_partner(ws, task, rotated_task)
    if pair is not None:
        other = pair[1] if pair[0] == task else pair[0]
        partner = load_task(ws, other, require_proposed=False)
        logger.info("experiment B: %s against %s", *pair)
    base = None
    if ws.base.exists():
        from vismem.base import read_base

        base = read_base(ws.base)
    else:
        logger.warning(
            "%s not found: the 3D plot has no scene and the animation no images", ws.base
        )
    logger.debug("read artefacts: %.2f s", time.perf_counter() - t0)

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        figs = build_figures(tmp, td, partner, base)
        (tmp / "metrics.json").write_text(json.dumps(_metrics_json(td, partner), indent=2))
        _write_csv(tmp / "metrics.csv", td)
        (tmp / MARKER).write_text("vismem report: this whole folder is replaced by the next one\n")
        extra = [tmp / "metrics.json", tmp / "metrics.csv"]
        prov = provenance(ws, [td] + ([partner] if partner else []))
        page = render_html(tmp, td, partner, figs, prov, environment(), extra)
        (tmp / "index.html").write_text(page, encoding="utf-8")
        _publish(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    logger.info("report of task %s written to %s (%.1f s)", task, out, time.perf_counter() - t0)
    return out / "index.html"


def summary(index: Path) -> dict:
    """The ``--json`` summary of a written report."""
    return {"stage": "report", "report": str(index)}
