"""Pinhole camera of the simulator, poses above the plane and ground-truth geometry.

Pixel convention: pixel (u, v) = (0, 0) is the *centre* of the top-left pixel
(OpenCV's), so the image spans u ∈ [−0.5, width − 0.5] and its centre is at
((width − 1) / 2, (height − 1) / 2): that is the default principal point
("image centre − 0.5").

The functions here (footprints, overlaps, true homographies) use simulator
ground truth: they are for tests, base capture and scoring, never for the
controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from vismem.errors import BadInput
from vismem.geometry import pose_inv
from vismem.options import option

Antialias = Literal["pyramid", "supersample", "none"]


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics, image size, sensor noise and rendering quality of the simulated camera."""

    width: int = option(640, doc="image width", unit="px", min=8)
    height: int = option(480, doc="image height", unit="px", min=8)
    fx: float = option(600.0, doc="horizontal focal length", unit="px", min=1.0)
    fy: float = option(600.0, doc="vertical focal length", unit="px", min=1.0)
    cx: float | None = option(
        None, doc="principal point u; null = image centre (width - 1) / 2", unit="px"
    )
    cy: float | None = option(
        None, doc="principal point v; null = image centre (height - 1) / 2", unit="px"
    )
    noise_sigma_grey: float = option(
        0.0, doc="std of the Gaussian sensor noise added to each pixel", unit="grey level", min=0.0
    )
    antialias: Antialias = option(
        "pyramid",
        doc="texture prefilter: pyramid (fast, blended mip levels), supersample "
        "(slow reference), none (aliases when far)",
    )
    supersample_factor: int = option(
        3, doc="render scale of the supersample mode before area downsampling", min=2, max=8
    )

    @property
    def principal_point(self) -> tuple[float, float]:
        cx = (self.width - 1) / 2.0 if self.cx is None else float(self.cx)
        cy = (self.height - 1) / 2.0 if self.cy is None else float(self.cy)
        return cx, cy

    @property
    def K(self) -> np.ndarray:
        """The 3×3 intrinsic matrix."""
        cx, cy = self.principal_point
        return np.array([[self.fx, 0.0, cx], [0.0, self.fy, cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height


def K(cfg: CameraConfig) -> np.ndarray:
    """The 3×3 intrinsic matrix of ``cfg``."""
    return cfg.K


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    W = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * W + (1.0 - math.cos(angle)) * W @ W


def look_down_pose(
    xyz, yaw_deg: float = 0.0, tilt_deg: float = 0.0, tilt_azimuth_deg: float = 0.0
) -> np.ndarray:
    """The pose ``w_T_c`` of a camera at ``xyz`` looking down at the plane z = 0.

    With yaw 0 and tilt 0 the optical axis (camera z) is world −z, the image x
    axis is world +x and the image y axis world −y (the image shows the plane
    as seen from above, x to the right, y up). ``yaw_deg`` turns the camera
    about the vertical: its x axis becomes (cos yaw, sin yaw, 0) in the world.
    ``tilt_deg`` then rotates the camera about its centre, about the horizontal
    world axis (sin az, −cos az, 0), so that the optical axis moves from
    straight down towards the world direction of azimuth ``tilt_azimuth_deg``
    (measured from world +x, counter-clockwise; independent of yaw):
    optical axis = (sin tilt cos az, sin tilt sin az, −cos tilt).
    """
    yaw, tilt, az = (math.radians(a) for a in (yaw_deg, tilt_deg, tilt_azimuth_deg))
    R0 = np.diag([1.0, -1.0, -1.0])
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R = Rz @ R0
    if tilt != 0.0:
        R = _axis_angle(np.array([math.sin(az), -math.cos(az), 0.0]), tilt) @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(xyz, float)
    return T


def project(K: np.ndarray, c_T_w: np.ndarray, X_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points (N, 3): pixels ``uv`` (N, 2) and depths (N,)."""
    X_w = np.atleast_2d(np.asarray(X_w, float))
    X_c = X_w @ c_T_w[:3, :3].T + c_T_w[:3, 3]
    depth = X_c[:, 2]
    p = X_c @ np.asarray(K, float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = p[:, :2] / p[:, 2:3]
    return uv, depth


def img_G_plane(K: np.ndarray, w_T_c: np.ndarray) -> np.ndarray:
    """Pixel homography from plane coordinates (x, y, 1) of z = 0 to image pixels."""
    c_T_w = pose_inv(w_T_c)
    return np.asarray(K, float) @ c_T_w[:3][:, [0, 1, 3]]


def pixels_to_plane(K: np.ndarray, w_T_c: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """World (x, y) on z = 0 seen at pixels ``uv`` (N, 2); NaN where the ray misses the plane."""
    uv = np.atleast_2d(np.asarray(uv, float))
    R, t = w_T_c[:3, :3], w_T_c[:3, 3]
    rays = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(np.asarray(K, float)).T @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = -t[2] / rays[:, 2]
    xy = t[:2] + lam[:, None] * rays[:, :2]
    xy[~(lam > 0)] = np.nan
    return xy


def plane_footprint(K: np.ndarray, w_T_c: np.ndarray, width: int, height: int) -> np.ndarray:
    """The image border (pixel edges) seen on z = 0: (4, 2) world metres, in image order
    top-left, top-right, bottom-right, bottom-left.

    Raises :class:`BadInput` if a border ray does not meet the plane in front of the camera.
    """
    corners = np.array(
        [[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]]
    )
    xy = pixels_to_plane(K, w_T_c, corners)
    if np.isnan(xy).any():
        raise BadInput(
            "camera pose: the image border does not meet the plane z = 0 in front of the "
            f"camera (camera at {np.round(w_T_c[:3, 3], 4).tolist()}); the footprint is unbounded."
        )
    return xy


def polygon_area(P: np.ndarray) -> float:
    """Area of a simple polygon (N, 2) (shoelace), always ≥ 0."""
    if len(P) < 3:
        return 0.0
    x, y = P[:, 0], P[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _ccw(P: np.ndarray) -> np.ndarray:
    x, y = P[:, 0], P[:, 1]
    signed = float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return P if signed >= 0 else P[::-1]


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Intersection of two convex polygons (Sutherland–Hodgman); (M, 2), maybe empty."""
    out = [np.asarray(p, float) for p in _ccw(np.asarray(subject, float))]
    C = _ccw(np.asarray(clip, float))
    for i in range(len(C)):
        a, b = C[i], C[(i + 1) % len(C)]
        e = b - a
        inp, out = out, []
        if not inp:
            break

        def side(p, a=a, e=e):
            return e[0] * (p[1] - a[1]) - e[1] * (p[0] - a[0])

        for j in range(len(inp)):
            p, q = inp[j], inp[(j + 1) % len(inp)]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                out.append(p + (q - p) * (sp / (sp - sq)))
    return np.array(out).reshape(-1, 2)


def covered_area(P: np.ndarray, polygons: list[np.ndarray]) -> float:
    """Area of the convex polygon ``P`` covered by the union of the convex ``polygons``
    (a scene's photos, say): the areas of ``P ∩ photo`` by inclusion–exclusion, so that
    photos that overlap are not counted twice."""

    def union(poly: np.ndarray, start: int, sign: float) -> float:
        total = 0.0
        for j in range(start, len(polygons)):
            c = clip_convex(poly, polygons[j])
            if len(c) >= 3 and (a := polygon_area(c)) > 0.0:
                total += sign * a + union(c, j + 1, -sign)
        return total

    P = np.asarray(P, float)
    return float(union(P, 0, 1.0)) if len(P) >= 3 else 0.0


def view_overlap(
    K: np.ndarray,
    w_T_a: np.ndarray,
    size_a: tuple[int, int],
    w_T_b: np.ndarray,
    size_b: tuple[int, int],
    K_b: np.ndarray | None = None,
) -> float:
    """Ground-truth overlap of two views of z = 0: area(footprint a ∩ footprint b) divided
    by the smaller footprint's area, in [0, 1]. ``size`` is (width, height); ``K_b``
    defaults to ``K``."""
    Fa = plane_footprint(K, w_T_a, *size_a)
    Fb = plane_footprint(K if K_b is None else K_b, w_T_b, *size_b)
    inter = polygon_area(clip_convex(Fa, Fb))
    return min(1.0, inter / max(min(polygon_area(Fa), polygon_area(Fb)), 1e-300))


def plane_homography(
    K_a: np.ndarray, w_T_a: np.ndarray, K_b: np.ndarray, w_T_b: np.ndarray
) -> np.ndarray:
    """The true pixel homography ``a_G_b`` of the plane z = 0 (maps pixels of view b
    into view a), normalised so that ``G[2, 2] = 1`` where possible. Ground truth only."""
    G = img_G_plane(K_a, w_T_a) @ np.linalg.inv(img_G_plane(K_b, w_T_b))
    return G / G[2, 2] if abs(G[2, 2]) > 1e-12 else G
