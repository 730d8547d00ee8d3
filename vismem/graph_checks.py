"""Checks of the image graph as a whole against false edges from repeated content (issue 14).

Each pairwise verification (:mod:`vismem.matching`) is right to accept what it sees: two
views of one photo laid twice on the plane match as well as two views of one place. Two
cues, applied by build-graph after every pair is verified, tell them apart:

1. **Conflicting observations** (:func:`overlap_agreement`). Image j is warped into image
   i through the edge's homography and the *whole* overlap compared, not only the inliers:
   the repeated photo agrees, what lies around it in each view does not. The comparison is
   window by window on a blurred pair, by zero-mean normalised cross-correlation (ZNCC),
   which ignores gain and offset; the blur absorbs a misregistration of a pixel or two.
   Only windows textured in at least one view count. The inlier region (the convex hull of
   the inliers in image i) gives the reference: an edge is rejected when the fraction of
   windows that disagree outside it exceeds the fraction inside it by ``conflict_margin``.
   The pair is then fitted again on the matches the rejected homography does not explain:
   two views of one place that also see a repeated photo have their true relation too.
2. **Loop consistency** (:func:`loop_consistency`), for what the first cannot see (bare
   surroundings): cycles of three or four accepted edges, whose composed homography is
   checked on each edge's own inliers that every image of the cycle sees; a consistent
   test counts for each edge of the cycle, an inconsistent one against each edge whose
   inlier hull its points crossed (elsewhere an edge is only extrapolated). The relations the
   first check refuted count too: two accepted edges i – k – j whose composition
   reproduces a refuted relation of (i, j) form an inconsistent "cycle" — false edges
   from repeated content that agree with each other (short cycles see only their
   cluster) betray themselves when composed with a true edge into a relation the images
   already showed false. An edge is rejected only with strong evidence: at least
   ``loop_min_cycles`` inconsistent cycles, each of whose other edges is itself
   confirmed by a consistent cycle that does not pass through the edge, and at least
   ``loop_ratio`` times as many of them as its consistent cycles; the worst such edge
   first, then the evidence recounted without it.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from vismem.graph_loops import _Edge, loop_consistency
from vismem.options import option
from vismem.progress import progress

REASON_CONFLICTING = "conflicting observations"
REASON_LOOPS = "inconsistent loops"


@dataclass(frozen=True)
class GraphChecksConfig:
    """build-graph's checks of accepted edges against repeated content (false edges)."""

    conflicting: bool = option(
        True, doc="reject edges whose whole overlap disagrees beyond what their inliers show"
    )
    conflict_blur_sigma_px: float = option(
        2.0, doc="Gaussian blur of both images before comparing (absorbs misregistration)",
        unit="px", min=0.0,
    )  # fmt: skip
    conflict_window_px: int = option(
        16, doc="side of the compared windows (also their spacing)", unit="px", min=4
    )
    conflict_texture_grey: float = option(
        4.0, doc="a window counts when its grey-level spread (after blur) reaches this in "
        "either image", unit="grey level", min=0.0,
    )  # fmt: skip
    conflict_ncc_min: float = option(
        0.6, doc="a window agrees when the two images' ZNCC reaches this", min=-1.0, max=1.0
    )
    conflict_min_windows: int = option(
        12, doc="textured windows needed outside (and inside) the inlier region for a verdict",
        min=1,
    )  # fmt: skip
    conflict_margin: float = option(
        0.2, doc="reject when the fraction of disagreeing windows outside the inlier region "
        "exceeds the fraction inside it by more than this", min=0.0, max=1.0,
    )  # fmt: skip
    conflict_alpha: float = option(
        0.01, doc="with fewer windows outside than conflict_min_windows, reject only when the "
        "outside disagrees more than the inside at this significance (one-sided Fisher exact "
        "test on the two regions' window counts); 0: no verdict on so few windows",
        min=0.0, max=1.0,
    )  # fmt: skip
    conflict_prior_disagreement: float = option(
        0.3, doc="the reference disagreement when the inlier region has too few windows to "
        "measure its own", min=0.0, max=1.0,
    )  # fmt: skip
    conflict_retries: int = option(
        2, doc="after a rejection, fits of the pair's other matches tried (its true relation "
        "may hide behind the repeated one)", min=0,
    )  # fmt: skip
    loops: bool = option(True, doc="reject edges contradicted by loops of confirmed edges")
    loop_max_length: int = option(4, doc="longest cycle tested (3: triangles only)", min=3, max=4)
    loop_error_px: float = option(
        8.0, doc="a cycle is consistent when its composed homography moves the edge's inliers "
        "by at most this (median)", unit="px", min=0.1,
    )  # fmt: skip
    loop_min_points: int = option(
        6, doc="inliers of the edge seen by every image of a cycle, needed to test it", min=4
    )
    loop_min_cycles: int = option(
        2, doc="inconsistent cycles of confirmed edges needed to reject an edge", min=1
    )
    loop_ratio: float = option(
        0.5, doc="... and be at least this times the edge's consistent cycles", min=0.0
    )
    loop_max_cycles: int = option(64, doc="cycles tested per edge (the lightest first)", min=1)

    def rule_text(self) -> str:
        parts = []
        if self.conflicting:
            parts.append(
                f"conflicting observations: image j warped into i by the edge's homography, "
                f"{self.conflict_window_px}-px windows of the blurred pair "
                f"(sigma {self.conflict_blur_sigma_px:g} px) textured in either image "
                f"(spread >= {self.conflict_texture_grey:g}) agree when ZNCC >= "
                f"{self.conflict_ncc_min:g}; rejected when, with >= {self.conflict_min_windows} "
                f"windows outside the inliers' hull, the fraction of them that disagree exceeds "
                f"the fraction inside it (or {self.conflict_prior_disagreement:g} when fewer "
                f"than {self.conflict_min_windows} inside) by more than "
                f"{self.conflict_margin:g}; with fewer outside, when it exceeds the inside's "
                f"by more than that at significance {self.conflict_alpha:g} (one-sided Fisher "
                "exact test); "
                f"then up to {self.conflict_retries} fits of the matches the rejected "
                "homographies do not explain"
            )
        if self.loops:
            parts.append(
                f"loop consistency: cycles of 3 to {self.loop_max_length} edges, consistent "
                f"when the composed homography moves the inliers of each edge seen by every "
                f"image of the cycle by <= {self.loop_error_px:g} px (median), counted for "
                "each of its edges (inconsistent: each whose inlier hull the points crossed); "
                "two edges composing to a relation the conflicting check "
                f"refuted (within {self.loop_error_px:g} px on its inliers) an inconsistent "
                f"cycle; rejected with >= {self.loop_min_cycles} "
                f"inconsistent cycles whose other edges are each confirmed by a consistent "
                f"cycle avoiding the edge, >= {self.loop_ratio:g} x its consistent cycles "
                "(worst edge first, then recounted)"
            )
        return "; ".join(parts) if parts else "none"


