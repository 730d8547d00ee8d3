"""Ground-truth measures of a servo run's trajectory, for scoring only (no controller reads
them): the principal point's path in ψ0, distances to reference polylines, resampling by arc
length. Shared by ``study_experiment_a.py`` and ``compare_methods.py``."""

from __future__ import annotations

import numpy as np

from vismem.sim.camera import pixels_to_plane, project


def pp_true_in_psi0(K: np.ndarray, w_T_c: np.ndarray, w_T_c0: np.ndarray) -> np.ndarray:
    """Ground truth: where each camera's optical axis meets the plane, in ψ0's pixels."""
    pp = K[:2, 2][None]
    X = np.array([pixels_to_plane(K, T, pp)[0] for T in w_T_c])
    uv, _ = project(K, np.linalg.inv(w_T_c0), np.c_[X, np.zeros(len(X))])
    return uv


def length(P: np.ndarray) -> float:
    """Length of the polyline P (n, k), its non-finite rows left out."""
    P = P[np.all(np.isfinite(P), axis=1)]
    return float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1))) if len(P) > 1 else 0.0


def resample(P: np.ndarray, n: int = 400) -> np.ndarray:
    """P resampled at n points equally spaced in arc length."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, P[:, k]) for k in range(P.shape[1])])


def distance_to_polyline(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Distance of each point of P (n, 2) to the polyline Q (m, 2)."""
    a, b = Q[:-1][None], Q[1:][None]
    d = b - a
    t = np.sum((P[:, None] - a) * d, axis=2) / np.maximum(np.sum(d * d, axis=2), 1e-12)
    t = np.clip(t, 0.0, 1.0)
    foot = a + t[..., None] * d
    return np.min(np.linalg.norm(P[:, None] - foot, axis=2), axis=1)


def reference_polylines(path, gt: list[np.ndarray], K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(principal points of the path views, centroids of the sets M_i), in ψ0's pixels."""
    views = pp_true_in_psi0(K, np.array(gt), gt[0])
    cents = [views[0]]
    for i, pair in enumerate(path.pairs):
        uv = path.images[i].points_uv[pair.idx_i]
        X = pixels_to_plane(K, gt[i], uv)
        c, _ = project(K, np.linalg.inv(gt[0]), np.c_[X, np.zeros(len(X))])
        cents.append(c.mean(axis=0))
    cents.append(views[-1])
    return views, np.array(cents)


def mean_distance_pct(P: np.ndarray, Q: np.ndarray) -> float:
    """Mean distance between two 3D trajectories resampled by arc length, % of P's length."""
    return float(100 * np.mean(np.linalg.norm(resample(P) - resample(Q), axis=1)) / length(P))
