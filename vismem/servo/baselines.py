"""The paper's two baselines (§IV-A): image-based visual servoing along the image path.

Both share the proposed controller's front end, so that the three methods see
the same thing: the same KLT tracking with forward–backward check, the same
homographies ``t_G_i`` (direct from ≥ N_h tracked points, else composed), the
same predicted entries refined on their path image, the same C_free and
visibility rule, and the same final convergence to ψN (the 2.5D law of
:func:`vismem.control.final_law` on ``t_H_N`` with the potential's gain,
tolerances and convergence rule: the mean of the last ``final_hold_steps``
estimates of X_t within both tolerances). They are subclasses of
:class:`~vismem.servo.controller.PotentialController` that call its public steps
— :meth:`~vismem.servo.controller.PotentialController.perceive` (steps 1–3) and
:meth:`~vismem.servo.controller.PotentialController.final_step` (step 7) — and
replace its steps 4–6 (i*, potential, force) by IBVS towards the path images;
every front-end option is read from the
:class:`~vismem.servo.controller.PotentialConfig` passed as ``shared``.

``ibvs-sequential`` (:class:`IBVSSequentialController`, the paper's reference
[18]). Offline, each ``i_H_{i+1}`` of the path is decomposed into
``(i_R_{i+1}, i_t_{i+1}/d, n)``; segment i is the camera frame F_s moving from
ψi (σ = 0) to ψ{i+1} (σ = 1) by geodesic rotation ``i_R_s = exp(σ θu)`` and a
straight scaled translation ``i_t_s/d = σ t/d``, over a duration set by the
motion's size and the configured speeds, with σ(τ) a smooth-step (zero speed at
both ends) or linear profile. Online, the points of M_i are tracked and driven
to their planned positions ``s*(τ) = π(s_H_{i+1} m_{i+1})``, the homography the
planned camera would see (``s_H_b = s_R_b + (s_t_b/d) nᵀ``), by

    (v/d, ω) = -λ L⁺ (s - s*(τ)) + σ̇ (i_R_sᵀ t/d, θu),

IBVS plus the planned motion as feed-forward. When the plan of segment i has
run out, IBVS alone holds s* = the points' positions in ψ{i+1} until their
RMS error is within ``reach_tol_px``; only then does segment i+1 start. After
the last segment's plan the 2.5D law converges onto ψN. Because the planned
trajectory turns the camera, this baseline survives the 180° rotations of
experiment B — by making them.

``ibvs-switching`` (:class:`IBVSSwitchingController`, the paper's second
baseline). IBVS drives the tracked points of M_i to their positions in ψ{i+1}
(no plan, no feed-forward); as soon as enough points of M_{i+1} (those that
define the next servoing) are visible it switches to ψ{i+2}. On the last set it
servoes towards ψN until the potential's final-law condition holds (ψN's
border overlaps the image enough, ≥ ``final_switch_min_points`` points of ψN,
``t_H_N`` direct), then the 2.5D law. Plain IBVS has the classic behaviour on
a rotation of 180° about the optical axis: the points head straight for their
targets through the image centre and the camera retreats along its axis
instead of turning. That is recorded as the failure it causes (``lost`` when
the points can no longer be followed, ``stall``, robot limit or max steps), not
tuned away.

Interaction matrix: ``L = [S Q]`` of the current points with ρ = Z/d from the
decomposition of the current ``t_H_{i+1}`` (paper eq. 1), the classic
"current" IBVS; ``desired`` (ρ* at s*) and ``mean`` (½(L + L*)) are options.
The scaled twist is made metric with the configured plane distance d̂, as for
the potential. Neither controller reads simulator ground truth.

Per-step record: the same :class:`~vismem.servo.controller.StepOutput` as the
potential (``phase`` = ``"ibvs"`` then ``"final"``, ``i_star`` = the segment i,
``potential`` NaN, ``n_visible_selected`` = the points servoed,
``attracted_uv`` = their desired positions s* in pixels), extended as
:class:`BaselineStep` by the IBVS error, the plan fraction σ and the segment's
target.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np

from vismem.control import damped_pinv
from vismem.geometry import (
    decompose_homography,
    interaction_matrix_scaled,
    normalised_to_pixel,
    pixel_to_normalised,
    rho_ratios,
    so3_exp,
    theta_u,
)
from vismem.log import logger
from vismem.options import option
from vismem.path import ImagePath
from vismem.servo.controller import (
    H_DIRECT,
    PotentialConfig,
    PotentialController,
    StepOutput,
    plane_tilt_deg,
)

Interaction = Literal["current", "desired", "mean"]

#: rotations within this of a half turn may be planned either way round (rad)
HALF_TURN_TIE_RAD = math.radians(1.0)


# --------------------------------------------------------------------------- options
@dataclass(frozen=True)
class IBVSSequentialConfig:
    """``ibvs-sequential``: planned trajectory between consecutive path images, tracked by IBVS."""

    gain: float = option(1.0, doc="λ of the IBVS feedback -λ L⁺ (s - s*(τ))", unit="1/s", min=0.0)
    damping: float = option(
        0.0,
        doc="μ of a damped pseudo-inverse (relative, as the potential's); 0 = the plain "
        "pseudo-inverse of classic IBVS",
        min=0.0,
    )
    interaction: Interaction = option(
        "current",
        doc="L at the current points with ρ from t_H_{i+1} (current), at s*(τ) with the "
        "plan's ρ (desired), or their mean",
    )
    feedforward: bool = option(True, doc="add the planned camera motion to the IBVS feedback")
    linear_speed_mps: float = option(
        0.02,
        doc="mean planned linear speed along a segment (|t/d| × d̂ / duration)",
        unit="m/s",
        min=1e-6,
    )
    angular_speed_deg_s: float = option(
        15.0, doc="mean planned angular speed along a segment", unit="deg/s", min=1e-6
    )
    min_duration_s: float = option(1.0, doc="shortest planned segment", unit="s", min=0.0)
    profile: Literal["smooth", "linear"] = option(
        "smooth",
        doc="time law of σ along a segment: smooth step 3σ²-2σ³ (zero speed at both ends) "
        "or constant speed",
    )
    reach_tol_px: float = option(
        1.0,
        doc="ψ_{i+1} is reached when the RMS error of M_i's points to their positions in "
        "ψ_{i+1} is below this",
        unit="px",
        min=0.0,
    )
    reach_hold_steps: int = option(
        2, doc="consecutive steps within reach_tol_px to count ψ_{i+1} as reached", min=1
    )
    min_points: int = option(
        6, doc="fewer servoed points than this for max_blind_steps steps: fail 'lost'", min=4
    )
    stall_steps: int = option(
        100,
        doc="fail 'stall' after this many steps past the plan without the error falling",
        min=1,
    )
    stall_min_progress: float = option(
        0.01,
        doc="progress = the error falls below (1 - this) of its value at the last progress",
        min=0.0,
    )


@dataclass(frozen=True)
class IBVSSwitchingConfig:
    """``ibvs-switching``: IBVS to the next path image, switching early to the one after."""

    gain: float = option(1.0, doc="λ of the IBVS law -λ L⁺ (s - s*)", unit="1/s", min=0.0)
    damping: float = option(
        0.0, doc="μ of a damped pseudo-inverse (relative); 0 = plain pseudo-inverse", min=0.0
    )
    interaction: Interaction = option(
        "current",
        doc="L at the current points with ρ from t_H_{i+1} (current), at s* with ρ* "
        "(desired), or their mean",
    )
    # the paper's rule is "as soon as enough points defining the next servoing are
    # visible"; the only "enough" it defines for a set is N_M (the potential's i* rule), so
    # the baseline uses the same count and no fraction (docs/EXPERIMENT-A.md: the fraction
    # decides experiment A's ordering, 1341 px at 0 to 1508 px at 0.5 on the paper task)
    switch_min_points: int = option(
        20,
        doc="switch to ψ_{i+2} when at least this many points of M_{i+1} are visible "
        "(the potential's N_M by default)",
        min=4,
    )
    switch_min_fraction: float = option(
        0.0,
        doc="… and at least this fraction of M_{i+1} is visible (those inside C_free of the "
        "current view); 0: the count alone",
        min=0.0,
        max=1.0,
    )
    min_points: int = option(
        6, doc="fewer servoed points than this for max_blind_steps steps: fail 'lost'", min=4
    )
    stall_steps: int = option(
        100,
        doc="fail 'stall' after this many steps without the error falling or a switch",
        min=1,
    )
    stall_min_progress: float = option(
        0.01,
        doc="progress = the error falls below (1 - this) of its value at the last progress",
        min=0.0,
    )


# --------------------------------------------------------------------------- record
@dataclass
class BaselineStep(StepOutput):
    """A baseline's :class:`StepOutput` plus what IBVS did."""

    #: RMS distance of the servoed points to their desired positions s*, pixels
    ibvs_error_px: float = math.nan
    #: planned fraction σ of the current segment (ibvs-sequential; NaN otherwise)
    plan_sigma: float = math.nan
    #: the path image the IBVS is driving to (i + 1), N in the final phase
    target: int = -1