# --- 1. conflicting observations ---------------------------------------------------------------


@dataclass
class Agreement:
    """Window agreement of one pair: inside and outside the inlier region."""

    inside: float
    outside: float
    n_inside: int
    n_outside: int

    def conflicting(self, cfg: GraphChecksConfig) -> bool:
        if self.n_outside < cfg.conflict_min_windows:
            return self._significant(cfg)
        # the inlier region's own disagreement (misregistration, blur, noise) is the
        # reference; a region too small to measure it gets the configured prior instead
        if self.n_inside >= cfg.conflict_min_windows:
            reference = 1.0 - self.inside
        else:
            reference = cfg.conflict_prior_disagreement
        return bool((1.0 - self.outside) - reference > cfg.conflict_margin)

    def _significant(self, cfg: GraphChecksConfig) -> bool:
        """Too few windows outside for a fraction to mean much: the outside must disagree
        more than the inside by the margin, and the counts must make that difference
        unlikely by chance (one-sided Fisher exact test at ``conflict_alpha``). No prior
        here: without windows of its own inside, a handful outside says nothing."""
        if not cfg.conflict_alpha or self.n_outside == 0 or self.n_inside == 0:
            return False
        if (1.0 - self.outside) - (1.0 - self.inside) <= cfg.conflict_margin:
            return False
        from scipy.stats import fisher_exact

        k_out = round((1.0 - self.outside) * self.n_outside)
        k_in = round((1.0 - self.inside) * self.n_inside)
        table = [[k_out, self.n_outside - k_out], [k_in, self.n_inside - k_in]]
        return bool(fisher_exact(table, alternative="greater")[1] < cfg.conflict_alpha)


