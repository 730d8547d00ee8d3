"""The image path ψ0 … ψN in memory: what plan-path writes and the controller reads.

The controller needs nothing else besides its config: the path images, their
intrinsics, the points of each image with their 3D-point identities, and for
each consecutive pair the matching set M_i and the homography ``i_H_{i+1}``.
No ground truth lives here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PathImage:
    """One image ψ_i of the path with its point set I_i."""

    name: str
    #: (h, w) uint8 grey pixels
    image: np.ndarray
    #: (3, 3) intrinsics
    K: np.ndarray
    #: (n_i, 2) pixel positions of the points of I_i (those in M_{i-1} or M_i)
    points_uv: np.ndarray
    #: (n_i,) int64 identity j of the 3D point P_j behind each point; equal ids in
    #: two path images are the same scene point
    point_ids: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass
class PathPair:
    """The matching set M_i between ψ_i and ψ_{i+1} and their homography."""

    #: (M,) indices into ``images[i].points_uv``
    idx_i: np.ndarray
    #: (M,) indices into ``images[i+1].points_uv``; same point ids as ``idx_i``
    idx_ip1: np.ndarray
    #: (3, 3) pixel homography mapping points of ψ_{i+1} into ψ_i
    i_G_ip1: np.ndarray
    #: (3, 3) Euclidean homography K_i⁻¹ G K_{i+1}
    i_H_ip1: np.ndarray
    #: RMS transfer error of the inliers under ``i_G_ip1``, pixels
    reprojection_error_px: float = 0.0


@dataclass
class ImagePath:
    """ψ0 (initial) … ψN (desired) with N matching sets."""

    images: list[PathImage]
    pairs: list[PathPair]
    meta: dict = field(default_factory=dict)

    @property
    def N(self) -> int:
        """Index of the desired image ψN."""
        return len(self.images) - 1

    def i_H_k(self, i: int, k: int) -> np.ndarray:
        """Euclidean homography mapping points of ψ_k into ψ_i (paper eq. 2), i ≤ k."""
        H = np.eye(3)
        for l in range(i, k):
            H = H @ self.pairs[l].i_H_ip1
        return H / H[2, 2]

    def i_G_k(self, i: int, k: int) -> np.ndarray:
        """Pixel homography mapping points of ψ_k into ψ_i, i ≤ k."""
        G = self.images[i].K @ self.i_H_k(i, k) @ np.linalg.inv(self.images[k].K)
        return G / G[2, 2]
