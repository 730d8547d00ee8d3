"""plan-path's check of the path it is about to write (issue 14).

A false edge that survived build-graph's checks still shows once the path is laid out: the
homography composed along the path between two non-consecutive images that overlap
disagrees with what those two images say directly: their own matches (or the request
images' links) land elsewhere, or they do not match at all although both have plenty of
interest points where the path says they overlap. :func:`inconsistent_edge` tests every
such pair and names the path edge the evidence blames: the one covered by the most
inconsistent spans net of consistent ones (ties: the weaker edge, fewer inliers).
plan-path removes it and plans again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vismem.geometry import apply_homography
from vismem.path import ImagePath
from vismem.sim.camera import clip_convex, polygon_area


class _Unknown:
    def __repr__(self) -> str:
        return "UNKNOWN"


#: what ``correspondences`` returns for two images that match only through repeated content
#: (build-graph's checks refuted their relation): no evidence for or against the path
UNKNOWN = _Unknown()


@dataclass
class Span:
    """One tested pair of non-consecutive path images a < b."""

    a: int
    b: int
    #: median distance (px) in ψa between direct correspondences and the composed prediction
    error_px: float
    points: int
    consistent: bool


@dataclass
class PathVerdict:
    spans: list[Span] = field(default_factory=list)
    #: index k of the path edge (ψk, ψk+1) to remove, or None when the path is consistent
    blamed: int | None = None


def predicted_overlap(path: ImagePath, a: int, b: int) -> np.ndarray:
    """The part of ψa's frame that ψb's frame covers through the composed homography: a
    convex polygon in ψa's pixels (empty when they do not overlap)."""
    wa, ha = path.images[a].size
    wb, hb = path.images[b].size
    G = path.i_G_k(a, b)
    c = np.array([[0, 0, 1], [wb, 0, 1], [wb, hb, 1], [0, hb, 1]], float) @ G.T
    if np.any(c[:, 2] <= 0):
        return np.zeros((0, 2))
    quad = c[:, :2] / c[:, 2:3]
    frame = np.array([[0, 0], [wa, 0], [wa, ha], [0, ha]], float)
    return clip_convex(quad, frame)


def _inside_convex(poly: np.ndarray, uv: np.ndarray) -> np.ndarray:
    from matplotlib.path import Path as MplPath

    if len(poly) < 3 or len(uv) == 0:
        return np.zeros(len(uv), bool)
    return MplPath(poly).contains_points(uv)


def inconsistent_edge(
    path: ImagePath,
    correspondences,
    *,
    error_px: float,
    min_overlap: float,
    keypoints=None,
    min_keypoints: int = 150,
    min_points: int = 8,
) -> PathVerdict:
    """Test the path's non-consecutive overlapping pairs and blame one edge, if any.

    ``correspondences(a, b)`` returns (uv_a, uv_b), matched pixels of ψa and ψb from the
    images themselves, None when they do not match, or :data:`UNKNOWN` when they match only
    through repeated content (the span is not tested). ``keypoints(k)``: every interest
    point of ψk; with it, two images that do not match although each has ``min_keypoints``
    in the overlap the path predicts are an inconsistent span (error ∞).
    """
    out = PathVerdict()
    n = len(path.images)
    for a in range(n):
        for b in range(a + 2, n):
            poly = predicted_overlap(path, a, b)
            wa, ha = path.images[a].size
            if len(poly) < 3 or polygon_area(poly) < min_overlap * wa * ha:
                continue
            corr = correspondences(a, b)
            if corr is UNKNOWN:
                continue
            if corr is None and keypoints is not None:
                in_a = _inside_convex(poly, keypoints(a)).sum()
                in_b = _inside_convex(poly, apply_homography(path.i_G_k(a, b), keypoints(b))).sum()
                if min(in_a, in_b) >= min_keypoints:
                    out.spans.append(Span(a, b, float("inf"), 0, False))
                continue
            if corr is None or len(corr[0]) < min_points:
                continue
            uv_a, uv_b = corr
            err = float(
                np.median(np.linalg.norm(apply_homography(path.i_G_k(a, b), uv_b) - uv_a, axis=1))
            )
            out.spans.append(Span(a, b, err, len(uv_a), err <= error_px))
    if all(s.consistent for s in out.spans):
        return out
    score = np.zeros(n - 1)
    for s in out.spans:
        score[s.a : s.b] += -1.0 if s.consistent else 1.0
    covered = np.zeros(n - 1, bool)
    for s in out.spans:
        if not s.consistent:
            covered[s.a : s.b] = True
    inliers = np.array([len(p.idx_i) for p in path.pairs], float)
    order = sorted(np.flatnonzero(covered), key=lambda k: (-score[k], inliers[k], k))
    out.blamed = int(order[0])
    return out
