"""The batch of issue 5: seeded random tasks over the default scene, servoed with the
paper's visibility potential through the whole pipeline, and the robustness study.

Run: ``.venv/bin/python benchmarks/batch_servo.py [--n 20] [--seed 0] [--robot ur5]
[--robust-robot ur5|free] [--variants base,noise,K+10,d*2,occluder] [--crossing-n 20]
[--jobs N] [--executor local|dask [--scheduler tcp://HOST:PORT]]
[--out docs/BENCHMARKS-servo-batch.md]`` (about 12 minutes on 2 cores).

The image base of ``configs/paper.yaml`` is built once (capture-base, build-graph, index)
in a temporary workspace. Each task is drawn from its own seed: two views 0.28–0.32 m above
the plane, yaw ±30°, tilt ≤ 5°, whose footprints each cover enough photo area, that are far
apart and share (almost) no photo area, both reachable by the UR5. plan-path links them to
the graph; a task without a path, or with a path of fewer than 3 images, is redrawn from
the next seed (counted, with the reason). The potential is then run on every accepted task
for each variant:

- ``base``: the default configuration;
- ``noise``: ``loop.image_noise_sigma_grey = 2``, Gaussian noise on the live images only
  (the path images, rendered when the base was captured, stay clean);
- ``K+10``: the controller and the path believe fx, fy × 1.1 while the camera renders with
  the true K (the path's ``i_H_{i+1}`` recomputed from its ``i_G_{i+1}`` with that K);
- ``d*2``: plane-distance estimate ``servo.plane_distance_m = 0.6`` (true ≈ 0.3 m);
- ``occluder``: an occluding band crossing the image from t = 2 s for 1 s.

A supplementary batch (``--crossing-n``, all variants by default) keeps only tasks whose
straight line crosses the bare plane, as the paper's task does.

Prints a markdown report and writes it to ``--out``. With ``--jobs N`` candidate tasks are
processed by N processes (``--executor local``) or by the workers of a Dask cluster
(``--executor dask``, :mod:`vismem.executors`) in seed order and the first ``n`` accepted are
kept, so the tasks and the runs' outcomes are those of ``--jobs 1`` (each run is seeded; step times
differ since the processes share the machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "paper.yaml"
VARIANTS = ("base", "noise", "K+10", "d*2", "occluder")
VARIANT_DOC = {
    "base": "default configuration",
    "noise": "image noise σ = 2 grey levels on the live images (`loop.image_noise_sigma_grey: 2`)",
    "K+10": "controller and path believe fx, fy × 1.1; camera renders with the true K",
    "d*2": "plane-distance estimate × 2 (`servo.plane_distance_m: 0.6`, true ≈ 0.3 m)",
    "occluder": "occluder crossing the image, t = 2–3 s "
    "(`loop.occluder_start_s: 2`, `occluder_duration_s: 1`)",
}
TARGET_RATE = 0.9


# --- drawing tasks ---------------------------------------------------------------------------


@dataclass(frozen=True)
class DrawRules:
    """Where a random task's views may be and what makes a task acceptable."""

    x_range_m: tuple[float, float] = (-0.28, 0.28)
    y_range_m: tuple[float, float] = (-0.19, 0.15)
    z_range_m: tuple[float, float] = (0.28, 0.32)
    yaw_max_deg: float = 30.0
    tilt_max_deg: float = 5.0
    #: each view's footprint must be at least this fraction photo (texture)
    min_texture_frac: float = 0.25
    #: the textured area both views see, as a fraction of either view's textured area
    max_shared_texture_frac: float = 0.05
    #: distance between the two optical centres
    min_distance_m: float = 0.30
    #: if set, somewhere on the straight line between the views the footprint is at most
    #: this fraction photo (a straight move would lose the features)
    max_straight_texture_frac: float | None = None
    #: images ψ0 … ψN of the planned path
    min_path_images: int = 3
    #: geometric draws per seed before giving the seed up
    max_draws: int = 20000

    def describe(self) -> str:
        x, y, z = self.x_range_m, self.y_range_m, self.z_range_m
        out = (
            f"both views {z[0]:.2f}–{z[1]:.2f} m high at x ∈ [{x[0]:g}, {x[1]:g}], "
            f"y ∈ [{y[0]:g}, {y[1]:g}] m, yaw ±{self.yaw_max_deg:g}°, tilt ≤ "
            f"{self.tilt_max_deg:g}° towards a random azimuth; each footprint ≥ "
            f"{self.min_texture_frac:.0%} photo; optical centres ≥ {self.min_distance_m:.2f} m "
            f"apart; the photo area inside both footprints ≤ {self.max_shared_texture_frac:.0%} "
            "of either view's"
        )
        if self.max_straight_texture_frac is not None:
            out += (
                "; somewhere on the straight line between them (position and yaw interpolated, "
                f"no tilt) the footprint is ≤ {self.max_straight_texture_frac:.0%} photo"
            )
        return out + "; both poses reachable by the UR5 (IK)"