# --------------------------------------------------------------------------- plan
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
        return so3_exp(sigma * self.theta_u), sigma * self.t_over_d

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


def _profile(kind: str, x: float) -> tuple[float, float]:
    """σ and dσ/dx of the time law on x = τ / T ∈ [0, 1]."""
    x = min(max(x, 0.0), 1.0)
    if kind == "linear":
        return x, 1.0 if x < 1.0 else 0.0
    return x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x)


# --------------------------------------------------------------------------- the shared part
class _IBVSAlongPath(PotentialController):
    """Front end of the potential (tracking, homographies, entries), IBVS instead of steps 4-6."""

    method = "ibvs"

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg,
        shared: PotentialConfig | None = None,
    ):
        super().__init__(path, K_camera, shared or PotentialConfig())
        self.bcfg = cfg
        # the shared machinery keys its path-phase behaviour on "potential"; the record says
        # "ibvs" (see _out)
        #: current segment i: servo M_i towards ψ{i+1}
        self.segment = 0
        self._stall_rank = -1
        self._stall_ref = np.inf
        self._stall_count = 0
        self._few = 0
        #: (segment, step it started, step ψ{i+1} was reached or -1)
        self.segment_log: list[list[int]] = [[0, 0, -1]]

    def _servo_points(self, vis: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Tracked rows of M_i's points visible as points of ψ{i+1}, and their rows in ψ{i+1}."""
        m = vis[:, i + 1] & self.in_M[i, self.trk_g]
        rows = np.flatnonzero(m)
        return rows, self.pos[i + 1, self.trk_g[rows]]

    # -------------------------------------------------------------- IBVS
    def _ibvs(
        self, j: int, rows: np.ndarray, xy_star: np.ndarray, rho_star: np.ndarray | None
    ) -> tuple[np.ndarray, float]:
        """Scaled twist -λ L⁺ (x - x*) for tracked ``rows`` towards normalised ``xy_star``.

        Returns (twist (v/d, ω), RMS error in pixels). ρ of the current points
        comes from the decomposition of ``t_H_j``.
        """
        c = self.bcfg
        xy = pixel_to_normalised(self.K, self.trk_uv[rows])
        e = xy - xy_star
        err_px = float(np.sqrt(np.mean(np.sum((e * self.K[[0, 1], [0, 1]]) ** 2, axis=1))))
        kind = c.interaction
        if rho_star is None or not np.all(np.isfinite(rho_star)):
            kind = "current"
        L = None
        if kind in ("current", "mean"):
            dec = self.decompose(j)
            rho = rho_ratios(dec, xy)
            if np.all(np.isfinite(rho)) and np.all(rho > 0):
                L = interaction_matrix_scaled(xy, rho)
            elif rho_star is not None:
                kind = "desired"
            else:
                return np.zeros(6), err_px
        if kind in ("desired", "mean"):
            Ls = interaction_matrix_scaled(xy_star, rho_star)
            L = Ls if L is None or kind == "desired" else 0.5 * (L + Ls)
        Lp = damped_pinv(L, c.damping) if c.damping > 0 else np.linalg.pinv(L)
        return -c.gain * (Lp @ e.reshape(-1)), err_px

    def _tilt(self, j: int) -> float:
        if self.G[j] is None:
            return math.nan
        return plane_tilt_deg(self.decompose(j))

    # -------------------------------------------------------------- step 7 (shared)
    def _enter_final(self) -> None:
        self.phase = "final"
        self.segment = self.N - 1
        self._stall_rank, self._stall_ref, self._stall_count = -1, np.inf, 0
        logger.debug("%s step %d: final 2.5D law", self.method, self.k)

    # -------------------------------------------------------------- failures
    def _stall(self, rank: int, value: float, what: str) -> None:
        c = self.bcfg
        if rank > self._stall_rank or value < self._stall_ref * (1.0 - c.stall_min_progress):
            self._stall_rank, self._stall_ref, self._stall_count = rank, value, 0
            return
        self._stall_count += 1
        if self._stall_count >= c.stall_steps and self.status == "running":
            self.status = "failed"
            self.reason = (
                f"stall: no progress for {self._stall_count} steps in the "
                f"{'final' if self.phase == 'final' else 'ibvs'} phase "
                f"(segment {self.segment} → ψ{self.segment + 1}, {what}={value:.3g})"
            )

    def _too_few(self, n: int) -> bool:
        """Count steps with fewer than ``min_points`` servoed points; fail 'lost' past the limit."""
        if n >= self.bcfg.min_points:
            self._few = 0
            return False
        self._few += 1
        if self._few > self.cfg.max_blind_steps:
            self.status = "failed"
            self.reason = (
                f"lost: fewer than {self.bcfg.min_points} points of M_{self.segment} visible "
                f"for {self._few} steps (servoing towards ψ{self.segment + 1})"
            )
        return True

    # -------------------------------------------------------------- the step
    def _on_blind(self) -> None:
        """Called on a step without any direct t_G_i (the camera does not move)."""

    def _path_phase(self, vis: np.ndarray) -> tuple[np.ndarray, float, float, int, np.ndarray]:
        """Steps 4-6 of the baseline: (scaled twist, error px, σ, servoed points, s* uv)."""
        raise NotImplementedError

    def _close_to_N(self, vis: np.ndarray) -> bool:
        """The potential's condition for the final law (t_H_N direct, enough of ψN, overlap)."""
        cfg = self.cfg
        return (
            self.H_src[self.N] == H_DIRECT
            and int(vis[:, self.N].sum()) >= cfg.final_switch_min_points
            and self.overlap_N() >= cfg.final_switch_overlap
        )

    def step(self, image_t: np.ndarray) -> BaselineStep:
        """Process the camera image ψt (grey uint8) and return the commanded twist."""
        cfg = self.cfg
        if self.status != "running":
            return self._out(np.zeros(6), np.zeros(6), 0, np.nan, np.nan, 0.0, {}, None)
        # steps 1-3 of the potential; the direct window, entries and removals follow i*:
        # make it the current segment
        self.i_star = min(self.segment, self.N - 1)
        p = self.perceive(image_t)
        tm = p.timings
        t4 = time.perf_counter()
        if p.blind:
            # the camera stops (perceive counted the step; 'lost' past max_blind_steps)
            self._on_blind()
            tm["control"] = 0.0
            self.k += 1
            return self._out(np.zeros(6), np.zeros(6), 0, np.nan, np.nan, 0.0, tm, None)
        self.view_regained()
        vis = p.visible
        err_px, sigma, final_err, n_sel = math.nan, math.nan, math.nan, 0
        star_uv = None
        twist_s = np.zeros(6)
        if self.phase != "final":
            twist_s, err_px, sigma, n_sel, star_uv = self._path_phase(vis)
        tilt = self._tilt(min(self.segment + 1, self.N)) if self.phase != "final" else math.nan
        if self.phase == "final" and self.status == "running":
            # the potential's final law and convergence rule; the stall rule is the baselines'
            fin = self.final_step(p)
            twist_s, final_err, tilt, n_sel = (
                fin.twist_scaled, fin.error, fin.tilt_deg, fin.n_visible_N
            )  # fmt: skip
            if not fin.lost:
                self._stall(self.N + 1, fin.error, "final")
        if self.status != "running":
            twist_s = np.zeros(6)
        twist = np.r_[cfg.plane_distance_m * twist_s[:3], twist_s[3:]]
        tm["control"] = (time.perf_counter() - t4) * 1e3
        self.k += 1
        out = self._out(twist, twist_s, n_sel, final_err, tilt, self.overlap_N(), tm, vis, star_uv)
        out.ibvs_error_px, out.plan_sigma = err_px, sigma
        return out

    def _out(
        self, twist, twist_s, n_sel, final_err, tilt, overlap, tm, vis, star_uv=None
    ) -> BaselineStep:
        V_sizes = None if vis is None else vis.sum(axis=0)
        self.i_star = min(self.segment, self.N - 1)
        base = self.record(
            twist, twist_s, np.nan, n_sel, 0, final_err, tilt, overlap, tm, V_sizes, star_uv
        )
        out = BaselineStep(
            **{f.name: getattr(base, f.name) for f in fields(StepOutput)},
            target=self.N if self.phase == "final" else self.segment + 1,
        )
        if out.phase != "final":
            out.phase = "ibvs"
        self.history[-1] = out
        return out


# --------------------------------------------------------------------------- ibvs-sequential
class IBVSSequentialController(_IBVSAlongPath):
    """``ibvs-sequential`` (the paper's reference [18]); see the module docstring.

    Parameters
    ----------
    path
        ψ0 … ψN with the matching sets and homographies.
    K_camera
        (3, 3) intrinsics of the live camera.
    cfg
        :class:`IBVSSequentialConfig`.
    shared
        The potential's :class:`PotentialConfig`: front end (tracking, C_free,
        homographies, visibility), d̂, and the final law with its tolerances.
    dt_s
        Control period, to run the plan in time (the loop's ``dt_s``).
    """

    method = "ibvs-sequential"

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg: IBVSSequentialConfig | None = None,
        shared: PotentialConfig | None = None,
        dt_s: float = 0.04,
    ):
        cfg = cfg or IBVSSequentialConfig()
        super().__init__(path, K_camera, cfg, shared)
        self.dt_s = float(dt_s)
        self.plan = plan_segments(
            path,
            self.cfg.plane_distance_m,
            cfg.linear_speed_mps,
            cfg.angular_speed_deg_s,
            cfg.min_duration_s,
            self.cfg.normal_hint,
        )
        self._seg_start = 0
        self._within = 0

    def _on_blind(self) -> None:
        # the camera stands still while blind (e.g. occluded): so does the plan
        self._seg_start += 1

    def _path_phase(self, vis):
        c = self.bcfg
        i = self.segment
        seg = self.plan[i]
        tau = (self.k - self._seg_start) * self.dt_s
        sigma, dsig = _profile(c.profile, tau / seg.duration_s if seg.duration_s > 0 else 1.0)
        sigma_dot = dsig / seg.duration_s if seg.duration_s > 0 else 0.0
        plan_done = tau >= seg.duration_s
        rows, rows_b = self._servo_points(vis, i)
        if self._too_few(len(rows)):
            return np.zeros(6), math.nan, sigma, len(rows), None
        xy_b = pixel_to_normalised(self.K_path[i + 1], self.path.images[i + 1].points_uv[rows_b])
        q = np.column_stack([xy_b, np.ones(len(xy_b))]) @ seg.s_H_b(sigma).T
        xy_star = q[:, :2] / q[:, 2:3]
        rho_star = seg.rho(sigma, xy_star)
        twist, err = self._ibvs(i + 1, rows, xy_star, rho_star)
        if c.feedforward and not plan_done:
            twist = twist + seg.twist(sigma, sigma_dot)
        star_uv = normalised_to_pixel(self.K, xy_star)
        if not plan_done:
            self._stall_count = 0  # following the plan is progress
            self._stall_rank, self._stall_ref = 2 * i, np.inf
            return twist, err, sigma, len(rows), star_uv
        if i == self.N - 1:
            # the plan reached ψN's view: the shared final convergence takes over
            self._enter_final()
            return np.zeros(6), err, sigma, len(rows), star_uv
        self._within = self._within + 1 if err <= c.reach_tol_px else 0
        if self._within >= c.reach_hold_steps:
            self.segment_log[-1][2] = self.k
            self.segment += 1
            self._seg_start = self.k + 1
            self._within = 0
            self.segment_log.append([self.segment, self.k + 1, -1])
            logger.debug("ibvs-sequential step %d: reached ψ%d (%.2f px)", self.k, i + 1, err)
        self._stall(2 * i + 1, err, "error_px")
        return twist, err, sigma, len(rows), star_uv


