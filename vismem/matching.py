"""Robust matching of two images' interest points (paper §II-A, ref. [26]).

Tentative matches come from the descriptors' two nearest neighbours with
Lowe's ratio test (and, for the matchers that need it, a mutual-nearest check);
a robust homography (the scene is a plane) then keeps the inliers. The pair is
*accepted* — an edge of the image graph — when the inliers are enough and the
homography is plausible.

The edge rule. The paper asks for "at least 4 matched points"; but any four
correspondences fit a homography exactly, so a RANSAC homography returns 4
"inliers" for pairs that do not overlap at all. The default therefore asks for
``min_inliers = 15`` and checks the homography: it must preserve orientation,
be far from singular, and map the image's frame to a convex quadrilateral of
plausible area and shape. ``min_inliers: 4`` with ``sanity_check: false`` is
the paper's rule.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import faiss
import numpy as np

from vismem.features import Features
from vismem.geometry import HomographyMethod, estimate_homography
from vismem.options import option


@dataclass(frozen=True)
class MatchConfig:
    """Robust pairwise matching and the edge rule of the image graph."""

    ratio: float = option(
        0.8, doc="Lowe's ratio test: best/second-best descriptor distance below this", min=0, max=1
    )
    mutual: bool | None = option(
        None, doc="keep only mutual nearest neighbours; null = on for orb and paper, off for sift"
    )
    homography_method: HomographyMethod = option(
        "usac_magsac", doc="robust homography estimator: usac_magsac, usac_default, ransac, lmeds"
    )
    ransac_threshold_px: float = option(
        3.0, doc="inlier threshold on the transfer error", unit="px", min=0.1
    )
    confidence: float = option(0.999, doc="robust estimator's confidence", min=0.5, max=1.0)
    max_iters: int = option(5000, doc="robust estimator's maximum iterations", min=10)
    min_inliers: int = option(
        15, doc="an edge needs at least this many inliers (the paper's rule is 4)", min=4
    )
    sanity_check: bool = option(
        True, doc="reject implausible homographies (orientation, singularity, corner distortion)"
    )
    min_singular_ratio: float = option(
        0.1, doc="smallest/largest singular value of the homography's local affine part", min=0
    )
    max_area_ratio: float = option(
        16.0, doc="largest area ratio between an image's frame and its transfer", min=1
    )


@dataclass
class PairMatch:
    """The outcome of matching image b against image a."""

    #: (3, 3) pixel homography mapping points of b into a, or None
    a_G_b: np.ndarray | None
    #: (M, 2) int64 inlier correspondences [index in a, index in b]
    inliers_idx: np.ndarray
    #: number of tentative (descriptor) matches
    tentative: int
    #: True when the pair passes the edge rule
    accepted: bool
    #: "accepted", or why not
    reason: str
    #: wall time of matching and verification
    seconds: float = 0.0

    @property
    def inliers(self) -> int:
        return int(self.inliers_idx.shape[0])


def _mutual_default(fa: Features) -> bool:
    return fa.kind in ("orb", "paper") or fa.is_binary


def _knn(query: np.ndarray, base: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k nearest neighbours: distances (L2, or Hamming for uint8 bits) and indices."""
    if query.dtype == np.uint8:
        idx = faiss.IndexBinaryFlat(base.shape[1] * 8)
        idx.add(np.ascontiguousarray(base))
        D, I = idx.search(np.ascontiguousarray(query), k)
        return D.astype(np.float32), I
    D, I = faiss.knn(
        np.ascontiguousarray(query, np.float32), np.ascontiguousarray(base, np.float32), k
    )
    return np.sqrt(np.maximum(D, 0)), I


def match_descriptors(fa: Features, fb: Features, cfg: MatchConfig | None = None) -> np.ndarray:
    """Tentative matches (M, 2) [index in a, index in b], sorted by index in a.

    Each point of a takes its nearest neighbour in b if it passes the ratio test
    (and the mutual check when enabled).
    """
    cfg = cfg or MatchConfig()
    na, nb = len(fa), len(fb)
    if na == 0 or nb == 0:
        return np.zeros((0, 2), np.int64)
    if fa.descriptors.shape[1] != fb.descriptors.shape[1]:
        raise ValueError("descriptors of different dimensions cannot be matched")
    k = 2 if nb >= 2 else 1
    D, I = _knn(fa.descriptors, fb.descriptors, k)
    ia = np.arange(na)
    keep = I[:, 0] >= 0
    if k == 2:
        keep &= D[:, 0] < cfg.ratio * D[:, 1]
    mutual = _mutual_default(fa) if cfg.mutual is None else cfg.mutual
    if mutual:
        _, Ib = _knn(fb.descriptors, fa.descriptors, 1)
        keep &= Ib[np.clip(I[:, 0], 0, nb - 1), 0] == ia
    return np.stack([ia[keep], I[keep, 0]], axis=1).astype(np.int64)


