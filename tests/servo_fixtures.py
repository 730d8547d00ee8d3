"""Synthetic image paths for the servo tests, built from the simulator.

Views are rendered at chosen poses over the default scene; Shi–Tomasi corners
are detected in each; consecutive images are matched with the *ground-truth*
plane homography (a corner of ψ_{i+1} whose transfer lands within a pixel of a
corner of ψ_i, mutually nearest); ``i_G_{i+1}`` is then estimated from those
matches as plan-path would. Ground truth is allowed here (test fixtures), never
in the controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from vismem.geometry import apply_homography, estimate_homography, euclidean_from_pixel
from vismem.path import ImagePath, PathImage, PathPair
from vismem.sim.camera import CameraConfig, look_down_pose, plane_homography
from vismem.sim.render import Renderer
from vismem.sim.scene import Scene, default_scene_config


@lru_cache(maxsize=2)
def default_renderer(noise_sigma_grey: float = 0.0) -> Renderer:
    scene = Scene.from_config(default_scene_config())
    return Renderer(scene, CameraConfig(noise_sigma_grey=noise_sigma_grey), seed=0)


def detect_corners(img: np.ndarray, max_corners: int = 400, min_distance: int = 8) -> np.ndarray:
    """Shi–Tomasi corners with sub-pixel refinement, (n, 2)."""
    p = cv2.goodFeaturesToTrack(img, max_corners, 0.02, min_distance, blockSize=5)
    if p is None:
        return np.zeros((0, 2))
    p = cv2.cornerSubPix(
        img,
        p.astype(np.float32),
        (4, 4),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    )
    return p.reshape(-1, 2).astype(float)


def _match_by_truth(uv_i, uv_j, i_G_j, tol_px):
    """Mutual nearest neighbours of ψ_j's corners transferred into ψ_i, within ``tol_px``."""
    if len(uv_i) == 0 or len(uv_j) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    tj = apply_homography(i_G_j, uv_j)
    D = np.linalg.norm(uv_i[:, None, :] - tj[None, :, :], axis=2)
    D[~np.isfinite(D)] = np.inf
    a = np.argmin(D, axis=0)  # nearest corner of i for each corner of j
    b = np.argmin(D, axis=1)
    j_idx = np.arange(len(uv_j))
    keep = (D[a, j_idx] <= tol_px) & (b[a] == j_idx)
    return a[keep], j_idx[keep]


@dataclass
class SyntheticPath:
    path: ImagePath
    poses: list[np.ndarray]
    renderer: Renderer