# --------------------------------------------------------------------------- ibvs-switching
class IBVSSwitchingController(_IBVSAlongPath):
    """``ibvs-switching`` (the paper's second baseline); see the module docstring.

    Parameters are those of :class:`IBVSSequentialController` (no ``dt_s``:
    nothing is planned in time).
    """

    method = "ibvs-switching"

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg: IBVSSwitchingConfig | None = None,
        shared: PotentialConfig | None = None,
        dt_s: float | None = None,
    ):
        super().__init__(path, K_camera, cfg or IBVSSwitchingConfig(), shared)
        self._M_sizes = self.in_M.sum(axis=1)

    def _path_phase(self, vis):
        c = self.bcfg
        N = self.N
        # switch as soon as enough points of the next set are visible (possibly several)
        while self.segment < N - 1:
            nxt = self.segment + 1
            n_vis = int(np.sum(vis[:, nxt] & self.in_M[nxt, self.trk_g]))
            need = max(c.switch_min_points, math.ceil(c.switch_min_fraction * self._M_sizes[nxt]))
            if n_vis < need:
                break
            self.segment_log[-1][2] = self.k
            self.segment = nxt
            self.segment_log.append([nxt, self.k, -1])
            self._few = 0
            logger.debug(
                "ibvs-switching step %d: switch to ψ%d (%d visible)", self.k, nxt + 1, n_vis
            )
        i = self.segment
        if i == N - 1 and self._close_to_N(vis):
            self._enter_final()
            return np.zeros(6), math.nan, math.nan, 0, None
        rows, rows_b = self._servo_points(vis, i)
        if self._too_few(len(rows)):
            return np.zeros(6), math.nan, math.nan, len(rows), None
        xy_star = pixel_to_normalised(self.K_path[i + 1], self.path.images[i + 1].points_uv[rows_b])
        n_b = self.normals[i + 1]
        rho_star = 1.0 / (xy_star @ n_b[:2] + n_b[2])
        twist, err = self._ibvs(i + 1, rows, xy_star, rho_star)
        self._stall(i, err, "error_px")
        return twist, err, math.nan, len(rows), normalised_to_pixel(self.K, xy_star)


#: method name → (controller class, options class)
BASELINES = {
    IBVSSequentialController.method: (IBVSSequentialController, IBVSSequentialConfig),
    IBVSSwitchingController.method: (IBVSSwitchingController, IBVSSwitchingConfig),
}


def make_baseline(
    method: str,
    path: ImagePath,
    K_camera: np.ndarray,
    cfg=None,
    shared: PotentialConfig | None = None,
    dt_s: float = 0.04,
) -> _IBVSAlongPath:
    """Build the baseline ``method`` ("ibvs-sequential" | "ibvs-switching")."""
    cls, _ = BASELINES[method]
    return cls(path, K_camera, cfg, shared, dt_s)