def _tile_stats(a: np.ndarray, b: np.ndarray, w: int, ny: int, nx: int):
    """Spreads and ZNCC of two float32 images in the ny × nx tiles of side w from the
    top-left corner: the compared windows tile the image, so only their means are needed,
    not a box filter over every pixel (area resizing by an integer factor is that mean)."""
    size = (nx, ny)

    def mean(x):
        return cv2.resize(x[: ny * w, : nx * w], size, interpolation=cv2.INTER_AREA)

    ma, mb = mean(a), mean(b)
    va = np.maximum(mean(a * a) - ma * ma, 0.0)
    vb = np.maximum(mean(b * b) - mb * mb, 0.0)
    cov = mean(a * b) - ma * mb
    sa, sb = np.sqrt(va), np.sqrt(vb)
    return sa, sb, cov / np.maximum(sa * sb, 1e-6)


def _window_clear(valid: np.ndarray, V: np.ndarray, U: np.ndarray, reach: int) -> np.ndarray:
    """Whether every pixel within ``reach`` of each (V, U) is valid, the outside of the frame
    counting as invalid (an erosion, evaluated at those pixels only), from the integral image
    of the invalid pixels: exact integer counts."""
    bad = np.pad((valid == 0).astype(np.uint8), reach + 1, constant_values=1)
    S = cv2.integral(bad, sdepth=cv2.CV_32S)
    # bad's row r + reach + 1 is valid's row r; S[y, x] sums bad[:y, :x]
    y0, y1, x0, x1 = V + 1, V + 2 * reach + 2, U + 1, U + 2 * reach + 2
    return (S[y1, x1] - S[y0, x1] - S[y1, x0] + S[y0, x0]) == 0


