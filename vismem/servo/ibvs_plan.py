"""The planned motion of ``ibvs-sequential`` (the paper's reference [18]) between path images.

Offline, each ``i_H_{i+1}`` of the path is decomposed into ``(i_R_{i+1}, i_t_{i+1}/d, n)``;
segment i is the camera frame F_s moving from ψi (σ = 0) to ψ{i+1} (σ = 1) by geodesic
rotation ``i_R_s = exp(σ θu)`` and a straight scaled translation ``i_t_s/d = σ t/d``
(:func:`vismem.geometry.interpolate_pose_scaled`), over a duration set by the motion's
size and the configured speeds, with σ(τ) a smooth step (zero speed at both ends) or
linear profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vismem.geometry import (
    decompose_homography,
    interpolate_pose_scaled,
    pixel_to_normalised,
    theta_u,
)
from vismem.path import ImagePath

#: rotations within this of a half turn may be planned either way round (rad)
HALF_TURN_TIE_RAD = math.radians(1.0)


@dataclass(frozen=True)
class Segment:
    """The planned motion from ψi (σ = 0) to ψ{i+1} (σ = 1), from ``i_H_{i+1}`` alone."""

    R: np.ndarray  #: i_R_{i+1}
    t_over_d: np.ndarray  #: i_t_{i+1} / d_{i+1}
    n: np.ndarray  #: n_{i+1}, plane normal in ψ{i+1}'s frame
    theta_u: np.ndarray  #: θu of i_R_{i+1}
    duration_s: float

    def frame(self, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """The planned frame F_s: ``(i_R_s, i_t_s / d)``."""
        return interpolate_pose_scaled(self.theta_u, self.t_over_d, sigma)

    def s_H_b(self, sigma: float) -> np.ndarray:
        """Euclidean homography from ψ{i+1} into the planned frame F_s."""
        R_s, t_s = self.frame(sigma)
        sRb = R_s.T @ self.R
        stb = R_s.T @ (self.t_over_d - t_s)
        return sRb + np.outer(stb, self.n)

    def rho(self, sigma: float, xy_s: np.ndarray) -> np.ndarray:
        """ρ = Z / d_{i+1} of points seen at ``xy_s`` in the planned frame F_s (eq. 1)."""
        R_s, t_s = self.frame(sigma)
        sRb = R_s.T @ self.R
        n_s = sRb @ self.n
        stb = R_s.T @ (self.t_over_d - t_s)
        return (1.0 + float(n_s @ stb)) / (xy_s @ n_s[:2] + n_s[2])

    def twist(self, sigma: float, sigma_dot: float) -> np.ndarray:
        """Scaled body twist (v/d, ω) of F_s for dσ/dτ = ``sigma_dot``."""
        R_s, _ = self.frame(sigma)
        return sigma_dot * np.r_[R_s.T @ self.t_over_d, self.theta_u]


def plan_segments(
    path: ImagePath,
    d_hat_m: float,
    linear_speed_mps: float,
    angular_speed_deg_s: float,
    min_duration_s: float,
    normal_hint=(0.0, 0.0, 1.0),
) -> list[Segment]:
    """The planned segments of ``ibvs-sequential`` (the paper's reference [18]).

    Each ``i_H_{i+1}`` is decomposed (visibility test on the points of M_i in
    both images, normal nearest the hint); the duration is the longest of the
    translation ``|t/d| d̂`` at ``linear_speed_mps``, the rotation angle at
    ``angular_speed_deg_s`` and ``min_duration_s``. A rotation of (within 1° of) a half
    turn is planned the way round that unwinds the turn about the optical axis planned
    so far: past a view rotated by 180° the camera turns back rather than on, since a
    UR5's wrist has a range of ±2π.
    """
    segs = []
    w = math.radians(angular_speed_deg_s)
    turned = 0.0  # planned turn about the optical axis so far, rad
    for i, pr in enumerate(path.pairs):
        a, b = path.images[i], path.images[i + 1]
        xy_a = pixel_to_normalised(a.K, a.points_uv[np.asarray(pr.idx_i, np.int64)])
        xy_b = pixel_to_normalised(b.K, b.points_uv[np.asarray(pr.idx_ip1, np.int64)])
        dec = decompose_homography(pr.i_H_ip1, xy_b, normal_hint, xy_a)
        tu = theta_u(dec.R)
        theta = float(np.linalg.norm(tu))
        if theta > math.pi - HALF_TURN_TIE_RAD:
            # a half turn can go either way round (exactly so for experiment B's images):
            # take the way that unwinds the turns planned so far, so that a wrist with a
            # limited range (UR5: ±2π) does not wind up over the path
            other = tu * (1.0 - 2.0 * math.pi / theta)
            if abs(turned + other[2]) < abs(turned + tu[2]):
                tu = other
        turned += float(tu[2])
        T = max(
            float(np.linalg.norm(dec.t_over_d)) * d_hat_m / linear_speed_mps,
            float(np.linalg.norm(tu)) / w,
            min_duration_s,
        )
        segs.append(Segment(dec.R, np.asarray(dec.t_over_d, float), dec.n, tu, T))
    return segs


def profile(kind: str, x: float) -> tuple[float, float]:
    """σ and dσ/dx of the time law on x = τ / T ∈ [0, 1]."""
    x = min(max(x, 0.0), 1.0)
    if kind == "linear":
        return x, 1.0 if x < 1.0 else 0.0
    return x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x)