@dataclass
class Task:
    seed: int
    initial: object  # ViewSpec
    desired: object  # ViewSpec
    distance_m: float
    texture_frac: tuple[float, float]
    shared_texture_frac: float
    #: the least photo fraction of the footprint along the straight line between the views
    straight_min_texture_frac: float
    #: geometric rejections before this pair was accepted, by reason
    draws_rejected: dict[str, int] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"batch{self.seed}"


def textured_area(F: np.ndarray, photos: list[np.ndarray]) -> float:
    """Area (m²) of the convex polygon ``F`` covered by photos (their union)."""
    from vismem.sim.camera import covered_area

    return covered_area(F, photos)


def shared_textured_area(Fa: np.ndarray, Fb: np.ndarray, photos: list[np.ndarray]) -> float:
    """Photo area (m²) inside both footprints."""
    from vismem.sim.camera import clip_convex

    inter = clip_convex(Fa, Fb)
    return textured_area(inter, photos) if len(inter) >= 3 else 0.0


def texture_frac(K, w_T_c, size, photos) -> float:
    """Fraction of the view's footprint covered by photos."""
    from vismem.sim.camera import plane_footprint, polygon_area

    F = plane_footprint(K, w_T_c, *size)
    return textured_area(F, photos) / polygon_area(F)


def straight_line_min_texture(a, b, K, size, photos, samples: int = 21) -> float:
    """The least photo fraction of the footprint along the straight move from view a to b."""
    from vismem.sim.camera import look_down_pose

    fr = []
    for s in np.linspace(0.0, 1.0, samples):
        xyz = (1 - s) * np.asarray(a.xyz) + s * np.asarray(b.xyz)
        yaw = (1 - s) * a.yaw_deg + s * b.yaw_deg
        fr.append(texture_frac(K, look_down_pose(xyz, yaw_deg=yaw), size, photos))
    return float(min(fr))


def _draw_view(rng: np.random.Generator, rules: DrawRules):
    from vismem.sim.views import ViewSpec

    return ViewSpec(
        xyz=(
            float(rng.uniform(*rules.x_range_m)),
            float(rng.uniform(*rules.y_range_m)),
            float(rng.uniform(*rules.z_range_m)),
        ),
        yaw_deg=float(rng.uniform(-rules.yaw_max_deg, rules.yaw_max_deg)),
        tilt_deg=float(rng.uniform(0.0, rules.tilt_max_deg)),
        tilt_azimuth_deg=float(rng.uniform(0.0, 360.0)),
    )


def draw_task(
    seed: int,
    photos: list[np.ndarray],
    K: np.ndarray,
    size: tuple[int, int],
    rules: DrawRules = DrawRules(),
    reachable=None,
    draw_view=None,
) -> Task | None:
    """The first pair of views drawn from ``seed`` that passes the geometric rules, or None.

    ``reachable(w_T_c) -> (ok, reason)`` checks the robot (skipped when None). Ground truth
    is used freely here: this chooses the task, it does not control anything.
    ``draw_view(rng, rules) -> ViewSpec`` draws one view (default: :func:`_draw_view`; the
    mobile batch draws views its robot's camera can take).
    """
    draw_view = draw_view or _draw_view
    from vismem.sim.camera import plane_footprint, polygon_area

    rng = np.random.default_rng(seed)
    rejected: dict[str, int] = {}

    def reject(why: str) -> None:
        rejected[why] = rejected.get(why, 0) + 1

    for _ in range(rules.max_draws):
        a, b = draw_view(rng, rules), draw_view(rng, rules)
        dist = float(np.linalg.norm(np.subtract(a.xyz, b.xyz)))
        if dist < rules.min_distance_m:
            reject("views too close")
            continue
        Fa = plane_footprint(K, a.w_T_c(), *size)
        Fb = plane_footprint(K, b.w_T_c(), *size)
        ta, tb = textured_area(Fa, photos), textured_area(Fb, photos)
        fa, fb = ta / polygon_area(Fa), tb / polygon_area(Fb)
        if min(fa, fb) < rules.min_texture_frac:
            reject("too little texture in a view")
            continue
        shared = shared_textured_area(Fa, Fb, photos) / min(ta, tb)
        if shared > rules.max_shared_texture_frac:
            reject("views share texture")
            continue
        straight = straight_line_min_texture(a, b, K, size, photos)
        if rules.max_straight_texture_frac is not None and (
            straight > rules.max_straight_texture_frac
        ):
            reject("straight line stays over photos")
            continue
        if reachable is not None:
            why = next((r for ok, r in map(reachable, (a.w_T_c(), b.w_T_c())) if not ok), None)
            if why is not None:
                reject(f"robot cannot reach a view ({why})")
                continue
        return Task(seed, a, b, dist, (fa, fb), shared, straight, rejected)
    return None


