"""The paper's controller (§III-B, ``--method potential``): one call per camera image ψt.

:class:`PotentialController` sees only the live images, the image path
(:class:`~vismem.path.ImagePath`: path images, their points with identities,
the matching sets M_i and ``i_H_{i+1}``) and the camera intrinsics. Each
:meth:`~PotentialController.step` runs DESIGN.md §3 steps 1–7; steps 1–3 are
:meth:`~PotentialController.perceive` (returning a :class:`Perception`) and step 7
is :meth:`~PotentialController.final_step`, public so that the baselines
(:mod:`vismem.servo.baselines`) see and converge exactly as the potential does:

1. track the tracked points by KLT with a forward–backward check; re-anchor a
   few of them per frame on their path image (translation-only KLT drifts
   under rotation, ~0.1 px per degree turned);
2. ``t_G_i`` for each path image: directly (robust fit) from its visible
   points when there are ≥ N_h of them and i is near i*, otherwise composed
   ``t_H_i = t_H_l @ l_H_i`` from the furthest directly estimated l < i (or,
   for images behind every direct one, from the nearest l > i);
3. predict the points not yet tracked; those inside C_free (and seen under an
   acceptable local scale, see below) are refined by template matching on
   their path image and join the tracked set; tracked points leaving C_free
   are dropped; the sets V_i follow;
4. i* = the largest i whose M_i has ≥ N_M visible points;
5. the potential V (paper eq. 6) on the points of M_{i*} *outside* C_free
   (predicted through ``t_H_{i*+1}``); when M_{i*} has (almost) none left
   outside, the next sets' points are attracted too (predicted by composed
   homographies), which removes the stall of DESIGN.md §3;
6. the force (v/d, ω) = −ε L⁺ ∇V with L = [S Q], ρ from the decomposition of
   ``t_H_{i*+1}`` (eq. 1) and a damped pseudo-inverse; the translation is
   scaled by the configured plane distance d̂ (it is only known up to d);
7. once the view is close to ψN (its predicted border overlaps the image
   enough, or nothing is left to attract, with ≥ N_M points of ψN visible and
   ``t_H_N`` direct) the 2.5D law F_a = −ε X_t on ``t_H_N``'s decomposition
   (sign convention in :mod:`vismem.control`) until convergence.

Visibility rule (grazing views): a point counts as visible in V_i only if the
local scale of ``t_G_i`` at the point (sqrt |det J|) is within
[``min_local_scale``, ``max_local_scale``] and its anisotropy (σ_min / σ_max
of J, ≈ cos of the relative tilt) is ≥ ``min_anisotropy``: a real tracker
cannot follow a point whose appearance is that far from its path image.

Losing the view (an occluder): while no M_i has N_M visible points, or no t_G_i
can be fitted at all (blind), the camera stops and i* is kept; the homographies of
the last step that had the view keep predicting the hidden points, searched for
±``blind_search_px`` until they enter again (fits on the few points an occluder
leaves, all in one strip, extrapolate tens of pixels off elsewhere).

Failures are statuses with a reason, never exceptions: "stall: ...",
"lost: ...". The controller never reads simulator ground truth.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from vismem.control import (
    appearance_twist,
    decompose_with_normal,
    final_law,
    grad_uv_to_xy,
    potential_force,
    visibility_potential,
)
from vismem.errors import BadInput
from vismem.geometry import (
    HomographyMethod,
    apply_homography,
    decompose_homography,
    estimate_homography,
    euclidean_from_pixel,
    pixel_to_normalised,
    rho_ratios,
    theta_u,
)
from vismem.log import logger
from vismem.options import option
from vismem.path import ImagePath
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
class PotentialConfig:
    """The visibility-potential controller (paper §III-B) and its safeguards."""

    c_free_margin_px: tuple[float, float, float, float] = option(
        (40.0, 40.0, 40.0, 40.0),
        doc="C_free = the image minus these margins (left, right, top, bottom)",
        unit="px",
        min=0.0,
    )
    n_h: int = option(8, doc="N_h: visible points of ψ_i needed to fit t_H_i directly", min=4)
    n_m: int = option(20, doc="N_M: visible points of M_i for it to be selectable as M_{i*}", min=4)
    k: float = option(0.05, doc="k of g(x) = x (atan(kπx)/π + t): ramp sharpness", unit="1/px")
    t: float = option(0.5, doc="t of g(x): 0.5 makes g a smooth ramp (0 inside, x outside)")
    gain: float = option(
        3e-4,
        doc="ε of the potential force -ε L⁺ ∇V (∇V in normalised units, ≈ f per point outside)",
        unit="1/s",
        min=0.0,
    )
    damping: float = option(
        0.05,
        doc="μ of the damped pseudo-inverse (LᵀL + μ' I)⁻¹Lᵀ, relative: μ' = μ trace(LᵀL)/6; "
        "0 = plain pseudo-inverse",
        min=0.0,
    )
    final_gain: float = option(2.0, doc="ε of the final 2.5D law F_a = -ε X_t", unit="1/s", min=0.0)
    final_tol_translation: float = option(
        1e-3, doc="convergence: |t/d| of t_H_N below this (×d̂ m)", min=0.0
    )
    final_tol_rotation_deg: float = option(
        0.02, doc="convergence: rotation angle of t_H_N below this", unit="deg", min=0.0
    )
    final_hold_steps: int = option(
        8,
        doc="convergence: the mean of the last this many estimates of X_t within both tolerances",
        min=1,
    )
    plane_distance_m: float = option(
        0.3,
        doc="d̂, estimate of the path cameras' distance to the plane; translations are "
        "known up to d and are scaled by d̂",
        unit="m",
        min=1e-6,
    )
    normal_hint: tuple[float, float, float] = option(
        (0.0, 0.0, 1.0), doc="first guess of the plane normal in a path image's frame"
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
    final_switch_overlap: float = option(
        0.6,
        doc="final law only when this fraction of ψN's predicted border area is in the image "
        "(or nothing is left to attract)",
        min=0.0,
        max=1.0,
    )
    final_switch_min_points: int = option(
        20, doc="final law only with at least this many visible points of ψN", min=4
    )
    small_set_fraction: float = option(
        0.8,
        doc="a matching set (or ψN) with fewer points than N_M (final_switch_min_points) "
        "needs only this fraction of them visible",
        min=0.0,
        max=1.0,
    )
    next_set_min_outside: int = option(
        10,
        doc="stall fix: when fewer points of M_{i*} than this are outside C_free, attract "
        "the next sets' points too",
        min=0,
    )
    stall_steps: int = option(
        100, doc="fail with 'stall' after this many steps without progress", min=1
    )
    stall_min_progress: float = option(
        0.01,
        doc="progress = i* grows, or V (|X_t| in the final phase) falls by this fraction of "
        "its best value",
        min=0.0,
    )
    max_blind_steps: int = option(
        50,
        doc="fail with 'lost' after this many steps without any direct t_H_i (meanwhile the "
        "camera stops and the points are searched for again with the last good homographies; "
        "it also stops, for at most stall_steps, while no M_i has N_M visible points)",
        min=1,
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
    max_entries_per_step: int = option(
        40, doc="predicted points refined and added per step at most", min=1
    )
    entry_cooldown_steps: int = option(
        8, doc="steps before a rejected entering point is tried again", min=0
    )
    anchor_per_step: int = option(
        20,
        doc="tracked points re-aligned on their path image per anchoring step (against KLT drift)",
        min=0,
    )
    anchor_every: int = option(2, doc="re-anchor every n-th step", min=1)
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
    dof_weights: tuple[float, float, float, float, float, float] = option(
        (1.0, 1.0, 10.0, 10.0, 10.0, 1.0),
        doc="relative cost of (v_x, v_y, v_z, ω_x, ω_y, ω_z) in the damped inverse "
        "(W of (LᵀL + μ' W)⁻¹Lᵀ); >1 makes a motion costlier",
        min=0.0,
    )
    appearance_gain: float = option(
        1.0,
        doc="rate pulling the camera back to the distance and tilt of ψ_{i*+1} (added to the "
        "potential force; 0: the paper's law alone)",
        unit="1/s",
        min=0.0,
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
            raise ConfigError(f"{where or 'servo'}.min_local_scale: must be below max_local_scale.")


@dataclass
class StepOutput:
    """What one controller step decided, and why."""

    #: commanded camera twist (v [m/s] = d̂ · v/d, ω [rad/s]) in the camera frame
    twist: np.ndarray
    #: the same as computed, (v/d [1/s], ω [rad/s])
    twist_scaled: np.ndarray
    phase: str  # "potential" | "final"
    status: str  # "running" | "converged" | "failed"
    reason: str
    i_star: int
    n_tracked: int
    #: |V_i| for each path image i (N+1,)
    V_sizes: np.ndarray
    #: how each t_H_i was obtained: 0 none, 1 direct, 2 composed (N+1,)
    H_source: np.ndarray
    potential: float
    #: visible points of M_{i*} (of M_{N-1} in the final phase)
    n_visible_selected: int
    #: points attracted by the potential (outside C_free)
    n_attracted: int
    #: |X_t| of the 2.5D law (t/d and θu stacked); NaN before the final phase
    final_error: float
    #: principal point of ψt in ψ0's pixels, via 0_G_i inv(t_G_i) (NaN if unknown)
    pp_in_psi0: np.ndarray
    #: estimated tilt of the optical axis from the plane normal, degrees (NaN if unknown)
    tilt_deg: float
    #: fraction of ψN's predicted border area inside the image
    overlap_N: float
    #: ms per part: track, homographies, control
    timings: dict[str, float] = field(default_factory=dict)
    #: tracked positions (n, 2) and predicted positions of the attracted points (m, 2)
    tracked_uv: np.ndarray | None = None
    attracted_uv: np.ndarray | None = None

    @property
    def H_source_names(self) -> list[str]:
        return [H_SOURCE_NAMES[int(s)] for s in self.H_source]


@dataclass
class Perception:
    """What steps 1-3 of §III-B made of one camera image ψt (:meth:`PotentialController.perceive`).

    The tracked points themselves, their path images and the homographies stay on the
    controller (``trk_uv``, ``trk_g``, ``G``, ``H_src``); this is what a control law reads.
    """

    #: no t_G_i could be fitted directly (an occluder over the view, say): the camera stops
    blind: bool
    #: (n, N+1) tracked point n visible as a point of ψ_i (the sets V_i); (0, N+1) when blind
    visible: np.ndarray
    #: (N,) visible points of each matching set M_i
    visible_in_M: np.ndarray
    #: ms per part: track, homographies
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def V_sizes(self) -> np.ndarray:
        """|V_i| for each path image i, (N+1,)."""
        return self.visible.sum(axis=0)


@dataclass
class FinalStep:
    """One step of the final 2.5D law (§III-B.7, :meth:`PotentialController.final_step`)."""

    #: (v/d, ω) commanded; zero once converged or lost
    twist_scaled: np.ndarray
    #: |X_t| of this step's estimate (t/d and θu stacked); NaN when ψN is lost
    error: float
    #: |mean of the last ``final_hold_steps`` estimates of X_t|, what convergence reads
    mean_error: float
    #: tilt of the optical axis from the plane normal of t_H_N, degrees (NaN when lost)
    tilt_deg: float
    #: visible points of ψN
    n_visible_N: int
    #: ψN's points left the view (t_H_N not available, or fewer than 4 of them): failed
    lost: bool = False


@lru_cache(maxsize=512)
def _spread(n: int, k: int) -> np.ndarray:
    """k indices spread evenly over range(n), first and last included (read-only, cached)."""
    idx = np.linspace(0, n - 1, k).round().astype(np.int64)
    idx.setflags(write=False)
    return idx


def _polygon_overlap(poly: np.ndarray, w: int, h: int) -> float:
    """Area fraction of the convex quadrilateral ``poly`` (4, 2) inside the image rectangle."""
    rect = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    P = poly.astype(np.float32)
    area = abs(float(cv2.contourArea(P)))
    if area <= 1e-9 or not cv2.isContourConvex(P.reshape(-1, 1, 2)):
        return 0.0
    inter, _ = cv2.intersectConvexConvex(P, rect.astype(np.float32))
    return float(min(1.0, max(0.0, inter / area)))


def appearance_ok(
    t_G_i: np.ndarray, uv_i: np.ndarray, cfg: PotentialConfig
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
    w: np.ndarray, scale: np.ndarray, aniso: np.ndarray, cfg: PotentialConfig
) -> np.ndarray:
    """:func:`appearance_ok`'s test on the depth sign, local scale and anisotropy (n,) each."""
    ok = (w > 0) & (scale >= cfg.min_local_scale) & (scale <= cfg.max_local_scale)
    return ok & (aniso >= cfg.min_anisotropy)


