"""What the camera sees of the path (:class:`Perception`): DESIGN.md §3 steps 1–3.

One call of :meth:`Perception.perceive` per camera image ψt:

1. track the tracked points by KLT with a forward–backward check; re-anchor a
   few of them per frame on their path image (translation-only KLT drifts
   under rotation, ~0.1 px per degree turned);
2. ``t_G_i`` for each path image: directly (robust fit) from its visible
   points when there are ≥ N_h of them and i is near the law's focus (i* for the
   potential, the segment for the baselines), otherwise composed
   ``t_H_i = t_H_l @ l_H_i`` from the furthest directly estimated l < i (or,
   for images behind every direct one, from the nearest l > i);
3. predict the points not yet tracked; those inside C_free (and seen under an
   acceptable local scale, see below) are refined by template matching on
   their path image and join the tracked set; tracked points leaving C_free
   are dropped; the sets V_i follow.

It returns one :class:`PerceptionRecord`; the control laws read it (and
:meth:`Perception.decompose` for the Euclidean decomposition of a ``t_H_i``).

Visibility rule (grazing views): a point counts as visible in V_i only if the
local scale of ``t_G_i`` at the point (sqrt |det J|) is within
[``min_local_scale``, ``max_local_scale``] and its anisotropy (σ_min / σ_max
of J, ≈ cos of the relative tilt) is ≥ ``min_anisotropy``: a real tracker
cannot follow a point whose appearance is that far from its path image.

Losing the view (an occluder): when no t_G_i can be fitted at all (blind), or
(:meth:`Perception.view_lost`) when a controller decides the view is lost, the
homographies of the last step that had the view keep predicting the hidden points,
searched for ±``blind_search_px`` until they enter again (fits on the few points an
occluder leaves, all in one strip, extrapolate tens of pixels off elsewhere).
Nothing here reads simulator ground truth.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import ClassVar

import cv2
import numpy as np

from vismem.control import decompose_with_normal
from vismem.errors import BadInput
from vismem.geometry import (
    HomographyMethod,
    apply_homography,
    decompose_homography,
    estimate_homography,
    euclidean_from_pixel,
    row_norms,
)
from vismem.options import option
from vismem.servo.path_points import PathPoints, spread
from vismem.servo.progress import periods
from vismem.tracking import (
    KLTTracker,
    TrackerConfig,
    homography_jacobians,
    local_scale,
    refine_entering_points,
    scale_anisotropy,
)

H_NONE, H_DIRECT, H_COMPOSED = 0, 1, 2
H_SOURCE_NAMES = {H_NONE: "none", H_DIRECT: "direct", H_COMPOSED: "composed"}


@dataclass(frozen=True)
class PerceptionConfig:
    """Tracking, homographies, entering points, the visibility rule, losing the view."""

    MOVED_KEYS: ClassVar[dict[str, str]] = {
        "max_blind_steps": "servo.perception.max_blind_s (seconds)",
        "max_entries_per_step": "servo.perception.max_entries_per_s (per second)",
        "entry_cooldown_steps": "servo.perception.entry_cooldown_s (seconds)",
        "anchor_every": "servo.perception.anchor_period_s (seconds)",
    }

    c_free_margin_px: tuple[float, float, float, float] = option(
        (40.0, 40.0, 40.0, 40.0),
        doc="C_free = the image minus these margins (left, right, top, bottom)",
        unit="px",
        min=0.0,
    )
    n_h: int = option(8, doc="N_h: visible points of ψ_i needed to fit t_H_i directly", min=4)
    n_m: int = option(
        20, doc="N_M: visible points of M_i for the set to count as seen (i*, the view)", min=4
    )
    small_set_fraction: float = option(
        0.8,
        doc="a matching set (or ψN) with fewer points than N_M (final.switch_min_points) "
        "needs only this fraction of them visible",
        min=0.0,
        max=1.0,
    )
    visibility_rule: bool = option(
        True,
        doc="safeguard: a point is visible only under a local scale and anisotropy of t_G_i "
        "within the bounds below; off: every point in front of the camera",
    )
    min_local_scale: float = option(
        0.6, doc="visibility: smallest local scale of t_G_i at a point", min=0.0
    )
    max_local_scale: float = option(
        1.7, doc="visibility: largest local scale of t_G_i at a point", min=1.0
    )
    min_anisotropy: float = option(
        0.7,
        doc="visibility: smallest σ_min/σ_max of t_G_i's Jacobian at a point (≈ cos tilt)",
        min=0.0,
        max=1.0,
    )
    max_blind_s: float = option(
        2.0,
        doc="fail with 'lost' after this long without any direct t_H_i (meanwhile the "
        "camera stops and the points are searched for again with the last good homographies)",
        unit="s",
        min=1e-3,
    )
    blind_search_px: int = option(
        12,
        doc="search radius of entering points while the view is lost",
        unit="px",
        min=1,
    )
    max_tracked: int = option(250, doc="cap on the number of tracked points", min=8)
    max_points_per_set: int = option(
        80, doc="points of each matching set M_i used, at most (spread over ψ_i)", min=4
    )
    max_entries_per_s: float = option(
        1000.0,
        doc="predicted points refined and added per second at most (per image: this × dt)",
        unit="1/s",
        min=1.0,
    )
    entry_cooldown_s: float = option(
        0.32, doc="time before a rejected entering point is tried again", unit="s", min=0.0
    )
    anchor_per_step: int = option(
        20,
        doc="tracked points re-aligned on their path image per anchoring step (against KLT drift)",
        min=0,
    )
    anchor_period_s: float = option(
        0.08, doc="re-anchor every this long (at least every image)", unit="s", min=0.0
    )
    max_fit_points: int = option(
        80,
        doc="points used by the least-squares fit of a direct t_G_i (all for t_G_N in the "
        "final phase)",
        min=4,
    )
    anchor_search: bool = option(
        False,
        doc="re-anchoring searches by correlation first (as entries do); off: alignment only, "
        "from the tracked position",
    )
    anchor_per_step_final: int = option(
        40, doc="tracked points re-aligned per anchoring step in the final phase", min=0
    )
    fine_threshold_px: float = option(
        0.15,
        doc="final law: points whose transfer error under t_G_N exceeds this (and 4 robust "
        "sigmas) are dropped and t_G_N refitted",
        unit="px",
        min=0.0,
    )
    entry_window: tuple[int, int] = option(
        (1, 3),
        doc="points enter from path images i in [i* - a, i* + b] (and N) only: further ones "
        "are predicted through long compositions and rarely in view",
        min=0,
    )
    direct_window: tuple[int, int] = option(
        (0, 1),
        doc="fit t_H_i directly only for i in [i* - a, i* + b] (and N); others are composed",
        min=0,
    )
    fixed_normal_below: float = option(
        0.05,
        doc="below this |t/d| of t_H_i the plane normal is held at the one known from the "
        "path (the decomposition's normal is noise there)",
        min=0.0,
    )
    normal_hint: tuple[float, float, float] = option(
        (0.0, 0.0, 1.0), doc="first guess of the plane normal in a path image's frame"
    )
    tracker: TrackerConfig = option(
        default_factory=TrackerConfig, doc="KLT tracking and entry refinement"
    )
    # the robust fit is only the fallback when a least-squares fit leaves a point beyond
    # the threshold; tracked points are FB-checked, so a short RANSAC is enough
    fit_threshold_px: float = option(
        2.0,
        doc="direct t_G_i: a least-squares fit is kept when every point transfers within "
        "this, else the robust fit uses it as inlier threshold",
        unit="px",
        min=0.0,
    )
    robust_method: HomographyMethod = option(
        "ransac", doc="robust estimator of the fallback fit (see matching's methods)"
    )
    robust_max_iters: int = option(200, doc="iterations of the fallback robust fit", min=1)
    robust_confidence: float = option(
        0.995, doc="confidence of the fallback robust fit", min=0.0, max=1.0
    )

    def validate(self, where: str = "") -> None:
        from vismem.errors import ConfigError

        if self.min_local_scale >= self.max_local_scale:
            raise ConfigError(
                f"{where or 'servo.perception'}.min_local_scale: must be below max_local_scale."
            )


@dataclass
class PerceptionRecord:
    """What steps 1-3 made of one camera image ψt; what a control law reads."""

    #: no t_G_i could be fitted directly (an occluder over the view, say): the camera stops
    blind: bool
    #: (n, N+1) tracked point n visible as a point of ψ_i (the sets V_i); (0, N+1) when blind
    visible: np.ndarray
    #: (N,) visible points of each matching set M_i
    visible_in_M: np.ndarray
    #: the part that made it: its tracked points, homographies and decompositions
    source: Perception
    #: ms per part: track, homographies
    timings: dict[str, float] = field(default_factory=dict)
    #: non-empty when the view has been lost for too long ("lost: ...")
    failure: str = ""

    @property
    def V_sizes(self) -> np.ndarray:
        """|V_i| for each path image i, (N+1,)."""
        return self.visible.sum(axis=0)


def polygon_overlap(poly: np.ndarray, w: int, h: int) -> float:
    """Area fraction of the convex quadrilateral ``poly`` (4, 2) inside the image rectangle."""
    rect = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    P = poly.astype(np.float32)
    area = abs(float(cv2.contourArea(P)))
    if area <= 1e-9 or not cv2.isContourConvex(P.reshape(-1, 1, 2)):
        return 0.0
    inter, _ = cv2.intersectConvexConvex(P, rect.astype(np.float32))
    return float(min(1.0, max(0.0, inter / area)))


def appearance_ok(
    t_G_i: np.ndarray, uv_i: np.ndarray, cfg: PerceptionConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The visibility rule against grazing views, for points ``uv_i`` (n, 2) of path image i.

    Returns (uv_t (n, 2) their transfer by ``t_G_i``, ok (n,), w (n,)): ok when
    the point maps in front of the camera and the Jacobian J of the transfer
    there has a local scale sqrt|det J| within [min_local_scale,
    max_local_scale] and an anisotropy σ_min/σ_max ≥ min_anisotropy.
    """
    out, J, w = homography_jacobians(t_G_i, uv_i)
    return out, _appearance_rule(w, *local_scale(J), cfg), w