# --- one task: plan, then every variant ----------------------------------------------------


_STATE: dict = {}


def task_world(cfg) -> tuple[list[np.ndarray], object]:
    """What drawing a task needs: the scene's photo polygons and a UR5 reachability check
    ``reachable(w_T_c) -> (ok, reason)``."""
    from vismem.sim.robot import make_robot
    from vismem.sim.scene import Scene

    ur5 = make_robot(dataclasses.replace(cfg.robot, kind="ur5"))

    def reachable(w_T_c):
        st = ur5.reset(w_T_c)
        return st.ok, st.reason

    return Scene.from_config(cfg.scene).photo_polygons(), reachable


def _setup(ws: Path, batches: dict, robust_robot: str, robot: str, config: Path = CONFIG) -> None:
    """Per-process state: the config, the scene's photos, a UR5 for the reachability check.

    ``batches``: name → (DrawRules, variants). ``config``: given by the parent, since a Dask
    worker imports this module from its own scratch folder, away from configs/.
    """
    import cv2

    from vismem.config import load_config

    # the loop sets its own thread count; planning must not depend on the process either
    cv2.setNumThreads(1)
    cfg = load_config(config)
    photos, reachable = task_world(cfg)
    _STATE.update(
        cfg=cfg,
        ws=ws,
        photos=photos,
        reachable=reachable,
        batches=batches,
        robust_robot=robust_robot,
        robot=robot,
    )


def _variant_config(cfg, variant: str, robot: str, seed: int):
    cfg = cfg.replace("robot", dataclasses.replace(cfg.robot, kind=robot))
    # a different (seeded) noise sequence per task
    loop = dataclasses.replace(cfg.loop, seed=seed)
    if variant == "noise":
        loop = dataclasses.replace(loop, image_noise_sigma_grey=2.0)
    elif variant == "occluder":
        loop = dataclasses.replace(loop, occluder_start_s=2.0, occluder_duration_s=1.0)
    cfg = cfg.replace("loop", loop)
    if variant == "d*2":
        cfg = cfg.replace("servo", dataclasses.replace(cfg.servo, plane_distance_m=0.6))
    return cfg


def _describe(summary: dict, steps: dict, w_T_c: np.ndarray, gt: np.ndarray, N: int) -> dict:
    """The run's summary plus what the controller reached (for failures)."""
    i_star = np.asarray(steps["i_star"])
    phase = np.asarray(steps["phase"])
    end = np.asarray(w_T_c[-1]) if w_T_c is not None and len(w_T_c) else gt[0]
    row = {k: summary.get(k) for k in (
        "converged", "reason", "steps", "final_error_mm", "final_error_deg", "path_length_m",
        "max_tilt_deg", "min_visible", "median_step_ms",
    )}  # fmt: skip
    # the last stretch of steps without any homography (blind), and how far the camera
    # moved during it: a controller that stood still could have re-acquired its points
    H_none = np.array([not np.any(np.asarray(h) > 0) for h in steps["H_source"]], bool)
    blind_from = -1
    if len(H_none) and H_none[-1]:
        seen = np.flatnonzero(~H_none)
        blind_from = int(seen[-1] + 1) if len(seen) else 0
    moved = (
        float(np.linalg.norm(end[:3, 3] - np.asarray(w_T_c[blind_from])[:3, 3]) * 1e3)
        if blind_from >= 0 and w_T_c is not None and len(w_T_c)
        else math.nan
    )
    row.update(
        blind_from_step=blind_from,
        moved_mm_while_blind=moved,
        max_i_star=int(i_star.max()) if len(i_star) else -1,
        N=N,
        reached_final=bool((phase == 1).any()),
        final_start_step=int(np.argmax(phase == 1)) if (phase == 1).any() else -1,
        end_xyz=[round(float(v), 4) for v in end[:3, 3]],
        end_to_goal_mm=float(np.linalg.norm(end[:3, 3] - gt[-1][:3, 3]) * 1e3),
    )
    return row