def plane_tilt_deg(dec) -> float:
    """Tilt (°) of the optical axis from the plane normal of a decomposition of t_H_i."""
    n_t = dec.R @ dec.n
    return float(np.degrees(np.arccos(np.clip(abs(n_t[2]), 0.0, 1.0))))


class PotentialController:
    """The paper's controller; call :meth:`step` with each new camera image.

    Parameters
    ----------
    path
        ψ0 (initial) … ψN (desired) with the matching sets and homographies.
    K_camera
        (3, 3) intrinsics of the live camera.
    cfg
        Options (:class:`PotentialConfig`).
    """

    method = "potential"

    def __init__(self, path: ImagePath, K_camera: np.ndarray, cfg: PotentialConfig | None = None):
        self.cfg = cfg = cfg or PotentialConfig()
        self.path = path
        self.K = np.asarray(K_camera, float)
        self.N = N = path.N
        if N < 1:
            raise BadInput("image path: at least two images (ψ0 and ψN) are needed.")
        if len(path.pairs) != N:
            raise BadInput(f"image path: {N + 1} images need {N} pairs, got {len(path.pairs)}.")
        ids = np.concatenate([np.asarray(im.point_ids, np.int64) for im in path.images])
        uniq, inv = np.unique(ids, return_inverse=True)
        self.U = U = len(uniq)
        offs = np.cumsum([0] + [len(im.point_ids) for im in path.images])
        #: global point index of each point of each path image
        self.img_g = [inv[offs[i] : offs[i + 1]] for i in range(N + 1)]
        #: row of global point g in image i, or -1
        self.pos = np.full((N + 1, U), -1, np.int64)
        for i, g in enumerate(self.img_g):
            self.pos[i, g] = np.arange(len(g))
        #: membership of global point g in M_i
        self.in_M = np.zeros((N, U), bool)
        for i, pr in enumerate(path.pairs):
            gi = self.img_g[i][np.asarray(pr.idx_i, np.int64)]
            gj = self.img_g[i + 1][np.asarray(pr.idx_ip1, np.int64)]
            if not np.array_equal(gi, gj):
                raise BadInput(
                    f"image path: pair {i}: idx_i and idx_ip1 do not name the same point ids."
                )
            self.in_M[i, gi] = True
        self._subsample_sets()
        # a set smaller than N_M (a weak last pair, say) must still be selectable: then a
        # fraction of it is enough
        sizes = self.in_M.sum(axis=1)
        frac = cfg.small_set_fraction
        self.n_m_eff = np.minimum(cfg.n_m, np.maximum(4, np.floor(frac * sizes))).astype(int)
        n_N = int(np.sum(self.pos[N] >= 0))
        self.n_final_eff = int(min(cfg.final_switch_min_points, max(4, np.floor(frac * n_N))))
        #: last path image holding each point (for the order of entries)
        self.latest = np.max(np.where(self.pos >= 0, np.arange(N + 1)[:, None], -1), axis=0)
        # pixel homographies between path images, l_G_k for all l, k
        Hs = [np.eye(3)] + [pr.i_H_ip1 / pr.i_H_ip1[2, 2] for pr in path.pairs]
        zero_H = [np.eye(3)]
        for i in range(1, N + 1):
            zero_H.append(zero_H[-1] @ Hs[i])
        self.G_path = np.empty((N + 1, N + 1, 3, 3))
        Ks = [np.asarray(im.K, float) for im in path.images]
        for a in range(N + 1):
            for b in range(N + 1):
                H = np.linalg.solve(zero_H[a], zero_H[b])
                G = Ks[a] @ H @ np.linalg.inv(Ks[b])
                self.G_path[a, b] = G / G[2, 2]
        self.K_path = Ks
        # K⁻¹ of the camera and of each path image, for pixel_to_normalised's m = K⁻¹ p
        self._K_inv = np.linalg.inv(self.K)
        self._K_path_inv = [np.linalg.inv(K) for K in Ks]
        self.tracker = KLTTracker(cfg.tracker)
        self.history: list[StepOutput] = []
        #: index t of the camera image ψt being processed (steps done so far)
        self.k = 0
        # tracked set: global index, position, image it entered from, last anchoring step
        self.trk_g = np.zeros(0, np.int64)
        self.trk_uv = np.zeros((0, 2))
        self.trk_src = np.zeros(0, np.int64)
        self.trk_anchor = np.zeros(0, np.int64)
        self.trk_fail = np.zeros(0, np.int64)
        self.tracked_flag = np.zeros(U, bool)
        self.cooldown = np.full(U, -1, np.int64)
        self.G = [None] * (N + 1)
        #: (t_G_i, H source, inliers) of the last step that saw the view (a set with N_M
        #: visible points): what predicts the hidden points while the view is lost
        self._last_good: tuple[list, np.ndarray, np.ndarray] | None = None
        #: the view was lost at the previous step (blind, or no set with N_M visible points)
        self._searching = False
        self._lost_steps = 0  # steps without the view in a row, blind or not
        #: this step's transfers of every path image's kept points (see _transfer_all)
        self._app: tuple[np.ndarray, np.ndarray] | None = None
        self.n_inliers = np.zeros(N + 1, np.int64)
        self.H_src = np.zeros(N + 1, np.int8)
        self.normals = [np.asarray(cfg.normal_hint, float) / np.linalg.norm(cfg.normal_hint)] * (
            N + 1
        )
        self.normal_ref = self._path_normals()
        self.i_star = 0
        self.phase = "potential"
        self.status = "running"
        self.reason = ""
        self._blind = 0
        self._X: list[np.ndarray] = []
        self._best_rank = -1
        self._best_value = np.inf
        self._best_ahead = 0
        self._no_progress = 0
        self._escalated_at = -1
        self.C_free = None
        self.size = None

    def _subsample_sets(self) -> None:
        """Keep at most ``max_points_per_set`` points of each M_i, spread over ψ_i.

        A base image can hold a thousand matched points; a few dozen well spread per set
        are what the potential and the homographies need, and every tracked point costs
        KLT time. Points are taken round-robin from the cells of a grid over ψ_i, in the
        path's order within a cell (deterministic).
        """
        cap = self.cfg.max_points_per_set
        keep = np.zeros(self.U, bool)
        for i in range(self.N):
            g = np.flatnonzero(self.in_M[i])
            if len(g) <= cap:
                keep[g] = True
                continue
            uv = self.path.images[i].points_uv[self.pos[i, g]]
            w, h = self.path.images[i].size
            cell = np.floor(uv[:, 0] * 8 / max(w, 1)).clip(0, 7) * 8 + np.floor(
                uv[:, 1] * 8 / max(h, 1)
            ).clip(0, 7)
            order = np.lexsort((np.arange(len(g)), cell))
            rank = np.empty(len(g), np.int64)
            c_sorted = cell[order]
            start = np.r_[0, np.flatnonzero(np.diff(c_sorted)) + 1]
            within = np.arange(len(g)) - np.repeat(start, np.diff(np.r_[start, len(g)]))
            rank[order] = within
            pick = np.lexsort((cell, rank))[:cap]
            keep[g[pick]] = True
        self.in_M &= keep[None, :]
        self.pos[:, ~keep] = -1
        self.img_g = [g[keep[g]] for g in self.img_g]
        self.rows_kept = [np.sort(self.pos[i, g]) for i, g in enumerate(self.img_g)]
        # the kept points of every path image as (u, v, 1) rows, image after image
        self._kept_off = np.cumsum([0] + [len(r) for r in self.rows_kept])
        self._kept_p = np.ones((int(self._kept_off[-1]), 3))
        #: row of global point g of ψ_i among all images' kept points, or -1
        self._kept_row = np.full((self.N + 1, self.U), -1, np.int64)
        for i, rows in enumerate(self.rows_kept):
            o = self._kept_off[i]
            self._kept_p[o : o + len(rows), :2] = self.path.images[i].points_uv[rows]
            at = np.full(len(self.path.images[i].points_uv), -1, np.int64)
            at[rows] = np.arange(o, o + len(rows))
            g = self.img_g[i]
            self._kept_row[i, g] = at[self.pos[i, g]]

    def _path_normals(self) -> list[np.ndarray]:
        """The plane normal in each path image's frame, from the path's homographies.

        ``i-1_H_i`` decomposes into ``n_i`` (frame i); ψ0's normal is ``R n_1`` from
        ``0_H_1``. The visibility test uses the pair's matched points; among the remaining
        solutions the one nearest ``normal_hint`` is kept.
        """
        hint = np.asarray(self.cfg.normal_hint, float)
        hint = hint / np.linalg.norm(hint)
        out = [hint.copy() for _ in range(self.N + 1)]
        for i, pr in enumerate(self.path.pairs):
            xy_b = pixel_to_normalised(
                self.K_path[i + 1], self.path.images[i + 1].points_uv[pr.idx_ip1]
            )
            xy_a = pixel_to_normalised(self.K_path[i], self.path.images[i].points_uv[pr.idx_i])
            dec = decompose_homography(pr.i_H_ip1, xy_b, hint, xy_a)
            if dec.pure_rotation:
                continue
            out[i + 1] = dec.n / np.linalg.norm(dec.n)
            if i == 0:
                n0 = dec.R @ dec.n
                out[0] = n0 / np.linalg.norm(n0)
        return out

    # ------------------------------------------------------------------ helpers
    def _in_C_free(self, uv: np.ndarray) -> np.ndarray:
        u_m, u_M, v_m, v_M = self.C_free
        return (uv[:, 0] >= u_m) & (uv[:, 0] <= u_M) & (uv[:, 1] >= v_m) & (uv[:, 1] <= v_M)

    def _path_uv(self, i: int, g: np.ndarray) -> np.ndarray:
        return self.path.images[i].points_uv[self.pos[i, g]]

    def _transfer(self) -> tuple[np.ndarray, np.ndarray]:
        """The kept points of every ψ_i in the current image by t_G_i and the visibility rule
        (:func:`appearance_ok`), (k, 2) and (k,), rows as :attr:`_kept_row`; NaN and False
        for images without a t_G_i. Computed once per step, in one batch: the same values
        as image by image, without a dozen small arrays per image.
        """
        if self._app is None:
            self._app = self._transfer_all()
        return self._app

    def _transfer_all(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_transfer`'s arrays, computed."""
        todo = [j for j in range(self.N + 1) if self.G[j] is not None]
        off = self._kept_off
        n = np.array([off[j + 1] - off[j] for j in todo], np.int64)
        q = np.empty((int(n.sum()), 3))
        k = 0
        for j, nj in zip(todo, n, strict=True):
            # homography_jacobians' q = p @ G.T on image j's (u, v, 1) rows
            q[k : k + nj] = self._kept_p[off[j] : off[j + 1]] @ np.asarray(self.G[j], float).T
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
                f"servo.c_free_margin_px: {self.cfg.c_free_margin_px} leaves no free area in a "
                f"{w}x{h} image."
            )
        im0 = self.path.images[0]
        if im0.image.shape[:2] != (h, w):
            raise BadInput(
                f"image path: ψ0 is {im0.image.shape[1]}x{im0.image.shape[0]} but the camera "
                f"gives {w}x{h} images."
            )
        # paper: the points known in ψ0 that lie in C_free are tracked from the start (the
        # other images' points projected into ψ0 enter through the usual prediction step)
        g0 = self.img_g[0]
        uv0 = im0.points_uv[self.pos[0, g0]]
        keep = self._in_C_free(uv0)
        self._add_tracked(g0[keep], uv0[keep], np.zeros(int(keep.sum()), np.int64))
        self.tracker.set_reference(im0.image)

    def _add_tracked(self, g, uv, src) -> None:
        self.trk_g = np.concatenate([self.trk_g, g])
        self.trk_uv = np.concatenate([self.trk_uv, uv])
        self.trk_src = np.concatenate([self.trk_src, src])
        self.trk_anchor = np.concatenate([self.trk_anchor, np.full(len(g), self.k)])
        self.trk_fail = np.concatenate([self.trk_fail, np.zeros(len(g), np.int64)])
        self.tracked_flag[g] = True

    def _keep_tracked(self, keep: np.ndarray) -> None:
        self.tracked_flag[self.trk_g[~keep]] = False
        self.trk_g = self.trk_g[keep]
        self.trk_uv = self.trk_uv[keep]
        self.trk_src = self.trk_src[keep]
        self.trk_anchor = self.trk_anchor[keep]
        self.trk_fail = self.trk_fail[keep]

    # ------------------------------------------------------------------ step 2
    def _fit(self, dst: np.ndarray, src: np.ndarray, all_points: bool):
        """``dst_G_src`` from tracked points: least squares (on at most ``max_fit_points``
        spread points), accepted if every point transfers within the threshold, else the
        configured robust estimator on all points. Returns (G or None, inliers)."""
        cfg = self.cfg
        n = len(dst)
        sub = np.arange(n)
        if not all_points and n > cfg.max_fit_points:
            sub = _spread(n, cfg.max_fit_points)
        G, _ = cv2.findHomography(src[sub], dst[sub], 0)
        if G is not None and np.all(np.isfinite(G)) and abs(G[2, 2]) > 1e-12:
            G = G / G[2, 2]
            err = np.linalg.norm(apply_homography(G, src) - dst, axis=1)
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
        rows = self.pos[i, self.trk_g]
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
        lo = max(0, self.i_star - cfg.direct_window[0])
        hi = min(N, self.i_star + cfg.direct_window[1])
        wanted = set(range(lo, hi + 1)) | {N}
        self.G = [None] * (N + 1)
        self._app = None
        self.H_src = np.zeros(N + 1, np.int8)
        self.n_inliers = np.zeros(N + 1, np.int64)
        outlier = np.zeros(len(self.trk_g), bool)
        for i in sorted(wanted):
            rows = self.pos[i, self.trk_g]
            m = rows >= 0
            if m.sum() < cfg.n_h:
                continue
            idx = np.flatnonzero(m)
            src = self.path.images[i].points_uv[rows[m]]
            G, inl = self._fit(self.trk_uv[m], src, all_points=(i == N and self.phase == "final"))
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
            G = self.G[l] @ self.G_path[l, i]
            self.G[i] = G / G[2, 2]
            self.H_src[i] = H_COMPOSED
        if outlier.any():
            self._keep_tracked(~outlier)

    # ------------------------------------------------------------------ step 3
    def _visibility(self) -> np.ndarray:
        """Per tracked point and path image: visible (member and scale rule), (n, N+1)."""
        rows = self._kept_row[:, self.trk_g].T  # (n, N+1); images without t_G_i: ok False
        return (rows >= 0) & self._transfer()[1][rows]

    def _anchor(self, image: np.ndarray) -> None:
        cfg = self.cfg
        n = len(self.trk_g)
        if n == 0:
            return
        budget = cfg.anchor_per_step if self.phase == "potential" else cfg.anchor_per_step_final
        if self.k % cfg.anchor_every:
            return
        if self.phase == "final" and self.H_src[self.N] == H_DIRECT:
            # the final law reads t_H_N: locate ψN's points on ψN's own templates, so that at
            # the goal (current image = ψN) they sit exactly on their ψN coordinates
            inN = self.pos[self.N, self.trk_g] >= 0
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
                if self.H_src[l] == H_DIRECT and self.pos[l, self.trk_g[oldest]] >= 0
            ]  # fmt: skip
            if not holders:
                self.trk_anchor[oldest] = self.k
                return
            j = holders[-1]
            self.trk_src[oldest] = j
        same = np.flatnonzero(self.trk_src == j)
        sel = same[np.argsort(self.trk_anchor[same], kind="stable")[:budget]]
        uv_i = self._path_uv(j, self.trk_g[sel])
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
        cfg, N = self.cfg, self.N
        tracker_cfg = cfg.tracker
        if blind:
            # predictions from the last homographies may be several pixels off: search wider
            tracker_cfg = dataclasses.replace(tracker_cfg, search_px=cfg.blind_search_px)
        excess = len(self.trk_g) + cfg.max_entries_per_step - cfg.max_tracked
        if excess > 0:
            # at the cap: the points of sets already passed (no image beyond i*) make room
            old = np.flatnonzero(self.latest[self.trk_g] <= self.i_star)
            if len(old):
                drop = old[np.argsort(self.latest[self.trk_g[old]], kind="stable")[:excess]]
                keep = np.ones(len(self.trk_g), bool)
                keep[drop] = False
                self._keep_tracked(keep)
        room = min(cfg.max_entries_per_step, cfg.max_tracked - len(self.trk_g))
        if room <= 0:
            return
        # preferred source image per point: direct ones by inliers, then composed ones near i*
        lo, hi = self.i_star - cfg.entry_window[0], self.i_star + cfg.entry_window[1]
        order = sorted(
            (i for i in range(N + 1) if self.G[i] is not None and (lo <= i <= hi or i == N)),
            key=lambda i: (
                # in the final phase ψN's points are located on ψN's own templates
                not (self.phase == "final" and i == N),
                self.H_src[i] != H_DIRECT,
                -self.n_inliers[i],
                abs(i - self.i_star - 1),
            ),
        )
        if not order:
            return
        # the points of the images in that order; a free point (untracked, not cooling down,
        # not only of passed images) is taken from the first image holding it: the preferred
        # image decides, even if the point is not visible there
        g = np.concatenate([self.img_g[i] for i in order])
        src = np.repeat(np.array(order, np.int64), [len(self.img_g[i]) for i in order])
        free = ~self.tracked_flag[g] & (self.cooldown[g] <= self.k)
        free &= self.latest[g] >= self.i_star
        at = np.flatnonzero(free)
        _, first = np.unique(g[at], return_index=True)
        at = at[np.sort(first)]
        g, src = g[at], src[at]
        uv_all, ok_all = self._transfer()
        rows = self._kept_row[src, g]
        uv, ok = uv_all[rows], ok_all[rows]
        ok &= self._in_C_free(uv)
        if not ok.any():
            return
        g, uv, src = g[ok], uv[ok], src[ok]
        # the furthest points along the path first
        pick = np.argsort(-self.latest[g], kind="stable")[:room]
        g, uv, src = g[pick], uv[pick], src[pick]
        for i in np.unique(src):
            m = src == i
            uv_i = self._path_uv(int(i), g[m])
            uv_r, ok, _ = refine_entering_points(
                image, uv[m], self.path.images[int(i)].image, uv_i, self.G[int(i)], tracker_cfg
            )
            gm = g[m]
            self.cooldown[gm[~ok]] = self.k + cfg.entry_cooldown_steps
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

    def _view_lost(self, blind: bool) -> None:
        """A step without the view, the camera standing still: ``blind`` (no direct t_G_i)
        fails 'lost' after ``max_blind_steps`` such steps in a row; a hold with direct
        t_G_i but no M_i with N_M visible points counts as a step without progress, and
        fails 'lost' once there were ``stall_steps`` of those."""
        cfg = self.cfg
        self._searching = True
        self._lost_steps += 1
        if blind:
            self._blind += 1
            if self._blind > cfg.max_blind_steps:
                self.status = "failed"
                self.reason = (
                    f"lost: no path image has {cfg.n_h} tracked points for {self._blind} steps"
                )
            return
        self._blind = 0
        self._no_progress += 1
        if self._no_progress >= cfg.stall_steps:
            self.status = "failed"
            self.reason = (
                f"lost: no matching set has N_M = {cfg.n_m} visible points, {self._lost_steps} "
                f"steps without the view ({self._no_progress} without progress)"
            )

    # ------------------------------------------------------------------ steps 5-7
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
        H = euclidean_from_pixel(self.G[i], self.K, self.K_path[i])
        rows = self.pos[i, self.trk_g]
        m = np.flatnonzero(rows >= 0)
        m = m[_spread(len(m), min(len(m), 16))] if len(m) else m
        # pixel_to_normalised with the inverses computed once
        xy_b = apply_homography(self._K_path_inv[i], self.path.images[i].points_uv[rows[m]])
        xy_a = apply_homography(self._K_inv, self.trk_uv[m])
        dec = decompose_homography(H, xy_b if len(xy_b) else None, self.normals[i], xy_a)
        if np.linalg.norm(dec.t_over_d) < self.cfg.fixed_normal_below:
            R, t = decompose_with_normal(H, self.normal_ref[i])
            return dataclasses.replace(dec, R=R, t_over_d=t, n=self.normal_ref[i].copy())
        self.normals[i] = dec.n
        return dec

    def _attracted(self, escalate: bool = False) -> tuple[np.ndarray, list[int]]:
        """Predicted positions of the points to attract (outside C_free), and the sets used."""
        cfg, N = self.cfg, self.N
        out, sets = [], []
        total = 0
        # without progress for a while (a local minimum: M_{i*} cannot all be brought into
        # C_free from here), the next set is attracted instead of it
        j = min(self.i_star + 1, N - 1) if escalate else self.i_star
        while j <= N - 1:
            g = np.flatnonzero(self.in_M[j] & ~self.tracked_flag)
            if self.G[j + 1] is not None and len(g):
                uv, _, w = homography_jacobians(self.G[j + 1], self._path_uv(j + 1, g))
                ok = (w > 0) & ~self._in_C_free(uv)
                if ok.any():
                    out.append(uv[ok])
                    total += int(ok.sum())
            sets.append(j)
            if total >= max(cfg.next_set_min_outside, 1) or cfg.next_set_min_outside == 0:
                break
            j += 1
        uv = np.concatenate(out) if out else np.zeros((0, 2))
        return uv, sets

    def _progress(self, rank: int, value: float, ahead: int = 0) -> None:
        """Stall detector: progress is a higher rank (i*), a value (V, or |X_t|) below its
        best by ``stall_min_progress``, or more visible points of the sets ahead."""
        c = self.cfg
        if rank > self._best_rank:
            self._best_rank, self._best_value, self._no_progress = rank, value, 0
            self._best_ahead = ahead
            return
        if rank == self._best_rank:
            better = value < self._best_value * (1 - c.stall_min_progress)
            more = ahead > self._best_ahead
            self._best_value = min(self._best_value, value)
            self._best_ahead = max(self._best_ahead, ahead)
            if better or more:
                self._no_progress = 0
                return
        self._no_progress += 1

    def _pp_in_psi0(self) -> np.ndarray:
        direct = [i for i in range(self.N + 1) if self.H_src[i] == H_DIRECT]
        if not direct:
            return np.full(2, np.nan)
        d = max(direct, key=lambda i: self.n_inliers[i])
        G = self.G_path[0, d] @ np.linalg.inv(self.G[d])
        return apply_homography(G, self.K[:2, 2][None])[0]

    def overlap_N(self) -> float:
        """Fraction of ψN's border, predicted in ψt by t_G_N, that lies inside the image."""
        if self.G[self.N] is None:
            return 0.0
        wN, hN = self.path.images[self.N].size
        border = np.array([[-0.5, -0.5], [wN - 0.5, -0.5], [wN - 0.5, hN - 0.5], [-0.5, hN - 0.5]])
        _, _, w = homography_jacobians(self.G[self.N], border)
        if np.any(w <= 0):
            return 0.0
        return _polygon_overlap(apply_homography(self.G[self.N], border), *self.size)

    # ------------------------------------------------------------------ the step
    def perceive(self, image_t: np.ndarray) -> Perception:
        """Steps 1-3 of §III-B on the camera image ψt: track, fit or compose t_G_i, re-anchor,
        let predicted points enter C_free, update the sets V_i and drop what left them.

        The direct fits are made for i near :attr:`i_star` (``direct_window``): a caller
        with its own notion of progress along the path sets it first. When blind (no direct
        t_G_i) the last good homographies keep predicting the entries, the blind step is
        counted (``max_blind_steps``, status "failed" past it) and the camera must stop.
        """
        N = self.N
        t0 = time.perf_counter()
        if self.k == 0:
            self._init(image_t)
        # 1. tracking
        if len(self.trk_g):
            uv, ok = self.tracker.track(image_t, self.trk_uv)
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
            self._view_lost(blind=True)
            tm = {"track": (t1 - t0 + t3 - t2) * 1e3, "homographies": (t2 - t1) * 1e3}
            return Perception(True, np.zeros((0, N + 1), bool), np.zeros(N, np.int64), tm)
        # 3. re-anchoring, entries, then visibility and removal
        self._anchor(image_t)
        if self._searching:
            self._search(image_t)
        else:
            self._enter(image_t)
        t3 = time.perf_counter()
        inside = self._in_C_free(self.trk_uv)
        vis = self._visibility()
        keep = inside & vis.any(axis=1)
        # points only of images already passed leave the tracked set
        keep &= self.latest[self.trk_g] >= self.i_star
        self._keep_tracked(keep)
        vis = vis[keep]
        if self.phase == "final" and self.H_src[N] == H_DIRECT:
            # the final law reads t_H_N: fit it again on the positions just re-anchored
            bad = self._refit(N)
            if bad is not None:
                vis = vis[~bad]
        counts = np.count_nonzero(vis[:, :N] & self.in_M[:, self.trk_g].T, axis=0)
        t4 = time.perf_counter()
        tm = {"track": (t1 - t0 + t3 - t2) * 1e3, "homographies": (t2 - t1 + t4 - t3) * 1e3}
        return Perception(False, vis, counts, tm)

    def view_regained(self) -> None:
        """This step saw the view: its homographies become the last good ones (those that
        predict the hidden points if the view is lost again)."""
        self._blind = self._lost_steps = 0
        self._searching = False
        self._last_good = (list(self.G), self.H_src.copy(), self.n_inliers.copy())

    def final_step(self, p: Perception) -> FinalStep:
        """Step 7 of §III-B: the 2.5D law F_a = -ε X_t on the decomposition of t_H_N.

        Converged (status "converged", zero twist) once the mean of the last
        ``final_hold_steps`` estimates of X_t has |t/d| ≤ ``final_tol_translation`` and an
        angle ≤ ``final_tol_rotation_deg``: image noise makes a single estimate of a
        near-identity pose jitter by ~0.02°. Fails "lost" when ψN's points left the view.
        """
        cfg, N = self.cfg, self.N
        nN = int(p.visible[:, N].sum())
        if self.H_src[N] == H_NONE or nN < 4:
            self.status, self.reason = "failed", "lost: ψN's points left the view"
            return FinalStep(np.zeros(6), np.nan, np.nan, np.nan, nN, lost=True)
        dec = self.decompose(N)
        tu = theta_u(dec.R)
        tilt = plane_tilt_deg(dec)
        err = float(np.linalg.norm(np.r_[dec.t_over_d, tu]))
        self._X.append(np.r_[dec.t_over_d, tu])
        self._X = self._X[-cfg.final_hold_steps :]
        X_mean = np.mean(self._X, axis=0)
        within = (
            len(self._X) >= cfg.final_hold_steps
            and np.linalg.norm(X_mean[:3]) <= cfg.final_tol_translation
            and np.degrees(np.linalg.norm(X_mean[3:])) <= cfg.final_tol_rotation_deg
        )
        twist_s = final_law(dec.R, dec.t_over_d, cfg.final_gain)
        if within:
            self.status, self.reason = "converged", "converged"
            twist_s = np.zeros(6)
        return FinalStep(twist_s, err, float(np.linalg.norm(X_mean)), tilt, nN)

    def step(self, image_t: np.ndarray) -> StepOutput:
        """Process the camera image ψt (grey uint8) and return the commanded twist."""
        cfg, N = self.cfg, self.N
        if self.status != "running":
            return self.record(np.zeros(6), np.zeros(6), 0.0, 0, 0, np.nan, np.nan, 0.0, {})
        p = self.perceive(image_t)
        tm = p.timings
        t4 = time.perf_counter()
        if p.blind:
            tm["control"] = 0.0
            self.k += 1
            return self.record(np.zeros(6), np.zeros(6), np.nan, 0, 0, np.nan, np.nan, 0.0, tm)
        vis, counts = p.visible, p.visible_in_M
        # 4. i*: the largest i whose M_i has >= N_M visible points
        good = np.flatnonzero(counts >= self.n_m_eff)
        if not len(good) and self.phase == "potential" and self._last_good is not None:
            # the view is lost although a few points are left (an occluder covers most of
            # it): moving on homographies fitted to that strip would take the camera away
            # from where the last good ones predict the hidden points; stop, keep i*, search
            tm["control"] = 0.0
            self._view_lost(blind=False)
            self.k += 1
            n_sel = int(counts[self.i_star])
            return self.record(
                np.zeros(6), np.zeros(6), np.nan, n_sel, 0, np.nan, np.nan, 0.0, tm, p.V_sizes
            )
        self.view_regained()
        if len(good):
            self.i_star = int(good[-1])
        elif counts.max(initial=0) > 0:
            self.i_star = int(np.argmax(counts))
        i_star = self.i_star
        V_sizes = p.V_sizes
        # 7. switch to the final law when close to ψN
        overlap = self.overlap_N()
        nN = int(V_sizes[N])
        if self.i_star != self._escalated_at:
            self._escalated_at = -1
        if (
            self.phase == "potential"
            and cfg.next_set_min_outside > 0
            and self._escalated_at < 0
            and self._no_progress >= cfg.stall_steps // 2
        ):
            # a local minimum: attract the next set from now on (until i* changes), with a
            # fresh stall budget since V now measures other points
            self._escalated_at = self.i_star
            self._no_progress, self._best_value, self._best_ahead = 0, np.inf, 0
        stuck = self._escalated_at >= 0
        att_uv, _ = (
            self._attracted(escalate=stuck) if self.phase == "potential" else (np.zeros((0, 2)), [])
        )
        if (
            self.phase == "potential"
            and self.H_src[N] == H_DIRECT
            and nN >= self.n_final_eff
            and (
                overlap >= cfg.final_switch_overlap
                or (i_star == N - 1 and (len(att_uv) == 0 or stuck))
            )
        ):
            # close to ψN: most of its border in view, or the last set has nothing left to
            # attract (or cannot be brought further in) while enough of ψN's points are seen
            self.phase = "final"
            self._best_rank, self._best_value, self._no_progress = -1, np.inf, 0
            logger.debug("step %d: switch to the final law (overlap %.2f)", self.k, overlap)
        V = 0.0
        final_err = np.nan
        tilt = np.nan
        twist_s = np.zeros(6)
        if self.phase == "potential":
            j = min(i_star + 1, N)
            dec = self.decompose(j)
            tilt = plane_tilt_deg(dec)
            if len(att_uv):
                V, grad = visibility_potential(att_uv, self.C_free, cfg.k, cfg.t)
                xy = apply_homography(self._K_inv, att_uv)  # pixel_to_normalised
                rho = rho_ratios(dec, xy)
                ok = np.isfinite(rho) & (rho > 0)
                if ok.any():
                    twist_s = potential_force(
                        xy[ok],
                        rho[ok],
                        grad_uv_to_xy(grad[ok], self.K),
                        cfg.gain,
                        cfg.damping,
                        weights=cfg.dof_weights,
                    )
            if cfg.appearance_gain > 0:
                twist_s = twist_s + appearance_twist(
                    dec.R, dec.t_over_d, dec.n, cfg.appearance_gain
                )
            # visible points of M_{i*} and the sets beyond: they grow as the camera advances
            ahead = int(np.sum(vis.any(axis=1) & (self.latest[self.trk_g] > i_star)))
            self._progress(i_star, V, ahead)
        else:
            fin = self.final_step(p)
            twist_s, final_err, tilt = fin.twist_scaled, fin.error, fin.tilt_deg
            if not fin.lost:
                # progress on the mean of the last estimates, as convergence
                self._progress(N, fin.mean_error)
        if self.status == "running" and self._no_progress >= cfg.stall_steps:
            self.status = "failed"
            what = f"V={V:.3g}" if self.phase == "potential" else f"|X_t|={final_err:.3g}"
            self.reason = (
                f"stall: no progress for {self._no_progress} steps in the {self.phase} phase "
                f"(i*={i_star}, {what}, {len(att_uv)} points to attract)"
            )
        if self.status != "running":
            twist_s = np.zeros(6)
        twist = np.r_[cfg.plane_distance_m * twist_s[:3], twist_s[3:]]
        tm["control"] = (time.perf_counter() - t4) * 1e3
        n_sel = (
            int(counts[i_star])
            if self.phase == "potential"
            else int(np.sum(vis[:, N] & self.in_M[N - 1, self.trk_g]))
        )
        self.k += 1
        return self.record(
            twist,
            twist_s,
            V,
            n_sel,
            len(att_uv),
            final_err,
            tilt,
            overlap,
            tm,
            V_sizes,
            att_uv,
        )

    def record(
        self,
        twist,
        twist_s,
        V,
        n_sel,
        n_att,
        final_err,
        tilt,
        overlap,
        tm,
        V_sizes=None,
        att_uv=None,
    ) -> StepOutput:
        """Append this step's :class:`StepOutput` to :attr:`history` and return it.

        ``twist`` (v [m/s], ω), ``twist_s`` (v/d, ω), the potential ``V``, the visible
        points of the selected set ``n_sel``, the attracted points ``n_att``, |X_t|
        ``final_err``, the estimated ``tilt`` (°), ψN's ``overlap``, the timings ``tm``
        (ms), |V_i| ``V_sizes`` and the positions ``att_uv`` shown as attracted/desired.
        """
        out = StepOutput(
            twist=np.asarray(twist, float),
            twist_scaled=np.asarray(twist_s, float),
            phase=self.phase,
            status=self.status,
            reason=self.reason,
            i_star=self.i_star,
            n_tracked=len(self.trk_g),
            V_sizes=np.zeros(self.N + 1, np.int64) if V_sizes is None else V_sizes,
            H_source=self.H_src.copy(),
            potential=float(V),
            n_visible_selected=int(n_sel),
            n_attracted=int(n_att),
            final_error=float(final_err),
            pp_in_psi0=self._pp_in_psi0(),
            tilt_deg=float(tilt),
            overlap_N=float(overlap),
            timings=tm,
            tracked_uv=self.trk_uv.copy(),
            attracted_uv=None if att_uv is None else np.asarray(att_uv).copy(),
        )
        self.history.append(out)
        return out
