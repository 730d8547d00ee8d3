"""A small synthetic workspace for the report (and anyone else who needs artefacts).

The path, the runs and the base are written with the real writers
(:func:`vismem.path_io.write_path`, :func:`vismem.run_io.write_run`,
:func:`vismem.base.write_base`) from the simulator's ground truth of the default
U-shaped scene, so that every number is plausible and consistent: the path's
homographies are the true plane homographies between its views, the
principal point's trajectory in ψ0 is the true one, and the summaries are
computed from the trajectories. Nothing here runs the controller.

``make_workspace(root)`` writes:

- ``base.h5`` (a simulated base holding the path's intermediate views),
- ``paths/paper.h5`` (7 images a … g at 0.3 m along the U),
- ``paths/paper-rotated.h5`` (images b and f rotated by 180°),
- ``runs/<task>/<method>.h5`` for the three methods and both tasks; by default
  ``ibvs-switching`` fails halfway on the plain task (a failed run is a result).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from vismem.artefacts import write_artefact
from vismem.base import ImageBase, write_base
from vismem.config import Config
from vismem.geometry import theta_u
from vismem.path import ImagePath, PathImage, PathPair
from vismem.path_io import write_path
from vismem.run_io import RunRecord, write_run
from vismem.sim.camera import look_down_pose, plane_homography, project
from vismem.workspace import Workspace

TASK = "paper"
ROTATED_TASK = "paper-rotated"
METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
#: camera centres (x, y) of the path views a … g, 0.3 m above the plane
PATH_XY = [(-0.24, 0.14), (-0.25, 0.02), (-0.20, -0.12), (0.0, -0.15), (0.20, -0.12),
           (0.25, 0.02), (0.24, 0.14)]  # fmt: skip
HEIGHT_M = 0.30
DT_S = 0.04
TIMING_PARTS = ["render", "track", "homographies", "control", "robot"]
#: what the servo config of the fixture's runs says (keys of vismem.servo.controller's
#: servo.perception; C_free margins left, right, top, bottom of 40 px, as DESIGN.md §3)
SERVO_YAML = {
    "servo": {"k": 0.05, "t": 0.5, "c_free_margin_px": [40.0, 40.0, 40.0, 40.0], "n_m": 20}
}


def _config() -> Config:
    return Config()


def path_poses(rotations: dict[int, float] | None = None) -> np.ndarray:
    """Ground-truth w_T_c of the path views; ``rotations`` turns views about their axis."""
    rotations = rotations or {}
    return np.stack(
        [
            look_down_pose((x, y, HEIGHT_M), yaw_deg=rotations.get(i, 0.0))
            for i, (x, y) in enumerate(PATH_XY)
        ]
    )


def world_points(n: int = 900, seed: int = 0) -> np.ndarray:
    """(n, 3) scene points on z = 0 over the U of photographs."""
    rng = np.random.default_rng(seed)
    xy = np.c_[rng.uniform(-0.33, 0.33, n), rng.uniform(-0.23, 0.17, n)]
    # the bare middle of the U has no texture, hence no points
    bare = (np.abs(xy[:, 0]) < 0.17) & (xy[:, 1] > -0.07)
    xy = xy[~bare]
    return np.c_[xy, np.zeros(len(xy))]


def _in_view(K, w_T_c, P, size, margin=0.0):
    uv, depth = project(K, np.linalg.inv(w_T_c), P)
    w, h = size
    ok = (depth > 0) & (uv[:, 0] >= margin) & (uv[:, 0] <= w - 1 - margin)
    ok &= (uv[:, 1] >= margin) & (uv[:, 1] <= h - 1 - margin)
    return uv, ok


def synthetic_path(
    rotations: dict[int, float] | None = None, *, per_pair: int = 40, seed: int = 0
) -> tuple[ImagePath, np.ndarray, np.ndarray]:
    """(path, ground-truth poses, world points) of the fixture, images rendered."""
    from vismem.sim.render import Renderer
    from vismem.sim.scene import Scene

    cfg = _config()
    renderer = Renderer(Scene.from_config(cfg.scene), cfg.camera)
    K, size = cfg.camera.K, cfg.camera.size
    gt = path_poses(rotations)
    P = world_points(seed=seed)
    rng = np.random.default_rng(seed + 1)
    seen = [_in_view(K, T, P, size, margin=5.0) for T in gt]
    pair_ids = []
    for i in range(len(gt) - 1):
        common = np.flatnonzero(seen[i][1] & seen[i + 1][1])
        pair_ids.append(np.sort(rng.choice(common, min(per_pair, len(common)), replace=False)))
    names = ["initial"] + [f"h0_v{i}" for i in range(1, len(gt) - 1)] + ["desired"]
    images = []
    for i, T in enumerate(gt):
        ids = np.unique(np.concatenate([pair_ids[j] for j in (i - 1, i) if 0 <= j < len(pair_ids)]))
        images.append(
            PathImage(
                name=names[i],
                image=renderer.render(T),
                K=K.copy(),
                points_uv=seen[i][0][ids],
                point_ids=ids.astype(np.int64),
            )
        )
    pairs = []
    for i, ids in enumerate(pair_ids):
        G = plane_homography(K, gt[i], K, gt[i + 1])
        H = np.linalg.inv(K) @ G @ K
        pairs.append(
            PathPair(
                idx_i=np.searchsorted(images[i].point_ids, ids),
                idx_ip1=np.searchsorted(images[i + 1].point_ids, ids),
                i_G_ip1=G,
                i_H_ip1=H / H[2, 2],
                reprojection_error_px=0.3,
            )
        )
    return ImagePath(images=images, pairs=pairs, meta={}), gt, P


# ------------------------------------------------------------------ trajectories and runs
def _smooth_positions(xy: np.ndarray, T: int, cut: float) -> np.ndarray:
    """A curve from the first to the last point; ``cut`` > 0 rounds the corners off."""
    s = np.linspace(0, 1, len(xy))
    u = np.linspace(0, 1, T)
    px = np.interp(u, s, xy[:, 0])
    py = np.interp(u, s, xy[:, 1])
    if cut > 0:
        k = max(1, int(cut * T))
        kernel = np.ones(2 * k + 1) / (2 * k + 1)
        px = np.convolve(np.pad(px, k, mode="edge"), kernel, "valid")
        py = np.convolve(np.pad(py, k, mode="edge"), kernel, "valid")
    pos = np.c_[px, py]
    # smoothing moved the ends: bend them back so the curve starts and ends on the views
    pos += np.outer(1 - u, xy[0] - pos[0]) + np.outer(u, xy[-1] - pos[-1])
    return pos


def _trajectory(method: str, gt: np.ndarray, T: int) -> np.ndarray:
    """(T, 4, 4) camera poses of a plausible run of ``method`` along the path ``gt``."""
    xy = gt[:, :2, 3]
    if method == "potential":
        # the proposed method does not go through the intermediate views: it cuts inside
        pos = _smooth_positions(xy, T, cut=0.12)
        z = HEIGHT_M + 0.03 * np.sin(np.linspace(0, np.pi, T))
        yaw = np.zeros(T)
        # it leans a little towards the points it attracts
        tilt = 8.0 * np.sin(np.linspace(0, np.pi, T))
        return np.stack(
            [
                look_down_pose((p[0], p[1], zz), tilt_deg=a, tilt_azimuth_deg=-90.0)
                for p, zz, a in zip(pos, z, tilt, strict=True)
            ]
        )
    else:
        pos = _smooth_positions(xy, T, cut=0.0 if method == "ibvs-sequential" else 0.04)
        z = np.full(T, HEIGHT_M)
        # baselines reach the yaw of each intermediate view (the useless rotations of exp. B)
        yaws = np.abs([np.degrees(np.arctan2(g[1, 0], g[0, 0])) for g in gt])
        yaw = np.interp(np.linspace(0, 1, T), np.linspace(0, 1, len(gt)), yaws)
        if method == "ibvs-switching":
            yaw = 0.6 * yaw
    return np.stack(
        [look_down_pose((p[0], p[1], zz), yaw_deg=a) for p, zz, a in zip(pos, z, yaw, strict=True)]
    )


def _rotation_deg(w_T_c: np.ndarray) -> float:
    R = w_T_c[:, :3, :3]
    return float(
        sum(
            np.degrees(np.linalg.norm(theta_u(a.T @ b))) for a, b in zip(R[:-1], R[1:], strict=True)
        )
    )


def synthetic_run(
    method: str,
    path: ImagePath,
    gt: np.ndarray,
    P: np.ndarray,
    *,
    fail_at: float | None = None,
    task: str = TASK,
    seed: int = 0,
) -> RunRecord:
    """A RunRecord with every per-step key, consistent with its ground-truth trajectory.

    ``fail_at`` in (0, 1): the run stops at that fraction of the way (converged False).
    """
    rng = np.random.default_rng(seed)
    T_full = {"potential": 150, "ibvs-sequential": 260, "ibvs-switching": 200}[method]
    w_T_c = _trajectory(method, gt, T_full)
    N = path.N
    K = path.images[0].K
    size = path.images[0].size
    cx, cy = K[0, 2], K[1, 2]
    G0 = [plane_homography(K, gt[0], K, Tt) for Tt in w_T_c]
    pp = np.array([(G @ [cx, cy, 1.0])[:2] / (G @ [cx, cy, 1.0])[2] for G in G0])
    # what a controller would have seen: visible points of each image and of each M_i
    visible_per_image = np.zeros((T_full, N + 1), np.int64)
    visible_pair = np.zeros((T_full, N), np.int64)
    n_tracked = np.zeros(T_full, np.int64)
    all_ids = np.unique(np.concatenate([im.point_ids for im in path.images]))
    for s, Tt in enumerate(w_T_c):
        _, ok = _in_view(K, Tt, P, size)
        for i, im in enumerate(path.images):
            visible_per_image[s, i] = int(ok[im.point_ids].sum())
        for i, pair in enumerate(path.pairs):
            visible_pair[s, i] = int(ok[path.images[i].point_ids[pair.idx_i]].sum())
        n_tracked[s] = int(ok[all_ids].sum())
    N_M = SERVO_YAML["servo"]["n_m"]
    enough = visible_pair >= N_M
    i_star = np.where(enough.any(axis=1), N - 1 - np.argmax(enough[:, ::-1], axis=1), 0)
    i_star = np.maximum.accumulate(i_star).astype(np.int64)
    near = np.linalg.norm(w_T_c[:, :3, 3] - gt[-1][:3, 3], axis=1) < 0.05
    phase = (near & (i_star == N - 1)).astype(np.int8)
    phase = np.maximum.accumulate(phase)
    visible_selected = visible_pair[np.arange(T_full), np.where(phase == 1, N - 1, i_star)]
    i_star[phase == 1] = -1
    H_source = np.where(visible_per_image >= 8, 1, 2).astype(np.int8)
    t_s = np.arange(T_full) * DT_S
    potential = 4000.0 * np.exp(-3 * np.linspace(0, 1, T_full))
    potential *= (1 + 0.3 * np.sin(np.arange(T_full) / 7)) ** 2
    potential[phase == 1] = 0.0
    final_error = np.full(T_full, np.nan)
    final_error[phase == 1] = 0.2 * np.exp(-0.15 * np.arange(int((phase == 1).sum())))
    twist = np.zeros((T_full, 6))
    for s in range(T_full - 1):
        a, b = w_T_c[s], w_T_c[s + 1]
        twist[s, :3] = a[:3, :3].T @ (b[:3, 3] - a[:3, 3]) / DT_S
        twist[s, 3:] = theta_u(a[:3, :3].T @ b[:3, :3]) / DT_S
    timing = np.abs(rng.normal([0.4, 2.5, 0.6, 0.1, 0.05], 0.05, (T_full, len(TIMING_PARTS))))
    T = T_full if fail_at is None else int(fail_at * T_full)
    steps = {
        "t_s": t_s,
        "phase": phase,
        "i_star": i_star,
        "n_tracked": n_tracked,
        "visible_per_image": visible_per_image,
        "H_source": H_source,
        "visible_selected": visible_selected,
        "potential": potential,
        "final_error": final_error,
        "twist": twist,
        "pp_in_psi0": pp,
        "timing_ms": timing,
    }
    steps = {k: v[:T] for k, v in steps.items()}
    w_T_c, pp, timing = w_T_c[:T], pp[:T], timing[:T]
    anim_steps = np.arange(0, T, 5, dtype=np.int64)
    tracked, predicted = [], []
    C = SERVO_YAML["servo"]["c_free_margin_px"][0]
    for s in anim_steps:
        uv, ok = _in_view(K, w_T_c[s], P, size, margin=C)
        tracked.append(uv[ok][:60])
        sel = min(max(int(steps["i_star"][s]), 0) + 1, N)
        uv2, _ = _in_view(K, w_T_c[s], P[path.images[sel].point_ids], size)
        predicted.append(uv2[:30])
    positions = w_T_c[:, :3, 3]
    axes = w_T_c[:, :3, 2]
    converged = fail_at is None
    desired = gt[-1]
    R_err = desired[:3, :3].T @ w_T_c[-1][:3, :3]
    sighted = np.any(steps["H_source"] == 1, axis=1)  # a direct t_H_i
    summary = {
        "method": method,
        "robot": "free",
        "converged": converged,
        "reason": "converged"
        if converged
        else f"lost the features: M_{int(steps['i_star'][-1]) + 1} has fewer than "
        f"N_M = {N_M} visible points",
        "steps": T,
        "final_error_mm": float(np.linalg.norm(positions[-1] - desired[:3, 3]) * 1000),
        "final_error_deg": float(np.degrees(np.linalg.norm(theta_u(R_err)))),
        "path_length_m": float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()),
        "pp_path_length_px": float(np.linalg.norm(np.diff(pp, axis=0), axis=1).sum()),
        "rotation_deg": _rotation_deg(w_T_c),
        "max_tilt_deg": float(np.degrees(np.arccos(np.clip(-axes[:, 2], -1, 1))).max()),
        "min_visible": int(steps["visible_selected"][sighted].min()),
        "blind_steps": int(np.sum(~sighted)),
        "median_step_ms": float(np.median(timing.sum(axis=1))),
        "speed_profile": "native",
    }
    return RunRecord(
        summary=summary,
        steps=steps,
        timing_parts=list(TIMING_PARTS),
        anim_steps=anim_steps,
        anim_tracked_uv=tracked,
        anim_predicted_uv=predicted,
        w_T_c=w_T_c,
        w_T_c_desired=desired,
        extra={"task": task},
    )


def write_task(
    ws: Workspace,
    task: str,
    rotations: dict[int, float] | None = None,
    *,
    methods=METHODS,
    failed: tuple[str, ...] = (),
) -> tuple[ImagePath, np.ndarray, dict[str, RunRecord]]:
    """Write ``paths/<task>.h5`` and its runs; returns what was written."""
    path, gt, P = synthetic_path(rotations)
    attrs = {
        "task": task,
        "cost": 0.12,
        "hops": path.N,
        "rotations": {str(k): v for k, v in (rotations or {}).items()},
    }
    plan_yaml = yaml.safe_dump(
        {
            "plan": {"rotate_images": [f"{k}:{v:g}" for k, v in (rotations or {}).items()]},
            "task": {"name": task},
        }  # fmt: skip
    )
    with write_artefact(ws.path(task), "vismem.path", config_yaml=plan_yaml) as f:
        write_path(f, path, ground_truth_w_T_c=gt, attrs=attrs)
    runs = {}
    for m in methods:
        run = synthetic_run(m, path, gt, P, fail_at=0.45 if m in failed else None, task=task)
        with write_artefact(
            ws.run(task, m), "vismem.run", config_yaml=yaml.safe_dump(SERVO_YAML)
        ) as f:
            write_run(f, run)
        runs[m] = run
    return path, gt, runs


def write_sim_base(ws: Workspace, path: ImagePath, gt: np.ndarray) -> None:
    """A simulated base.h5 made of the path's intermediate views (with scene_yaml)."""
    cfg = _config()
    names = [im.name for im in path.images[1:-1]]
    base = ImageBase(
        names=names,
        images={im.name: im.image for im in path.images[1:-1]},
        K={im.name: im.K for im in path.images[1:-1]},
        kind="sim",
        scene_yaml=cfg.to_yaml(["scene", "camera"]),
        ground_truth_w_T_c={n: gt[i + 1] for i, n in enumerate(names)},
    )
    with write_artefact(
        ws.base, "vismem.base", config_yaml=cfg.to_yaml(["scene", "camera", "base"])
    ) as f:
        write_base(f, base)


def make_workspace(
    root: Path,
    *,
    rotated: bool = True,
    base: bool = True,
    methods=METHODS,
    failed: tuple[str, ...] = ("ibvs-switching",),
) -> Workspace:
    """The whole small workspace (see the module docstring)."""
    ws = Workspace(root)
    path, gt, _ = write_task(ws, TASK, methods=methods, failed=failed)
    if rotated:
        write_task(ws, ROTATED_TASK, {1: 180.0, 5: 180.0}, methods=methods)
    if base:
        write_sim_base(ws, path, gt)
    return ws