def _run_stage(cfg, ws: Path, task: str, gt: np.ndarray, N: int) -> dict:
    from vismem.run_io import read_run
    from vismem.stages import servo_sim

    out = servo_sim.run(cfg, ws, task=task, method="potential", overwrite=True)[0]
    rec = read_run(out)
    return _describe(rec.summary, rec.steps, rec.w_T_c, gt, N)


def _run_wrong_K(cfg, ws: Path, task: str, factor: float) -> dict:
    """The path and the controller believe fx, fy × ``factor``; the renderer uses the truth."""
    from vismem.base import read_base
    from vismem.config import config_from_yaml
    from vismem.geometry import euclidean_from_pixel
    from vismem.path_io import read_path
    from vismem.servo.controller import PotentialController
    from vismem.servo.loop import run_closed_loop
    from vismem.sim.render import Renderer
    from vismem.sim.robot import make_robot
    from vismem.sim.scene import Scene
    from vismem.workspace import Workspace

    w = Workspace(ws)
    path, gt, _ = read_path(w.path(task))
    world = config_from_yaml(read_base(w.base).scene_yaml)
    renderer = Renderer(Scene.from_config(world.scene), world.camera)
    K_wrong = world.camera.K.copy()
    K_wrong[0, 0] *= factor
    K_wrong[1, 1] *= factor
    for im in path.images:
        im.K = K_wrong.copy()
    for pair in path.pairs:
        pair.i_H_ip1 = euclidean_from_pixel(pair.i_G_ip1, K_wrong, K_wrong)
    robot = make_robot(cfg.robot)
    try:
        st = robot.reset(gt[0])
        if not st.ok:
            raise RuntimeError(f"initial pose unreachable: {st.reason}")
        res = run_closed_loop(
            path, cfg.servo, robot, renderer, cfg.loop, w_T_c_desired=gt[-1],
            rng=np.random.default_rng(cfg.loop.seed),
            controller=PotentialController(path, K_wrong, cfg.servo),
        )  # fmt: skip
    finally:
        robot.close()
    steps = {k: res.rows[k] for k in ("i_star", "phase", "H_source")}
    return _describe(res.summary, steps, np.asarray(res.rows["w_T_c"]), gt, path.N)


def plan_task(
    cfg, ws: Path, seed: int, rules: DrawRules, photos, reachable, replan: bool = True
) -> tuple[dict, object | None]:
    """Draw the task of ``seed`` and plan its path in ``ws`` (``paths/batch<seed>.h5``;
    with ``replan`` False a path already there, newer than the index, is kept).

    Returns (description, task config): the description has ``seed``, ``status`` (accepted,
    or redrawn with ``why``), ``task``, ``n_images``, ``matches`` and ``plan_s``; the task
    config (``cfg`` with the drawn views as its task) is None when the task is redrawn.
    """
    from vismem.errors import TaskFailed
    from vismem.path_io import read_path
    from vismem.stages import plan_path

    t0 = time.perf_counter()
    cam = cfg.camera
    task = draw_task(seed, photos, cam.K, cam.size, rules, reachable)
    if task is None:
        return {"seed": seed, "status": "redrawn", "why": "no acceptable pair of views"}, None
    out = {"seed": seed, "task": task}
    tcfg = cfg.replace(
        "task",
        dataclasses.replace(cfg.task, name=task.name, initial=task.initial, desired=task.desired),
    )
    out_path = ws / "paths" / f"{task.name}.h5"
    try:
        fresh = out_path.exists() and out_path.stat().st_mtime > (ws / "index.h5").stat().st_mtime
        if replan or not fresh:
            plan_path.run(tcfg, ws, task=task.name, overwrite=True)
    except TaskFailed as e:
        return {**out, "status": "redrawn", "why": f"no path: {e}"}, None
    path, _, _ = read_path(out_path)
    n_images = path.N + 1
    out.update(n_images=n_images, matches=[len(p.idx_i) for p in path.pairs])
    if n_images < rules.min_path_images:
        return {**out, "status": "redrawn", "why": f"path of {n_images} images (< 3)"}, None
    out.update(status="accepted", plan_s=time.perf_counter() - t0)
    return out, tcfg