def make_path(
    poses: list[np.ndarray],
    renderer: Renderer | None = None,
    max_corners: int = 400,
    match_tol_px: float = 1.0,
    rotate_images: tuple[int, ...] = (),
) -> SyntheticPath:
    """An :class:`ImagePath` through views rendered at ``poses`` (w_T_c, 4×4 each).

    ``rotate_images``: indices whose camera is turned by 180° about its optical axis.
    """
    R = renderer or default_renderer()
    K = R.K
    poses = [np.asarray(p, float).copy() for p in poses]
    flip = np.diag([-1.0, -1.0, 1.0])
    for i in rotate_images:
        poses[i][:3, :3] = poses[i][:3, :3] @ flip
    imgs = [R.render(p) for p in poses]
    corners = [detect_corners(im, max_corners) for im in imgs]
    n = len(poses)
    matches = []
    for i in range(n - 1):
        G = plane_homography(K, poses[i], K, poses[i + 1])
        matches.append(_match_by_truth(corners[i], corners[i + 1], G, match_tol_px))
    # point identities by union over the chains of matches
    offs = np.cumsum([0] + [len(c) for c in corners])
    parent = np.arange(offs[-1])

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i, (a, b) in enumerate(matches):
        for p, q in zip(a + offs[i], b + offs[i + 1], strict=True):
            parent[find(p)] = find(q)
    used = [np.zeros(len(c), bool) for c in corners]
    for i, (a, b) in enumerate(matches):
        used[i][a] = True
        used[i + 1][b] = True
    rows = [np.flatnonzero(u) for u in used]  # kept corners of each image
    images = []
    for i in range(n):
        ids = np.array([find(offs[i] + r) for r in rows[i]], np.int64)
        images.append(
            PathImage(
                name=f"psi{i}",
                image=imgs[i],
                K=K.copy(),
                points_uv=corners[i][rows[i]],
                point_ids=ids,
            )
        )
    pairs = []
    for i, (a, b) in enumerate(matches):
        ia = np.searchsorted(rows[i], a)
        ib = np.searchsorted(rows[i + 1], b)
        uv_i, uv_j = images[i].points_uv[ia], images[i + 1].points_uv[ib]
        G, mask = estimate_homography(uv_i, uv_j, "usac_magsac", 2.0, 0.999, 2000, 0)
        assert G is not None, f"fixture: no homography between ψ{i} and ψ{i + 1}"
        err = np.linalg.norm(apply_homography(G, uv_j[mask]) - uv_i[mask], axis=1)
        pairs.append(
            PathPair(
                idx_i=ia[mask],
                idx_ip1=ib[mask],
                i_G_ip1=G,
                i_H_ip1=euclidean_from_pixel(G, K, K),
                reprojection_error_px=float(np.sqrt(np.mean(err**2))),
            )
        )
    return SyntheticPath(ImagePath(images, pairs, {"source": "tests.servo_fixtures"}), poses, R)


def pose(x: float, y: float, z: float = 0.3, yaw_deg: float = 0.0) -> np.ndarray:
    return look_down_pose((x, y, z), yaw_deg=yaw_deg)


#: a short L over the default scene: down the left column, then along the bottom row
SMALL_TASK = [(-0.24, 0.05), (-0.22, -0.07), (-0.12, -0.12), (0.0, -0.13)]

#: the U of the default scene: left column, bottom row, right column
U_TASK = [
    (-0.24, 0.07),
    (-0.23, -0.04),
    (-0.17, -0.12),
    (-0.05, -0.14),
    (0.07, -0.14),
    (0.18, -0.12),
    (0.24, -0.03),
    (0.24, 0.07),
]


def small_path(yaws=None, rotate_images=()) -> SyntheticPath:
    yaws = yaws or [0.0] * len(SMALL_TASK)
    return make_path(
        [pose(x, y, yaw_deg=a) for (x, y), a in zip(SMALL_TASK, yaws, strict=True)],
        rotate_images=rotate_images,
    )


def resample_by_arc_length(P: np.ndarray, n: int = 500) -> tuple[np.ndarray, float]:
    """``n`` points equally spaced along the polyline ``P`` (m, 3), and its length."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, P[:, k]) for k in range(P.shape[1])]), float(s[-1])


def trajectory_shift(W_a, W_b, n: int = 500) -> tuple[float, float]:
    """Experiment B's measure between two camera trajectories (w_T_c, (T, 4, 4) each): the
    mean distance between the arc-length-resampled camera centres as a fraction of the
    first's length, and the mean angle (°) between the orientations at the same arc length
    (the pose nearest each resampled point)."""
    out = []
    for W in (np.asarray(W_a), np.asarray(W_b)):
        P = W[:, :3, 3]
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        u = np.linspace(0.0, s[-1], n)
        idx = np.clip(np.searchsorted(s, u), 0, len(P) - 1)
        out.append((resample_by_arc_length(P, n), W[idx, :3, :3]))
    ((A, length), Ra), ((B, _), Rb) = out
    shift = float(np.mean(np.linalg.norm(A - B, axis=1))) / length
    cos = (np.einsum("kij,kij->k", Ra, Rb) - 1.0) / 2.0
    return shift, float(np.degrees(np.mean(np.arccos(np.clip(cos, -1.0, 1.0)))))
