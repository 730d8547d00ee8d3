"""Rigid motions and homographies, in the paper's notation.

Conventions (DESIGN.md §2): a pose ``a_T_b`` (4×4) maps coordinates of frame b
into frame a; ``t_H_i`` maps points of image i into image t, so
``t_H_k = t_H_i @ i_H_k``; ``G`` is a pixel homography and ``H = K⁻¹ G K`` the
Euclidean one; the plane is ``n_bᵀ X_b = d_b`` in frame b.
"""

from __future__ import annotations

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """The 3×3 matrix [w]× such that [w]× v = w × v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([w]×) (Rodrigues)."""
    theta = float(np.linalg.norm(w))
    W = skew(w)
    if theta < 1e-9:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + np.sin(theta) / theta * W + (1.0 - np.cos(theta)) / theta**2 * W @ W


def twist_exp(xi: np.ndarray) -> np.ndarray:
    """The 4×4 rigid motion exp(ξ^) of a twist ξ = (v, ω).

    For a camera moving with the constant twist ξ expressed in its own frame
    for a time dt, ``w_T_c(t + dt) = w_T_c(t) @ twist_exp(dt * ξ)``.
    """
    v, w = np.asarray(xi[:3], float), np.asarray(xi[3:], float)
    theta = float(np.linalg.norm(w))
    W = skew(w)
    if theta < 1e-9:
        V = np.eye(3) + 0.5 * W + W @ W / 6.0
    else:
        V = (
            np.eye(3)
            + (1.0 - np.cos(theta)) / theta**2 * W
            + (theta - np.sin(theta)) / theta**3 * W @ W
        )
    T = np.eye(4)
    T[:3, :3] = so3_exp(w)
    T[:3, 3] = V @ v
    return T


def pose_inv(a_T_b: np.ndarray) -> np.ndarray:
    """``b_T_a`` from ``a_T_b``, without a general matrix inverse."""
    R, t = a_T_b[:3, :3], a_T_b[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out