def process_seed(item: tuple) -> dict:
    """Draw, plan and servo the task of ``item`` = (batch, seed[, setup arguments]); a dict
    whose ``status`` is accepted or redrawn (with ``why``). With the setup arguments, the
    process sets itself up on its first task (a Dask worker has no initializer of ours that
    survives the module being (re)loaded from the uploaded file)."""
    from vismem.path_io import read_path

    batch, seed, *init = item
    if init and _STATE.get("init") != init[0]:
        _setup(*init[0])
        _STATE["init"] = init[0]
    rules, variants = _STATE["batches"][batch]
    cfg, ws = _STATE["cfg"], _STATE["ws"]
    out, tcfg = plan_task(cfg, ws, seed, rules, _STATE["photos"], _STATE["reachable"])
    if tcfg is None:
        return out
    task = out["task"]
    path, gt, _ = read_path(ws / "paths" / f"{task.name}.h5")
    runs = {}
    for variant in variants:
        robot = _STATE["robot"] if variant == "base" else _STATE["robust_robot"]
        vcfg = _variant_config(tcfg, variant, robot, seed)
        t = time.perf_counter()
        if variant == "K+10":
            row = _run_wrong_K(vcfg, ws, task.name, 1.1)
        else:
            row = _run_stage(vcfg, ws, task.name, gt, path.N)
        row.update(robot=robot, wall_s=time.perf_counter() - t)
        runs[variant] = row
    out.update(status="accepted", runs=runs)
    return out


# --- report ----------------------------------------------------------------------------------


def _fmt_view(v) -> str:
    x, y, z = v.xyz
    return f"({x:+.3f}, {y:+.3f}, {z:.3f}) yaw {v.yaw_deg:+.1f}° tilt {v.tilt_deg:.1f}°"


def _ok(row: dict) -> bool:
    return bool(row["converged"])


def _tight(row: dict) -> bool:
    return bool(row["converged"]) and row["final_error_mm"] <= 1.0 and row["final_error_deg"] <= 0.1


def _f(x, nd=2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{nd}f}"


def machine() -> dict:
    model = ""
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:
        rev = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
            text=True,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--", "vismem"],
            capture_output=True, text=True,
        ).stdout.strip()  # fmt: skip
    except OSError:
        rev, dirty = "?", ""
    return {
        "cpu": model or platform.processor(),
        "nproc": os.cpu_count(),
        "python": platform.python_version(),
        "commit": rev,
        "dirty": dirty,
        "load": os.getloadavg(),
    }


@dataclass
class Batch:
    """One batch's definition and outcome."""

    name: str
    title: str
    blurb: str
    rules: DrawRules
    variants: tuple[str, ...]
    first_seed: int
    n: int
    accepted: list[dict] = field(default_factory=list)
    redrawn: list[dict] = field(default_factory=list)


def _tasks_section(B: Batch) -> list[str]:
    L = [
        f"Task seeds `{B.first_seed}`, `{B.first_seed + 1}`, …: {B.rules.describe()}. A pair "
        "of views failing these is redrawn from the same seed's generator (counts below); a "
        "task is *redrawn from the next seed* if plan-path finds no path or a path of fewer "
        f"than {B.rules.min_path_images} images.",
        "",
    ]
    n = len(B.accepted)
    L.append(
        f"{n} tasks accepted from {n + len(B.redrawn)} candidate seeds; "
        f"{len(B.redrawn)} redrawn" + (":" if B.redrawn else ".")
    )
    for r in B.redrawn:
        t = r.get("task")
        where = f" ({_fmt_view(t.initial)} → {_fmt_view(t.desired)})" if t else ""
        L.append(f"- seed {r['seed']}: {r['why']}{where}")
    geo: dict[str, int] = {}
    for r in B.accepted + [r for r in B.redrawn if "task" in r]:
        for k, v in r["task"].draws_rejected.items():
            geo[k] = geo.get(k, 0) + v
    crossing = sum(a["task"].straight_min_texture_frac <= 0.02 for a in B.accepted)
    L += [
        "",
        "Geometric draws rejected before a pair passed (all candidate seeds): "
        + (", ".join(f"{k}: {v}" for k, v in sorted(geo.items())) or "none")
        + ".",
        "",
        f"On {crossing} of the {n} tasks the straight line between the views crosses the bare "
        "plane (somewhere along it the footprint is ≤ 2 % photo; column `line` below).",
        "",
    ]
    return L