def _corners(size: tuple[int, int]) -> np.ndarray:
    w, h = size
    return np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)


def _transfer(G: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.c_[uv, np.ones(len(uv))] @ G.T
    return p[:, :2] / p[:, 2:3], p[:, 2]


def _quad_ok(G: np.ndarray, size: tuple[int, int], cfg: MatchConfig) -> str:
    """'' when G maps the frame of ``size`` to a plausible quadrilateral, else why not."""
    c = _corners(size)
    q, w = _transfer(G, c)
    if np.any(w <= 0):
        return "a corner of the image maps behind the camera"
    e = np.roll(q, -1, axis=0) - q
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    if np.any(cross <= 0):
        return "the image frame maps to a non-convex or mirrored quadrilateral"
    area = 0.5 * np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1])
    ratio = area / float(size[0] * size[1])
    if not (1.0 / cfg.max_area_ratio <= ratio <= cfg.max_area_ratio):
        return f"the image frame's area changes by a factor {ratio:.3g}"
    return ""


def check_homography(
    a_G_b: np.ndarray, size_a: tuple[int, int], size_b: tuple[int, int], cfg: MatchConfig
) -> str:
    """'' when ``a_G_b`` is a plausible homography between the two images, else why not."""
    G = np.asarray(a_G_b, np.float64)
    if not np.all(np.isfinite(G)) or abs(np.linalg.det(G)) < 1e-12:
        return "singular homography"
    # local affine part at b's centre: the Jacobian of the transfer
    cu, cv_ = size_b[0] / 2.0, size_b[1] / 2.0
    p = G @ np.array([cu, cv_, 1.0])
    if p[2] <= 0:
        return "the image centre maps behind the camera"
    A = (G[:2, :2] - np.outer(p[:2] / p[2], G[2, :2])) / p[2]
    if np.linalg.det(A) <= 0:
        return "the homography reverses orientation"
    s = np.linalg.svd(A, compute_uv=False)
    if s[1] < cfg.min_singular_ratio * s[0]:
        return f"near-singular homography (singular value ratio {s[1] / s[0]:.3g})"
    why = _quad_ok(G, size_b, cfg)
    if why:
        return why
    why = _quad_ok(np.linalg.inv(G), size_a, cfg)
    return why + " (inverse)" if why else ""


def match_pair(
    fa: Features,
    fb: Features,
    size_a: tuple[int, int],
    size_b: tuple[int, int],
    cfg: MatchConfig | None = None,
    seed: int = 0,
    exclude: tuple[np.ndarray, ...] = (),
) -> PairMatch:
    """Match b against a and verify with a robust homography ``a_G_b`` (b → a).

    ``size_a``/``size_b`` are (width, height). Deterministic given ``seed``.
    ``exclude``: homographies already rejected for this pair (repeated content); the
    tentative matches they explain (within 3× the inlier threshold) are left out, so that
    the fit finds the pair's other relation if it has one.
    """
    cfg = cfg or MatchConfig()
    t0 = time.perf_counter()
    empty = np.zeros((0, 2), np.int64)

    def out(G, inl, tent, reason):
        ok = reason == "accepted"
        return PairMatch(G, inl, tent, ok, reason, time.perf_counter() - t0)

    idx = match_descriptors(fa, fb, cfg)
    for G_out in exclude:
        err = np.linalg.norm(
            _transfer(G_out, fb.keypoints_uv[idx[:, 1]])[0] - fa.keypoints_uv[idx[:, 0]], axis=1
        )
        idx = idx[~(err < 3.0 * cfg.ransac_threshold_px)]
    tentative = int(idx.shape[0])
    need = max(4, cfg.min_inliers)
    if tentative < need:
        return out(None, empty, tentative, f"too few tentative matches ({tentative} < {need})")
    uv_a = fa.keypoints_uv[idx[:, 0]].astype(np.float64)
    uv_b = fb.keypoints_uv[idx[:, 1]].astype(np.float64)
    G, mask = estimate_homography(
        uv_a,
        uv_b,
        method=cfg.homography_method,
        threshold_px=cfg.ransac_threshold_px,
        confidence=cfg.confidence,
        max_iters=cfg.max_iters,
        seed=seed,
    )
    if G is None:
        return out(None, empty, tentative, "no homography found")
    inl = idx[np.asarray(mask, bool).reshape(-1)]
    if inl.shape[0] < cfg.min_inliers:
        return out(G, inl, tentative, f"too few inliers ({inl.shape[0]} < {cfg.min_inliers})")
    if cfg.sanity_check:
        why = check_homography(G, size_a, size_b, cfg)
        if why:
            return out(G, inl, tentative, why)
    return out(G, inl, tentative, "accepted")