def overlap_agreement(
    image_i: np.ndarray,
    image_j: np.ndarray,
    i_G_j: np.ndarray,
    inliers_uv_i: np.ndarray,
    cfg: GraphChecksConfig,
) -> Agreement:
    """Compare image i with image j warped into it by ``i_G_j``, window by window, inside and
    outside the convex hull of the inliers (their pixels in image i)."""
    h, w = image_i.shape[:2]
    win = int(cfg.conflict_window_px)
    G = np.asarray(i_G_j, np.float64)
    a = image_i.astype(np.float32)
    b = cv2.warpPerspective(image_j.astype(np.float32), G, (w, h), flags=cv2.INTER_LINEAR)
    valid = cv2.warpPerspective(
        np.full(image_j.shape[:2], 255, np.uint8), G, (w, h), flags=cv2.INTER_NEAREST
    )
    if cfg.conflict_blur_sigma_px > 0:
        a = cv2.GaussianBlur(a, (0, 0), cfg.conflict_blur_sigma_px)
        b = cv2.GaussianBlur(b, (0, 0), cfg.conflict_blur_sigma_px)
    # the windows: side win, centred every win pixels from win // 2, so they tile the image
    cu = np.arange(win // 2, w - win // 2, win)
    cv_ = np.arange(win // 2, h - win // 2, win)
    sa, sb, ncc = (x.ravel() for x in _tile_stats(a, b, win, len(cv_), len(cu)))
    V, U = np.meshgrid(cv_, cu, indexing="ij")
    V, U = V.ravel(), U.ravel()
    # a window counts only when it lies wholly inside both frames, clear of the blur's reach
    reach = win // 2 + int(np.ceil(3 * cfg.conflict_blur_sigma_px)) + 1
    hull = np.zeros((h, w), np.uint8)
    pts = np.asarray(inliers_uv_i, np.float64).reshape(-1, 2)
    if len(pts) >= 3:
        cv2.fillConvexPoly(
            hull, np.round(cv2.convexHull(pts.astype(np.float32))).astype(np.int32), 1
        )
    keep = _window_clear(valid, V, U, reach) & (np.maximum(sa, sb) >= cfg.conflict_texture_grey)
    agree = ncc[keep] >= cfg.conflict_ncc_min
    inside = hull[V[keep], U[keep]] > 0
    n_in, n_out = int(inside.sum()), int((~inside).sum())
    return Agreement(
        inside=float(agree[inside].mean()) if n_in else float("nan"),
        outside=float(agree[~inside].mean()) if n_out else float("nan"),
        n_inside=n_in,
        n_outside=n_out,
    )


# --- build-graph's entry point -----------------------------------------------------------------


@dataclass
class CheckResults:
    """Per tested pair (in the order given): the scores and the new verdicts."""

    accepted: np.ndarray
    reason: list[str]
    #: agreement inside/outside the inlier hull and the windows counted (NaN / -1 untested)
    agree_inside: np.ndarray
    agree_outside: np.ndarray
    windows_inside: np.ndarray
    windows_outside: np.ndarray
    #: cycles tested, consistent, contradicting (-1 when the pair was no edge at that stage)
    loops_tested: np.ndarray
    loops_consistent: np.ndarray
    loops_contradicting: np.ndarray
    #: rejected homographies before the one kept (0: the first fit stands)
    refits: np.ndarray
    #: the homography and inliers of each pair after the checks
    G: list
    inliers: list
    seconds_conflicting: float = 0.0
    seconds_loops: float = 0.0
    #: the homographies the conflicting-observation check rejected, on their own inliers
    refuted: list = field(default_factory=list)

    @property
    def rejected_conflicting(self) -> int:
        return int(sum(r == REASON_CONFLICTING for r in self.reason))

    @property
    def rejected_loops(self) -> int:
        return int(sum(r == REASON_LOOPS for r in self.reason))


@dataclass
class ConflictVerdict:
    """The conflicting-observation check of one accepted pair: it depends on that pair
    alone (its images, homography, inliers and seed), so it can be computed as soon as the
    pair is verified, on any worker (build-graph's executor does, round by round in the
    retrieval expansion)."""

    accepted: bool
    reason: str
    agreement: Agreement
    refits: int
    G: np.ndarray
    inliers: np.ndarray
    #: the homographies rejected, on their own inliers
    refuted: list


def _conflict_check(pair, r: int, images, keypoints, cfg, rematch) -> ConflictVerdict:
    i, j, G, inl, _, reason = pair
    rejected: list[np.ndarray] = []
    refuted: list[_Edge] = []
    accepted = True
    while True:
        ag = overlap_agreement(images(i), images(j), G, keypoints(i)[inl[:, 0]], cfg)
        if not ag.conflicting(cfg):
            break
        rejected.append(G)
        kp_i, kp_j = keypoints(i)[inl[:, 0]], keypoints(j)[inl[:, 1]]
        refuted.append(_Edge(i, j, np.asarray(G, np.float64), kp_i, kp_j, 0.0))
        again = None
        if rematch is not None and len(rejected) <= cfg.conflict_retries:
            again = rematch(r, tuple(rejected))
        if again is None:
            accepted = False
            reason = REASON_CONFLICTING
            break
        G, inl = again
    refits = len(rejected) if accepted else 0
    return ConflictVerdict(accepted, reason, ag, refits, G, inl, refuted)


def check_edges(
    pairs: list[tuple[int, int, np.ndarray, np.ndarray, bool, str]],
    images,
    keypoints,
    sizes: list[tuple[int, int]],
    cfg: GraphChecksConfig,
    rematch=None,
    known: dict | None = None,
) -> CheckResults:
    """Run both checks over the verified pairs.

    ``pairs``: (i, j, i_G_j, inlier index pairs [in i, in j], accepted, reason) per tested
    pair; ``images(k)`` the grey image of node k; ``keypoints(k)`` its (N, 2) keypoints;
    ``rematch(row, rejected_Gs)`` fits the pair again without the matches those
    homographies explain: (G, inliers) if that passes the edge rule, else None.
    ``known``: {(i, j): ConflictVerdict} already computed (by :func:`pair_verdict`).
    Deterministic: the result depends only on the pairs, the images and the config.
    """
    t0 = time.perf_counter()
    P = len(pairs)
    accepted = np.array([p[4] for p in pairs], bool).reshape(P)
    reason = [p[5] for p in pairs]
    nan = np.full(P, np.nan)
    res = CheckResults(
        accepted, reason, nan.copy(), nan.copy(), np.full(P, -1), np.full(P, -1),
        np.full(P, -1), np.full(P, -1), np.full(P, -1), np.zeros(P, np.int64),
        [p[2] for p in pairs], [p[3] for p in pairs],
    )  # fmt: skip
    if cfg.conflicting:
        for r in progress(np.flatnonzero(accepted), "check overlaps"):
            v = (known or {}).get((pairs[r][0], pairs[r][1]))
            if v is None:
                v = _conflict_check(pairs[r], r, images, keypoints, cfg, rematch)
            res.refuted.extend(v.refuted)
            accepted[r], reason[r] = v.accepted, v.reason
            ag = v.agreement
            res.agree_inside[r], res.agree_outside[r] = ag.inside, ag.outside
            res.windows_inside[r], res.windows_outside[r] = ag.n_inside, ag.n_outside
            res.refits[r] = v.refits
            res.G[r], res.inliers[r] = v.G, v.inliers
    res.seconds_conflicting = time.perf_counter() - t0
    if cfg.loops:
        rows = np.flatnonzero(accepted)
        edges = []
        for r in rows:
            i, j, G, inl = pairs[r][0], pairs[r][1], res.G[r], res.inliers[r]
            edges.append(
                _Edge(i, j, np.asarray(G, np.float64), keypoints(i)[inl[:, 0]],
                      keypoints(j)[inl[:, 1]], 1.0 / max(len(inl), 1))
            )  # fmt: skip
        ev = loop_consistency(edges, sizes, cfg, res.refuted)
        res.loops_tested[rows] = ev.tested
        res.loops_consistent[rows] = ev.consistent
        res.loops_contradicting[rows] = ev.contradicting
        for k in ev.rejected:
            accepted[rows[k]] = False
            reason[rows[k]] = REASON_LOOPS
    res.seconds_loops = time.perf_counter() - t0 - res.seconds_conflicting
    return res


def _checked(r: tuple) -> tuple:
    """A verified pair's record as the checks take it."""
    return (r[0], r[1], r[2], np.asarray(r[3]).reshape(-1, 2), r[5], r[6])


def pair_verdict(r: tuple, image, features, cfg: GraphChecksConfig, mcfg, seed: int):
    """The conflicting-observation :class:`ConflictVerdict` of one accepted record ``r`` from
    ``image(k)``, the grey image of node k, and ``features(k)``, its
    :class:`~vismem.features.Features`; ``mcfg``, ``seed``: build-graph's matching config and
    seed. What an executor's worker computes (build-graph passes the verdicts to
    :func:`apply_to_pairs` as ``known``); the same as :func:`check_edges` gives."""
    rematch = _rematcher([r], features, mcfg, seed)
    return _conflict_check(_checked(r), 0, image, lambda k: features(k).keypoints_uv, cfg, rematch)


def _rematcher(results: list[tuple], features, mcfg, seed: int):
    """rematch(row, rejected) of :func:`check_edges` over ``features(k)``: the pair fitted
    again, with its own seed moved on by the fits rejected, without the matches the rejected
    homographies explain."""
    from vismem.matching import match_pair
    from vismem.stages.build_graph import pair_seed

    def rematch(r: int, rejected: tuple):
        i, j = results[r][0], results[r][1]
        fa, fb = features(i), features(j)
        pm = match_pair(fa, fb, fa.image_size, fb.image_size, mcfg,
                        pair_seed(seed, i, j) + len(rejected), exclude=rejected)  # fmt: skip
        if not pm.accepted:
            return None
        return np.asarray(pm.a_G_b, np.float64), pm.inliers_idx.astype(np.int32)

    return rematch


def apply_to_pairs(
    results: list[tuple], base_path, features_path, names: list[str], config, known=None
) -> tuple[list[tuple], CheckResults]:
    """build-graph's one call: ``results`` are its verified pairs (i, j, G, inliers,
    tentative, accepted, reason, seconds), in order; the images are read from ``base.h5``
    and the features from ``features.h5`` as the checks need them (never all in memory).
    ``known``: the :func:`pair_verdict` of some of them, already computed.
    Returns the pairs with the checks' verdicts (and, for a pair refitted, its new
    homography and inliers) and the :class:`CheckResults` to record."""
    with _sources(results, base_path, features_path, names, config) as (image, kp, rematch, sz):
        res = check_edges(
            [_checked(r) for r in results], image, kp, sz, config.graph_checks, rematch, known
        )
    out = [
        (r[0], r[1], res.G[k], res.inliers[k], r[4], bool(res.accepted[k]), res.reason[k], *r[7:])
        for k, r in enumerate(results)
    ]
    return out, res


@contextlib.contextmanager
def _sources(results: list[tuple], base_path, features_path, names: list[str], config):
    """(image(k), keypoints(k), rematch(row, rejected), sizes) over base.h5 and
    features.h5, read as the checks need them."""
    import functools

    import h5py

    from vismem.base import read_base_image
    from vismem.features import FeatureReader
    from vismem.imageio import to_grey_u8

    with h5py.File(base_path, "r") as fb, FeatureReader(features_path) as reader:

        @functools.lru_cache(maxsize=64)
        def image(k: int) -> np.ndarray:
            return to_grey_u8(read_base_image(fb, names[k]))

        @functools.cache
        def keypoints(k: int) -> np.ndarray:
            return reader[names[k]].keypoints_uv

        rematch = _rematcher(
            results, lambda k: reader[names[k]], config.matching, config.graph.seed
        )
        sizes = [
            (int(fb["images"][nm].attrs["width"]), int(fb["images"][nm].attrs["height"]))
            for nm in names
        ]  # fmt: skip
        yield image, keypoints, rematch, sizes


def write_checks(f, res: CheckResults, cfg: GraphChecksConfig) -> None:
    """The checks' scores per tested pair (in ``pairs/``), their rule and counts in ``f``."""
    p = f["pairs"]
    p.create_dataset("conflict_agree_inside", data=res.agree_inside)
    p.create_dataset("conflict_agree_outside", data=res.agree_outside)
    p.create_dataset("conflict_windows_inside", data=res.windows_inside.astype(np.int64))
    p.create_dataset("conflict_windows_outside", data=res.windows_outside.astype(np.int64))
    p.create_dataset("conflict_refits", data=res.refits.astype(np.int64))
    p.create_dataset("loops_tested", data=res.loops_tested.astype(np.int64))
    p.create_dataset("loops_consistent", data=res.loops_consistent.astype(np.int64))
    p.create_dataset("loops_contradicting", data=res.loops_contradicting.astype(np.int64))
    f.attrs["checks_rule"] = cfg.rule_text()
    f.attrs["rejected_conflicting"] = res.rejected_conflicting
    f.attrs["rejected_loops"] = res.rejected_loops
    if "timing" in f:  # machine-dependent, with build-graph's other timings
        f["timing"].attrs["seconds_conflicting"] = res.seconds_conflicting
        f["timing"].attrs["seconds_loops"] = res.seconds_loops