def _rates_table(B: Batch) -> list[str]:
    n = len(B.accepted)
    L = [
        "| variant | robot | converged | rate | ≤ 1 mm & 0.1° | target ≥ 90 % | "
        "median steps | median final error mm / ° | max tilt ° | median step ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for v in B.variants:
        rows = [a["runs"][v] for a in B.accepted]
        if not rows:
            continue
        ok = sum(map(_ok, rows))
        tight = sum(map(_tight, rows))
        conv = [r for r in rows if _ok(r)]
        L.append(
            f"| {v} | {rows[0]['robot']} | {ok}/{n} | {ok / n:.0%} | {tight}/{n} | "
            f"{'met' if ok / n >= TARGET_RATE else 'NOT met'} | "
            f"{np.median([r['steps'] for r in rows]):.0f} | "
            f"{_f(np.median([r['final_error_mm'] for r in conv]) if conv else None, 3)} / "
            f"{_f(np.median([r['final_error_deg'] for r in conv]) if conv else None, 3)} | "
            f"{max(r['max_tilt_deg'] for r in rows):.1f} | "
            f"{np.median([r['median_step_ms'] for r in rows]):.2f} |"
        )
    return L


def _failures(B: Batch) -> list[str]:
    L = []
    for v in B.variants:
        for a in B.accepted:
            r = a["runs"][v]
            if _tight(r):
                continue
            t = a["task"]
            what = (
                f"{'converged but ' if r['converged'] else ''}{r['reason']} after {r['steps']} "
                f"steps; reached i* = {r['max_i_star']} of N-1 = {r['N'] - 1}, "
                + (
                    f"final law from step {r['final_start_step']}"
                    if r["reached_final"]
                    else "never switched to the final law"
                )
                + (
                    f"; no homography from step {r['blind_from_step']} on (the camera moved "
                    f"{r['moved_mm_while_blind']:.1f} mm after that)"
                    if r.get("blind_from_step", -1) >= 0
                    else ""
                )
                + f"; ended at {r['end_xyz']} ({r['end_to_goal_mm']:.0f} mm from the goal), "
                f"final error {_f(r['final_error_mm'], 3)} mm / {_f(r['final_error_deg'], 3)}°, "
                f"max tilt {_f(r['max_tilt_deg'], 1)}°, min visible {r['min_visible']}"
            )
            L.append(
                f"- **{v}** ({r['robot']}), seed {t.seed} ({a['n_images']} images): initial "
                f"{_fmt_view(t.initial)}, desired {_fmt_view(t.desired)}: {what}"
            )
    return L or ["None."]


def _rows(B: Batch, level: str) -> list[str]:
    L = [
        "Views as (x, y, z) m, yaw, tilt; `tex` the photo fraction of the initial / desired "
        "footprint; `line` the least photo fraction of the footprint along the straight line "
        "between them; `imgs` the path's images; `matches` |M_i| along the path; `path m` "
        "below is the camera's 3D path length (compare with `dist m`).",
        "",
        "| seed | initial | desired | dist m | tex | line | imgs | matches |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for a in B.accepted:
        t = a["task"]
        L.append(
            f"| {t.seed} | {_fmt_view(t.initial)} | {_fmt_view(t.desired)} | "
            f"{t.distance_m:.3f} | {t.texture_frac[0]:.2f} / {t.texture_frac[1]:.2f} | "
            f"{t.straight_min_texture_frac:.2f} | {a['n_images']} | "
            f"{' '.join(map(str, a['matches']))} |"
        )
    for v in B.variants:
        robot = B.accepted[0]["runs"][v]["robot"] if B.accepted else ""
        L += [
            "",
            f"{level} `{v}` ({robot})",
            "",
            "| seed | converged | reason | steps | final mm | final ° | path m | max tilt ° | "
            "min visible | median step ms |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for a in B.accepted:
            r = a["runs"][v]
            L.append(
                f"| {a['seed']} | {'yes' if r['converged'] else 'NO'} | {r['reason']} | "
                f"{r['steps']} | {_f(r['final_error_mm'], 3)} | {_f(r['final_error_deg'], 3)} | "
                f"{_f(r['path_length_m'], 3)} | {_f(r['max_tilt_deg'], 1)} | {r['min_visible']} "
                f"| {_f(r['median_step_ms'], 2)} |"
            )
    return L


def report(batches: list[Batch], info: dict, wall_s: float, jobs: int) -> str:
    dirty = info["dirty"].splitlines()
    L = [
        "# Servo batch and robustness (issue 5)",
        "",
        "Generated by `benchmarks/batch_servo.py`: the whole pipeline (capture-base, "
        "build-graph, index of `configs/paper.yaml` once; then plan-path and servo-sim "
        "`--method potential` per task) on seeded random tasks over the default scene (the "
        "U of photos). Do not edit by hand: rerun the command.",
        "",
        f"- command: `{info['command']}`",
        f"- date: {info['date']}",
        f"- machine: {info['cpu']}, nproc {info['nproc']}, Python {info['python']}; load "
        f"average {info['load'][0]:.1f} at the start, {info['load_end'][0]:.1f} at the end "
        "(the machine is shared with other work: step times are indicative)",
        f"- code: commit {info['commit']}"
        + (f" with uncommitted changes in `{'`, `'.join(x[3:] for x in dirty)}`" if dirty else ""),
        f"- wall time: {wall_s / 60:.1f} min (base built in {info['base_s']:.0f} s), "
        f"{jobs} process{'es' if jobs > 1 else ''}",
        "",
        "*Converged*: the run's own verdict (in the final 2.5D law, the mean of the last "
        "`servo.final.hold_s` of estimates had |t/d| ≤ `servo.final.tol_translation` and "
        "|θu| ≤ `servo.final.tol_rotation_deg`). *≤ 1 mm & 0.1°*: converged and the "
        "ground-truth final error within 1 mm and 0.1°. Target (issue 5): "
        f"≥ {TARGET_RATE:.0%} converged. A failure is any run not converged within 1 mm and 0.1°.",
        "",
        "Variants:",
        "",
    ]
    used = [v for v in VARIANTS if any(v in B.variants for B in batches)]
    L += [f"- `{v}`: {VARIANT_DOC[v]}" for v in used]
    L.append("")
    for k, B in enumerate(batches, 1):
        L += [f"## {k}. {B.title}", "", B.blurb, "", "### Success rates", ""]
        L += _rates_table(B)
        L += ["", "### Failures", ""]
        L += _failures(B)
        L += ["", "### Tasks", ""]
        L += _tasks_section(B)
        L += ["### Per-task rows", ""]
        L += _rows(B, "####")
        L.append("")
    return "\n".join(L)


# --- main --------------------------------------------------------------------------------------


def build_base(ws: Path) -> float:
    from vismem.config import load_config
    from vismem.stages import build_graph, capture_base, index

    t = time.perf_counter()
    cfg = load_config(CONFIG)
    capture_base.run_simulated(cfg, ws)
    build_graph.run(cfg.replace("graph", dataclasses.replace(cfg.graph, jobs=2)), ws)
    index.run(cfg, ws)
    return time.perf_counter() - t


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=20, help="tasks of the batch of issue 5")
    ap.add_argument("--seed", type=int, default=0,
                    help="the batch's task seeds start at 1000*seed, the crossing batch's at "
                    "1000*seed + 500")  # fmt: skip
    ap.add_argument("--robot", choices=["ur5", "free"], default="ur5", help="robot of `base`")
    ap.add_argument("--robust-robot", choices=["ur5", "free"], default="ur5",
                    help="robot of the robustness variants")  # fmt: skip
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"comma-separated subset of {','.join(VARIANTS)}")  # fmt: skip
    ap.add_argument("--crossing-n", type=int, default=20,
                    help="tasks of the supplementary batch whose straight line crosses the bare "
                    "plane (0: none)")  # fmt: skip
    ap.add_argument("--crossing-variants", default=",".join(VARIANTS),
                    help="variants run on the crossing batch")  # fmt: skip
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="worker processes (local), or of the cluster started here (dask)",
    )
    ap.add_argument(
        "--executor",
        choices=["local", "dask"],
        default="local",
        help="where the tasks run (vismem.executors); results are the same",
    )
    ap.add_argument("--scheduler", default=None,
                    help="dask: the scheduler's address tcp://HOST:PORT (the workers must see "
                    "--workspace: a shared filesystem)")  # fmt: skip
    ap.add_argument("--workspace", type=Path, help="reuse/keep this workspace (default: temp)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "BENCHMARKS-servo-batch.md",
                    help="markdown file to write ('-': print only)")  # fmt: skip
    ap.add_argument("--raw", type=Path, help="also pickle the raw results to this file")
    ap.add_argument("--report-from", type=Path, help="only rewrite the report from a --raw file")
    args = ap.parse_args()
    if args.report_from:
        import pickle

        batches, info, wall_s, jobs = pickle.loads(args.report_from.read_bytes())
        _emit(report(batches, info, wall_s, jobs), args.out)
        return

    def variants(text: str) -> tuple[str, ...]:
        out = tuple(v for v in text.split(",") if v)
        bad = [v for v in out if v not in VARIANTS]
        if bad:
            ap.error(f"unknown variants {bad}; expected {VARIANTS}")
        return out

    batches = [
        Batch(
            "issue", "The batch of issue 5",
            "Initial and desired views far apart (no shared photo area), both seeing texture, "
            "path of ≥ 3 images; `base` is the batch itself, the other variants the robustness "
            "study over the same tasks.",
            DrawRules(), variants(args.variants), 1000 * args.seed, args.n,
        ),
    ]  # fmt: skip
    if args.crossing_n > 0:
        batches.append(
            Batch(
                "crossing", "Supplementary: the straight line crosses the bare plane",
                "As batch 1, and in addition somewhere on the straight line between the views "
                "the footprint is ≤ 2 % photo, so that a straight move would lose every "
                "feature (the property of the paper's task, `configs/paper.yaml`).",
                DrawRules(max_straight_texture_frac=0.02), variants(args.crossing_variants),
                1000 * args.seed + 500, args.crossing_n,
            )
        )  # fmt: skip

    info = machine()
    info["date"] = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    info["command"] = ".venv/bin/python benchmarks/batch_servo.py " + shlex.join(sys.argv[1:])
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="vismem-batch-") as tmp:
        ws = args.workspace or Path(tmp) / "ws"
        if not (ws / "index.h5").exists():
            _log(f"building the base in {ws} …")
            info["base_s"] = build_base(ws)
        else:
            info["base_s"] = 0.0
        init = (
            ws, {B.name: (B.rules, B.variants) for B in batches}, args.robust_robot, args.robot,
            CONFIG,
        )  # fmt: skip
        from vismem.executors import make_executor

        for B in batches:
            # one executor per batch: it is stopped (queued candidates dropped) once the
            # batch has its n accepted tasks
            ex = make_executor(args.executor, args.jobs, args.scheduler)
            try:
                if args.executor == "dask":
                    ex.start()
                    # the workers import this module by name (tasks and rules pickle by
                    # reference to it)
                    ex.client.upload_file(str(Path(__file__).resolve()))
                items = ((B.name, B.first_seed + k, init) for k in range(500))
                # in seed order either way: the first n accepted are the same tasks
                for r in ex.map(process_seed, items):
                    if r["status"] == "accepted":
                        B.accepted.append(r)
                        oks = " ".join(
                            f"{v}:{'ok' if _tight(x) else 'FAIL'}" for v, x in r["runs"].items()
                        )
                        _log(f"{B.name} [{len(B.accepted)}/{B.n}] seed {r['seed']} "
                             f"({r['n_images']} images): {oks}")  # fmt: skip
                    else:
                        B.redrawn.append(r)
                        _log(f"{B.name} seed {r['seed']} redrawn: {r['why']}")
                    if len(B.accepted) == B.n:
                        break
            finally:
                ex.close(wait=False)
    info["load_end"] = os.getloadavg()
    wall_s = time.perf_counter() - t_start
    if args.raw:
        import pickle

        args.raw.write_bytes(pickle.dumps((batches, info, wall_s, args.jobs)))
    _emit(report(batches, info, wall_s, args.jobs), args.out)


def _emit(text: str, out: Path) -> None:
    print(text)
    if str(out) != "-":
        out.write_text(text)
        _log(f"wrote {out}")


if __name__ == "__main__":
    # run as the module `batch_servo`, not `__main__`, so that its functions and task rules
    # pickle by reference to a module the workers can import (spawned or Dask)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import batch_servo

    batch_servo.main()
