"""Exact rendering of the textured plane z = 0 by one homography per frame.

A camera image of a plane is the plane texture warped by the homography
``img_G_tex`` (texture pixels → image pixels). :class:`Renderer` samples the
texture through its inverse with ``cv2.warpPerspective`` (``WARP_INVERSE_MAP``,
bilinear). Against aliasing when the camera is far (one image pixel covering
several texels), the texture is prefiltered by a pyramid (``cv2.pyrDown``
levels, built once): the level is chosen from the local scale of the
homography at the principal point so that one texel of the level covers about
one image pixel, and the two nearest levels are blended by the fractional
level (as trilinear mip-mapping does), so that the image changes continuously
as the camera moves up and down and corners stay put from view to view.
``"supersample"`` renders at ``supersample_factor``× and area-averages (a
slow reference); ``"none"`` samples the full-resolution texture only.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vismem.sim.camera import CameraConfig, img_G_plane
from vismem.sim.scene import Scene

#: fractional levels closer than this to an integer use one level (one warp)
_BLEND_EPS = 0.02


def _local_scale(M: np.ndarray, u: float, v: float) -> float:
    """Largest stretch (texels per image pixel) of the inverse map ``M`` at pixel (u, v)."""
    q = M @ np.array([u, v, 1.0])
    if q[2] <= 0:
        return 1.0
    J = (M[:2, :2] * q[2] - np.outer(q[:2], M[2, :2])) / q[2] ** 2
    return float(np.linalg.svd(J, compute_uv=False)[0])


class Renderer:
    """Renders grey uint8 views of a :class:`~vismem.sim.scene.Scene`.

    Parameters
    ----------
    scene
        The textured plane.
    camera_cfg
        Intrinsics, image size, noise and antialiasing mode.
    seed
        Seed of the renderer's own noise generator, used when ``render`` is given
        no ``rng``.
    """

    def __init__(self, scene: Scene, camera_cfg: CameraConfig, seed: int = 0):
        self.scene = scene
        self.cfg = camera_cfg
        self.K = camera_cfg.K
        self.size = camera_cfg.size
        self.rng = np.random.default_rng(seed)
        self._bg = float(scene.background_grey)
        levels = [np.ascontiguousarray(scene.texture)]
        while min(levels[-1].shape) >= 32:
            levels.append(cv2.pyrDown(levels[-1]))
        self.levels = levels
        # pyrDown centres level-(L+1) pixel i on level-L pixel 2i: x_L = x_0 / 2^L
        self._texL_from_tex0 = [np.diag([0.5**L, 0.5**L, 1.0]) for L in range(len(levels))]
        k = camera_cfg.supersample_factor
        self._K_hr = (
            np.array([[k, 0.0, (k - 1) / 2], [0.0, k, (k - 1) / 2], [0.0, 0.0, 1.0]]) @ self.K
        )
        self._noise = np.empty((self.size[1], self.size[0]), np.int16)

    # -- geometry -------------------------------------------------------------------

    def tex_G_img(self, w_T_c: np.ndarray, K: np.ndarray | None = None) -> np.ndarray:
        """Inverse map: image pixel → level-0 texture pixel. Third coordinate = 1 / depth."""
        K = self.K if K is None else K
        return self.scene.tex_from_world @ np.linalg.inv(img_G_plane(K, w_T_c))

    def mip_level(self, w_T_c: np.ndarray) -> float:
        """The (fractional) pyramid level the pyramid mode uses for this pose."""
        return self._mip_level(self.tex_G_img(w_T_c))

    def _mip_level(self, M: np.ndarray) -> float:
        """:meth:`mip_level` from the inverse map ``M`` = :meth:`tex_G_img` of the pose."""
        cx, cy = self.cfg.principal_point
        rho = _local_scale(M, cx, cy)
        return min(max(math.log2(rho), 0.0), len(self.levels) - 1.0)

    # -- rendering ------------------------------------------------------------------

    def _warp(self, level: int, M0: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        return cv2.warpPerspective(
            self.levels[level],
            self._texL_from_tex0[level] @ M0,
            size,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=self._bg,
        )

    @staticmethod
    def _mask_behind(img: np.ndarray, M0: np.ndarray, bg: float, scale: float = 1.0) -> None:
        """Pixels whose ray misses the plane (1/depth ≤ 0) would sample a mirrored
        texture point: paint them background."""
        h, w = img.shape
        a, b, c = M0[2]
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
        if np.all(corners @ np.array([a, b]) + c > 0):
            return
        u = np.arange(w, dtype=np.float64)
        v = np.arange(h, dtype=np.float64)
        d = a * u[None, :] + b * v[:, None] + c
        img[d <= 0] = np.uint8(round(bg))

    def render(self, w_T_c: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The grey uint8 image (height, width) seen from camera pose ``w_T_c``.

        Sensor noise (``noise_sigma_grey`` > 0) is drawn from ``rng`` (or the
        renderer's own generator): a seed taken from ``rng`` seeds OpenCV's
        thread-local RNG, whose ``randn`` is 4× faster than numpy's.
        """
        w_T_c = np.asarray(w_T_c, float)
        mode = self.cfg.antialias
        if mode == "supersample":
            img = self._render_supersampled(w_T_c)
        else:
            M0 = self.tex_G_img(w_T_c)
            if mode == "none":
                img = self._warp(0, M0, self.size)
            else:
                ell = self._mip_level(M0)  # M0 is tex_G_img(w_T_c): computed once
                L0 = int(math.floor(ell))
                f = ell - L0
                img = self._warp(L0, M0, self.size)
                if f > _BLEND_EPS and len(self.levels) > L0 + 1:
                    img = cv2.addWeighted(img, 1.0 - f, self._warp(L0 + 1, M0, self.size), f, 0.0)
            self._mask_behind(img, M0, self._bg)
        sigma = self.cfg.noise_sigma_grey
        if sigma > 0:
            rng = self.rng if rng is None else rng
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
            cv2.randn(self._noise, 0.0, float(sigma))  # rounded to integers: exact for uint8
            img = cv2.add(img, self._noise, dtype=cv2.CV_8U)
        return img

    def _render_supersampled(self, w_T_c: np.ndarray) -> np.ndarray:
        k = self.cfg.supersample_factor
        w, h = self.size
        M0 = self.tex_G_img(w_T_c, self._K_hr)
        # where the texture is still minified at k× resolution, start from a finer-than-
        # pixel prefiltered level (never coarser than one texel per high-res pixel)
        cx, cy = self.cfg.principal_point
        rho = _local_scale(M0, k * cx + (k - 1) / 2, k * cy + (k - 1) / 2)
        L = min(max(int(math.floor(math.log2(max(rho, 1e-12)))), 0), len(self.levels) - 1)
        big = self._warp(L, M0, (k * w, k * h))
        self._mask_behind(big, M0, self._bg)
        # INTER_AREA with an integer factor averages k×k blocks: output pixel i is the
        # mean of high-res pixels k i … k i + k − 1, centred at k i + (k − 1) / 2 (as _K_hr)
        return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