def _appearance_rule(
    w: np.ndarray, scale: np.ndarray, aniso: np.ndarray, cfg: PerceptionConfig
) -> np.ndarray:
    """:func:`appearance_ok`'s test on the depth sign, local scale and anisotropy (n,) each."""
    if not cfg.visibility_rule:
        return w > 0
    ok = (w > 0) & (scale >= cfg.min_local_scale) & (scale <= cfg.max_local_scale)
    return ok & (aniso >= cfg.min_anisotropy)


def plane_tilt_deg(dec) -> float:
    """Tilt (°) of the optical axis from the plane normal of a decomposition of t_H_i."""
    n_t = dec.R @ dec.n
    return float(np.degrees(np.arccos(np.clip(abs(n_t[2]), 0.0, 1.0))))


class Perception:
    """Tracked points, homographies ``t_G_i`` and the sets V_i, one camera image at a time.

    Parameters
    ----------
    points
        The path's :class:`~vismem.servo.path_points.PathPoints`.
    K_camera
        (3, 3) intrinsics of the live camera.
    cfg
        :class:`PerceptionConfig`.
    """

    def __init__(
        self, points: PathPoints, K_camera: np.ndarray, cfg: PerceptionConfig, dt_s: float
    ):
        self.cfg = cfg
        # the rules in seconds, counted in control periods
        self.max_blind = periods(cfg.max_blind_s, dt_s)
        self.max_entries = max(1, int(round(cfg.max_entries_per_s * dt_s)))
        self.cooldown_steps = int(round(cfg.entry_cooldown_s / dt_s))
        self.anchor_every = periods(cfg.anchor_period_s, dt_s)
        self.pts = points
        self.path = points.path
        self.N = N = points.N
        self.K = np.asarray(K_camera, float)
        # K⁻¹ of the camera, for pixel_to_normalised's m = K⁻¹ p
        self._K_inv = np.linalg.inv(self.K)
        self.tracker = KLTTracker(cfg.tracker)
        #: index t of the camera image ψt being processed (images seen so far)
        self.k = 0
        U = points.U
        # tracked set: global index, position, image it entered from, last anchoring step
        self.trk_g = np.zeros(0, np.int64)
        self.trk_uv = np.zeros((0, 2))
        self.trk_src = np.zeros(0, np.int64)
        self.trk_anchor = np.zeros(0, np.int64)
        self.trk_fail = np.zeros(0, np.int64)
        #: each tracked point's last displacement in the image (px a step), for the
        #: tracker's prediction (``tracker.predict_motion``)
        self.trk_vel = np.zeros((0, 2))
        self.tracked_flag = np.zeros(U, bool)
        self.cooldown = np.full(U, -1, np.int64)
        self.G = [None] * (N + 1)
        #: (t_G_i, H source, inliers) of the last step that saw the view (a set with N_M
        #: visible points): what predicts the hidden points while the view is lost
        self._last_good: tuple[list, np.ndarray, np.ndarray] | None = None
        #: the view was lost at the previous step (blind, or no set with N_M visible points)
        self._searching = False
        #: steps without the view in a row, blind or not
        self.lost_steps = 0
        self._blind = 0
        #: this step's transfers of every path image's kept points (see _transfer_all)
        self._app: tuple[np.ndarray, np.ndarray] | None = None
        self.n_inliers = np.zeros(N + 1, np.int64)
        self.H_src = np.zeros(N + 1, np.int8)
        self.normals = [points.normal_hint] * (N + 1)
        #: the law's focus (i*, or a baseline's segment) and phase, set by perceive
        self.focus = 0
        self.final = False
        self.C_free = None
        self.size = None
        #: ψN's border (4, 2) and as (u, v, 1) rows, for overlap_N
        self._border_N: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ helpers
    def in_C_free(self, uv: np.ndarray) -> np.ndarray:
        u_m, u_M, v_m, v_M = self.C_free
        return (uv[:, 0] >= u_m) & (uv[:, 0] <= u_M) & (uv[:, 1] >= v_m) & (uv[:, 1] <= v_M)

    def _transfer(self) -> tuple[np.ndarray, np.ndarray]:
        """The kept points of every ψ_i in the current image by t_G_i and the visibility rule
        (:func:`appearance_ok`), (k, 2) and (k,), rows as ``PathPoints.kept_row``; NaN and
        False for images without a t_G_i. Computed once per step, in one batch: the same
        values as image by image, without a dozen small arrays per image.
        """
        if self._app is None:
            self._app = self._transfer_all()
        return self._app

    def _transfer_all(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_transfer`'s arrays, computed."""
        todo = [j for j in range(self.N + 1) if self.G[j] is not None]
        off = self.pts.kept_off
        n = np.array([off[j + 1] - off[j] for j in todo], np.int64)
        q = np.empty((int(n.sum()), 3))
        k = 0
        for j, nj in zip(todo, n, strict=True):
            # homography_jacobians' q = p @ G.T on image j's (u, v, 1) rows
            q[k : k + nj] = self.pts.kept_p[off[j] : off[j + 1]] @ np.asarray(self.G[j], float).T
            k += nj
        Gs = np.repeat(np.array([self.G[j] for j in todo], float).reshape(-1, 9), n, axis=0)
        w = q[:, 2]
        ws = np.where(np.abs(w) < 1e-12, 1e-12, w)
        out = q[:, :2] / ws[:, None]
        # the entries of homography_jacobians' J = (G[:2, :2] - out G[2, :2]) / w
        u, v = out[:, 0], out[:, 1]
        a = (Gs[:, 0] - u * Gs[:, 6]) / ws
        b = (Gs[:, 1] - u * Gs[:, 7]) / ws
        c = (Gs[:, 3] - v * Gs[:, 6]) / ws
        d = (Gs[:, 4] - v * Gs[:, 7]) / ws
        ok = _appearance_rule(w, *scale_anisotropy(a, b, c, d), self.cfg)
        if len(todo) == self.N + 1:
            # every image has its t_G_i (the usual case): the rows are already in place
            return out, ok
        uv_all = np.full((int(off[-1]), 2), np.nan)
        ok_all = np.zeros(int(off[-1]), bool)
        k = 0
        for j, nj in zip(todo, n, strict=True):
            uv_all[off[j] : off[j + 1]] = out[k : k + nj]
            ok_all[off[j] : off[j + 1]] = ok[k : k + nj]
            k += nj
        return uv_all, ok_all

    def _init(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        self.size = (w, h)
        ml, mr, mt, mb = self.cfg.c_free_margin_px
        self.C_free = (ml, w - 1 - mr, mt, h - 1 - mb)
        if self.C_free[0] >= self.C_free[1] or self.C_free[2] >= self.C_free[3]:
            raise BadInput(
                f"servo.perception.c_free_margin_px: {self.cfg.c_free_margin_px} leaves no "
                f"free area in a {w}x{h} image."
            )
        im0 = self.path.images[0]
        if im0.image.shape[:2] != (h, w):
            raise BadInput(
                f"image path: ψ0 is {im0.image.shape[1]}x{im0.image.shape[0]} but the camera "
                f"gives {w}x{h} images."
            )
        # paper: the points known in ψ0 that lie in C_free are tracked from the start (the
        # other images' points projected into ψ0 enter through the usual prediction step)
        g0 = self.pts.img_g[0]
        uv0 = im0.points_uv[self.pts.pos[0, g0]]
        keep = self.in_C_free(uv0)
        self._add_tracked(g0[keep], uv0[keep], np.zeros(int(keep.sum()), np.int64))
        self.tracker.set_reference(im0.image)

    def _add_tracked(self, g, uv, src) -> None:
        self.trk_g = np.concatenate([self.trk_g, g])
        self.trk_uv = np.concatenate([self.trk_uv, uv])
        self.trk_src = np.concatenate([self.trk_src, src])
        self.trk_anchor = np.concatenate([self.trk_anchor, np.full(len(g), self.k)])
        self.trk_fail = np.concatenate([self.trk_fail, np.zeros(len(g), np.int64)])
        # a point that enters moves as the others do: their median displacement
        predict = self.cfg.tracker.predict_motion and len(self.trk_vel)
        v = np.median(self.trk_vel, axis=0) if predict else np.zeros(2)
        self.trk_vel = np.concatenate([self.trk_vel, np.tile(v, (len(g), 1))])
        self.tracked_flag[g] = True

    def _keep_tracked(self, keep: np.ndarray) -> None:
        if keep.all():
            # nothing leaves (the usual step): no seven copies of the tracked set
            return
        self.tracked_flag[self.trk_g[~keep]] = False
        self.trk_g = self.trk_g[keep]
        self.trk_uv = self.trk_uv[keep]
        self.trk_src = self.trk_src[keep]
        self.trk_anchor = self.trk_anchor[keep]
        self.trk_fail = self.trk_fail[keep]
        self.trk_vel = self.trk_vel[keep]

    # ------------------------------------------------------------------ step 2
    def _fit(self, dst: np.ndarray, src: np.ndarray, all_points: bool):
        """``dst_G_src`` from tracked points: least squares (on at most ``max_fit_points``
        spread points), accepted if every point transfers within the threshold, else the
        configured robust estimator on all points. Returns (G or None, inliers)."""
        cfg = self.cfg
        n = len(dst)
        sub = np.arange(n)
        if not all_points and n > cfg.max_fit_points:
            sub = spread(n, cfg.max_fit_points)
        G, _ = cv2.findHomography(src[sub], dst[sub], 0)
        if G is not None and np.all(np.isfinite(G)) and abs(G[2, 2]) > 1e-12:
            G = G / G[2, 2]
            err = row_norms(apply_homography(G, src) - dst)
            inl = err <= cfg.fit_threshold_px
            if inl.all():
                if all_points:
                    # the final law's fit: one trimming pass at the sub-pixel level, since a
                    # single point 0.5 px off moves t_H_N's rotation by ~0.05° (measured)
                    fine = max(cfg.fine_threshold_px, 4.0 * 1.4826 * float(np.median(err)))
                    inl = err <= fine
                    if not inl.all() and inl.sum() >= max(cfg.n_h, 8):
                        G2, _ = cv2.findHomography(src[inl], dst[inl], 0)
                        if G2 is not None and abs(G2[2, 2]) > 1e-12:
                            return G2 / G2[2, 2], inl
                    inl = np.ones(n, bool)
                return G, inl
        G, inl = estimate_homography(
            dst,
            src,
            cfg.robust_method,
            cfg.fit_threshold_px,
            cfg.robust_confidence,
            cfg.robust_max_iters,
            0,
        )
        if G is None:
            return None, np.ones(n, bool)
        return G, inl

    def _refit(self, i: int) -> np.ndarray | None:
        """Fit t_G_i again on all its tracked points; drops the outliers, returns their mask."""
        rows = self.pts.pos[i, self.trk_g]
        m = rows >= 0
        if m.sum() >= self.cfg.n_h:
            G, inl = self._fit(self.trk_uv[m], self.path.images[i].points_uv[rows[m]], True)
            if G is not None:
                self.G[i] = G
                bad = np.zeros(len(self.trk_g), bool)
                bad[np.flatnonzero(m)[~inl]] = True
                if bad.any():
                    self._keep_tracked(~bad)
                    return bad
        return None

    def _homographies(self) -> None:
        cfg, N = self.cfg, self.N
        lo = max(0, self.focus - cfg.direct_window[0])
        hi = min(N, self.focus + cfg.direct_window[1])
        wanted = set(range(lo, hi + 1)) | {N}
        self.G = [None] * (N + 1)
        self._app = None
        self.H_src = np.zeros(N + 1, np.int8)
        self.n_inliers = np.zeros(N + 1, np.int64)
        outlier = np.zeros(len(self.trk_g), bool)
        for i in sorted(wanted):
            rows = self.pts.pos[i, self.trk_g]
            m = rows >= 0
            if m.sum() < cfg.n_h:
                continue
            idx = np.flatnonzero(m)
            src = self.path.images[i].points_uv[rows[m]]
            G, inl = self._fit(self.trk_uv[m], src, all_points=(i == N and self.final))
            if G is None:
                continue
            self.G[i] = G
            self.H_src[i] = H_DIRECT
            self.n_inliers[i] = int(inl.sum())
            outlier[idx[~inl]] = True
        direct = [i for i in range(N + 1) if self.H_src[i] == H_DIRECT]
        if not direct:
            return
        for i in range(N + 1):
            if self.H_src[i] == H_DIRECT:
                continue
            below = [l for l in direct if l < i]
            l = below[-1] if below else min(l for l in direct if l > i)
            G = self.G[l] @ self.pts.G_path[l, i]
            self.G[i] = G / G[2, 2]
            self.H_src[i] = H_COMPOSED
        if outlier.any():
            self._keep_tracked(~outlier)

    # ------------------------------------------------------------------ step 3
    def _visibility(self) -> np.ndarray:
        """Per tracked point and path image: visible (member and scale rule), (n, N+1)."""
        rows = self.pts.kept_row[:, self.trk_g].T  # (n, N+1); images without t_G_i: ok False
        return (rows >= 0) & self._transfer()[1][rows]

    def _anchor(self, image: np.ndarray) -> None:
        cfg, pts = self.cfg, self.pts
        n = len(self.trk_g)
        if n == 0:
            return
        budget = cfg.anchor_per_step_final if self.final else cfg.anchor_per_step
        if self.k % self.anchor_every:
            return
        if self.final and self.H_src[self.N] == H_DIRECT:
            # the final law reads t_H_N: locate ψN's points on ψN's own templates, so that at
            # the goal (current image = ψN) they sit exactly on their ψN coordinates
            inN = pts.pos[self.N, self.trk_g] >= 0
            self.trk_src[inN] = self.N
        if budget <= 0:
            return
        # the points anchored longest ago that share the oldest one's path image: one batch
        oldest = int(np.argmin(self.trk_anchor))
        j = int(self.trk_src[oldest])
        if self.H_src[j] != H_DIRECT:
            # re-source the point on a directly estimated image that holds it
            holders = [
                l for l in range(self.N + 1)
                if self.H_src[l] == H_DIRECT and pts.pos[l, self.trk_g[oldest]] >= 0
            ]  # fmt: skip
            if not holders:
                self.trk_anchor[oldest] = self.k
                return
            j = holders[-1]
            self.trk_src[oldest] = j
        same = np.flatnonzero(self.trk_src == j)
        sel = same[np.argsort(self.trk_anchor[same], kind="stable")[:budget]]
        uv_i = pts.uv(j, self.trk_g[sel])
        uv, ok, _ = refine_entering_points(
            image,
            self.trk_uv[sel],
            self.path.images[j].image,
            uv_i,
            self.G[j],
            cfg.tracker,
            search=cfg.anchor_search,
        )
        self.trk_uv[sel[ok]] = uv[ok]
        self.trk_fail[sel[ok]] = 0
        self.trk_fail[sel[~ok]] += 1
        self.trk_anchor[sel] = self.k
        bad = self.trk_fail >= 3
        if bad.any():
            self._keep_tracked(~bad)

    def _enter(self, image: np.ndarray, blind: bool = False) -> None:
        cfg, N, pts = self.cfg, self.N, self.pts
        tracker_cfg = cfg.tracker
        if blind:
            # predictions from the last homographies may be several pixels off: search wider
            tracker_cfg = dataclasses.replace(tracker_cfg, search_px=cfg.blind_search_px)
        excess = len(self.trk_g) + self.max_entries - cfg.max_tracked
        if excess > 0:
            # at the cap: the points of sets already passed (no image beyond i*) make room
            old = np.flatnonzero(pts.latest[self.trk_g] <= self.focus)
            if len(old):
                drop = old[np.argsort(pts.latest[self.trk_g[old]], kind="stable")[:excess]]
                keep = np.ones(len(self.trk_g), bool)
                keep[drop] = False
                self._keep_tracked(keep)
        room = min(self.max_entries, cfg.max_tracked - len(self.trk_g))
        if room <= 0:
            return
        # preferred source image per point: direct ones by inliers, then composed ones near i*
        lo, hi = self.focus - cfg.entry_window[0], self.focus + cfg.entry_window[1]
        # (the keys on Python ints: the same order as on the arrays' numpy scalars, faster)
        h_src, n_inl = self.H_src.tolist(), self.n_inliers.tolist()
        order = sorted(
            (i for i in range(N + 1) if self.G[i] is not None and (lo <= i <= hi or i == N)),
            key=lambda i: (
                # in the final phase ψN's points are located on ψN's own templates
                not (self.final and i == N),
                h_src[i] != H_DIRECT,
                -n_inl[i],
                abs(i - self.focus - 1),
            ),
        )
        if not order:
            return
        # the points of the images in that order; a free point (untracked, not cooling down,
        # not only of passed images) is taken from the first image holding it: the preferred
        # image decides, even if the point is not visible there
        g = np.concatenate([pts.img_g[i] for i in order])
        src = np.repeat(np.array(order, np.int64), [len(pts.img_g[i]) for i in order])
        free = ~self.tracked_flag[g] & (self.cooldown[g] <= self.k)
        free &= pts.latest[g] >= self.focus
        at = np.flatnonzero(free)
        _, first = np.unique(g[at], return_index=True)
        at = at[np.sort(first)]
        g, src = g[at], src[at]
        uv_all, ok_all = self._transfer()
        rows = pts.kept_row[src, g]
        uv, ok = uv_all[rows], ok_all[rows]
        ok &= self.in_C_free(uv)
        if not ok.any():
            return
        g, uv, src = g[ok], uv[ok], src[ok]
        # the furthest points along the path first
        pick = np.argsort(-pts.latest[g], kind="stable")[:room]
        g, uv, src = g[pick], uv[pick], src[pick]
        for i in np.unique(src):
            m = src == i
            uv_i = pts.uv(int(i), g[m])
            uv_r, ok, _ = refine_entering_points(
                image, uv[m], self.path.images[int(i)].image, uv_i, self.G[int(i)], tracker_cfg
            )
            gm = g[m]
            self.cooldown[gm[~ok]] = self.k + self.cooldown_steps
            if ok.any():
                self._add_tracked(gm[ok], uv_r[ok], np.full(int(ok.sum()), int(i), np.int64))

    def _search(self, image: np.ndarray) -> None:
        """Entries predicted by the last good homographies, searched ±``blind_search_px``.

        While the view is lost (an occluder, say) the camera stands still, so the
        homographies of the last step that saw the view still predict where the hidden
        points reappear; fits on the few points an occluder leaves, all in one strip of the
        image, extrapolate tens of pixels off across the rest of it.
        """
        if self._last_good is None:
            return
        current = self.G, self._app, self.H_src, self.n_inliers
        G, H_src, n_inliers = self._last_good
        self.G, self._app = list(G), None
        self.H_src, self.n_inliers = H_src.copy(), n_inliers.copy()
        self._enter(image, blind=True)
        self.G, self._app, self.H_src, self.n_inliers = current

    # ------------------------------------------------------------------ the view
    def view_lost(self, blind: bool = False) -> None:
        """This step did not have the view (``blind``, or a controller's judgement such as
        no M_i with N_M visible points): the camera stands still, and the next steps search
        for the hidden points with the last good homographies."""
        self._searching = True
        self.trk_vel[:] = 0.0  # the camera stands still while the view is lost
        self.lost_steps += 1
        self._blind = self._blind + 1 if blind else 0

    def view_regained(self) -> None:
        """This step saw the view: its homographies become the last good ones (those that
        predict the hidden points if the view is lost again)."""
        self._blind = self.lost_steps = 0
        self._searching = False
        self._last_good = (list(self.G), self.H_src.copy(), self.n_inliers.copy())

    @property
    def had_view(self) -> bool:
        """Some step so far had the view (there are homographies to search with)."""
        return self._last_good is not None

    # ------------------------------------------------------------------ the record
    def perceive(self, image_t: np.ndarray, focus: int, final: bool) -> PerceptionRecord:
        """Steps 1-3 of §III-B on the camera image ψt (grey uint8): track, fit or compose
        t_G_i, re-anchor, let predicted points enter C_free, update the sets V_i and drop
        what left them.

        ``focus`` is the law's place along the path (i*, a baseline's segment): the direct
        fits, the entries and the removal of passed points follow it; ``final`` is the final
        phase (t_G_N on all its points, ψN's own templates). When blind (no direct t_G_i)
        the last good homographies keep predicting the entries, the blind step is counted
        (``max_blind_s``, ``failure`` past it) and the camera must stop.
        """
        N = self.N
        self.focus, self.final = int(focus), bool(final)
        t0 = time.perf_counter()
        if self.k == 0:
            self._init(image_t)
        # 1. tracking
        if len(self.trk_g):
            guess = self.trk_uv + self.trk_vel if self.cfg.tracker.predict_motion else None
            uv, ok = self.tracker.track(image_t, self.trk_uv, guess)
            self.trk_vel = uv - self.trk_uv
            self.trk_uv = uv
            self._keep_tracked(ok)
        else:
            self.tracker.set_reference(image_t)
        t1 = time.perf_counter()
        # 2. homographies
        self._homographies()
        t2 = time.perf_counter()
        if not np.any(self.H_src == H_DIRECT):
            # blind (e.g. an occluder hides the view): stop, and keep predicting with the last
            # good homographies (the camera does not move) so the points can enter again
            self._search(image_t)
            t3 = time.perf_counter()
            self.view_lost(blind=True)
            failure = ""
            if self._blind > self.max_blind:
                failure = (
                    f"lost: no path image has {self.cfg.n_h} tracked points for {self._blind} steps"
                )
            tm = {"track": (t1 - t0 + t3 - t2) * 1e3, "homographies": (t2 - t1) * 1e3}
            self.k += 1
            return PerceptionRecord(
                True, np.zeros((0, N + 1), bool), np.zeros(N, np.int64), self, tm, failure
            )
        # 3. re-anchoring, entries, then visibility and removal
        self._anchor(image_t)
        if self._searching:
            self._search(image_t)
        else:
            self._enter(image_t)
        t3 = time.perf_counter()
        inside = self.in_C_free(self.trk_uv)
        vis = self._visibility()
        keep = inside & vis.any(axis=1)
        # points only of images already passed leave the tracked set
        keep &= self.pts.latest[self.trk_g] >= self.focus
        self._keep_tracked(keep)
        vis = vis[keep]
        if self.final and self.H_src[N] == H_DIRECT:
            # the final law reads t_H_N: fit it again on the positions just re-anchored
            bad = self._refit(N)
            if bad is not None:
                vis = vis[~bad]
        counts = np.count_nonzero(vis[:, :N] & self.pts.in_M[:, self.trk_g].T, axis=0)
        t4 = time.perf_counter()
        tm = {"track": (t1 - t0 + t3 - t2) * 1e3, "homographies": (t2 - t1 + t4 - t3) * 1e3}
        self.k += 1
        return PerceptionRecord(False, vis, counts, self, tm)

    # ------------------------------------------------------------------ what laws read
    def decompose(self, i: int):
        """Decomposition of t_H_i: points in front, then the normal nearest the previous one.

        As t_H_i → R (|t/d| small: the last millimetres of the final law) the normal of
        the algebraic solutions becomes unobservable and follows the noise. Below
        ``fixed_normal_below`` the normal is therefore held at ψ_i's plane normal known
        from the path's own homographies, and R, t/d are solved for it
        (:func:`vismem.control.decompose_with_normal`; in a simulation with 0.05 px
        noise on 80 points this lowers the worst rotation error by ~40 %, the median is
        unchanged).
        """
        pts = self.pts
        H = euclidean_from_pixel(self.G[i], self.K, pts.K_path[i])
        rows = pts.pos[i, self.trk_g]
        m = np.flatnonzero(rows >= 0)
        m = m[spread(len(m), min(len(m), 16))] if len(m) else m
        # pixel_to_normalised with the inverses computed once
        xy_b = apply_homography(pts.K_path_inv[i], self.path.images[i].points_uv[rows[m]])
        xy_a = apply_homography(self._K_inv, self.trk_uv[m])
        dec = decompose_homography(H, xy_b if len(xy_b) else None, self.normals[i], xy_a)
        if np.linalg.norm(dec.t_over_d) < self.cfg.fixed_normal_below:
            R, t = decompose_with_normal(H, pts.normal_ref[i])
            return dataclasses.replace(dec, R=R, t_over_d=t, n=pts.normal_ref[i].copy())
        self.normals[i] = dec.n
        return dec

    def tilt_deg(self, i: int) -> float:
        """Estimated tilt (°) of the optical axis from the plane, via t_H_i (NaN if none)."""
        if self.G[i] is None:
            return float("nan")
        return plane_tilt_deg(self.decompose(i))

    def pp_in_psi0(self) -> np.ndarray:
        """Principal point of ψt in ψ0's pixels, via 0_G_d inv(t_G_d) of the best direct d."""
        direct = [i for i in range(self.N + 1) if self.H_src[i] == H_DIRECT]
        if not direct:
            return np.full(2, np.nan)
        d = max(direct, key=lambda i: self.n_inliers[i])
        G = self.pts.G_path[0, d] @ np.linalg.inv(self.G[d])
        return apply_homography(G, self.K[:2, 2][None])[0]

    def overlap_N(self) -> float:
        """Fraction of ψN's border, predicted in ψt by t_G_N, that lies inside the image."""
        if self.G[self.N] is None:
            return 0.0
        if self._border_N is None:
            wN, hN = self.path.images[self.N].size
            border = [[-0.5, -0.5], [wN - 0.5, -0.5], [wN - 0.5, hN - 0.5], [-0.5, hN - 0.5]]
            # (u, v, 1) rows, as homography_jacobians makes them (only its depth sign is read)
            self._border_N = np.array(border), np.array([[*b, 1.0] for b in border])
        border, p = self._border_N
        G = self.G[self.N]
        if np.any((p @ np.asarray(G, float).T)[:, 2] <= 0):
            return 0.0
        return polygon_overlap(apply_homography(G, border), *self.size)

    def servo_rows(self, vis: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Tracked rows of M_i's points visible as points of ψ{i+1}, and their rows in ψ{i+1}."""
        m = vis[:, i + 1] & self.pts.in_M[i, self.trk_g]
        rows = np.flatnonzero(m)
        return rows, self.pts.pos[i + 1, self.trk_g[rows]]
