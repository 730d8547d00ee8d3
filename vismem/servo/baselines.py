"""The paper's two baselines (§IV-A): image-based visual servoing along the image path.

Both are compositions of the proposed controller's parts
(:class:`~vismem.servo.controller.ServoParts`), so that the three methods see the
same thing and end the same way: the same :class:`~vismem.servo.perception.Perception`
(KLT tracking with forward–backward check, homographies ``t_G_i`` direct from ≥ N_h
tracked points or composed, predicted entries refined on their path image, C_free and
the visibility rule), the same :class:`~vismem.servo.final_law.FinalLaw` with its one
switch rule and convergence rule (the mean of the estimates over ``final.hold_s`` of
X_t within both tolerances), and the same :class:`~vismem.servo.progress.Progress`
stall detector, all configured by the ``servo`` section; only the law before the final
one is theirs: IBVS towards the path images instead of i*, the potential and its force.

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
servoes towards ψN until the final law's switch rule holds (ψN's border overlaps
the image enough, ≥ ``final.switch_min_points`` points of ψN, ``t_H_N`` direct), then
the 2.5D law. Plain IBVS has the classic behaviour on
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

Per-step record: the same :class:`~vismem.servo.record.StepOutput` as the
potential (``phase`` = ``"ibvs"`` then ``"final"``, ``segment`` = i, ``target`` =
i + 1, ``i_star`` -1, ``potential`` NaN, ``n_visible_selected`` = the points servoed,
``target_uv`` = their desired positions s* in pixels, ``ibvs_error_px``, and for
ibvs-sequential the plan fraction ``plan_sigma``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from vismem.control import ibvs_twist, through_robot
from vismem.geometry import (
    interaction_matrix_scaled,
    normalised_to_pixel,
    pixel_to_normalised,
    rho_ratios,
)
from vismem.log import logger
from vismem.options import option
from vismem.path import ImagePath
from vismem.servo.config import ServoConfig
from vismem.servo.controller import ServoController
from vismem.servo.ibvs_plan import HALF_TURN_TIE_RAD, Segment, plan_segments, profile
from vismem.servo.perception import PerceptionRecord
from vismem.servo.progress import periods
from vismem.servo.record import StepOutput

__all__ = [
    "BASELINES",
    "HALF_TURN_TIE_RAD",
    "IBVSSequentialConfig",
    "IBVSSequentialController",
    "IBVSSwitchingConfig",
    "IBVSSwitchingController",
    "Segment",
    "make_baseline",
    "plan_segments",
]

Interaction = Literal["current", "desired", "mean"]

#: the stall rule is the shared one now
MOVED_STALL_KEYS = {
    "stall_steps": "servo.progress.stall_s (seconds now)",
    "stall_min_progress": "servo.progress.stall_min_progress",
    "reach_hold_steps": "ibvs_sequential.reach_hold_s (seconds now)",
}


# --------------------------------------------------------------------------- options
@dataclass(frozen=True)
class IBVSSequentialConfig:
    """``ibvs-sequential``: planned trajectory between consecutive path images, tracked by IBVS."""

    MOVED_KEYS: ClassVar[dict[str, str]] = MOVED_STALL_KEYS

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
    reach_hold_s: float = option(
        0.08,
        doc="time within reach_tol_px to count ψ_{i+1} as reached (at least one image)",
        unit="s",
        min=0.0,
    )
    min_points: int = option(
        6,
        doc="fewer servoed points than this for servo.perception.max_blind_s: fail 'lost'",
        min=4,
    )


@dataclass(frozen=True)
class IBVSSwitchingConfig:
    """``ibvs-switching``: IBVS to the next path image, switching early to the one after."""

    MOVED_KEYS: ClassVar[dict[str, str]] = MOVED_STALL_KEYS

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
        6,
        doc="fewer servoed points than this for servo.perception.max_blind_s: fail 'lost'",
        min=4,
    )


# --------------------------------------------------------------------------- the shared part
class _IBVSAlongPath(ServoController):
    """The servo's shared parts with an IBVS law towards the path images instead of the
    potential (the two baselines differ only in :meth:`_path_phase`)."""

    method = "ibvs"
    first_phase = "ibvs"

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg,
        shared: ServoConfig | None = None,
        J_r: np.ndarray | None = None,
        dt_s: float = 0.04,
    ):
        super().__init__(path, K_camera, shared or ServoConfig(), J_r, dt_s)
        self.bcfg = cfg
        #: current segment i: servo M_i towards ψ{i+1}
        self.segment = 0
        self._few = 0
        #: (segment, step it started, step ψ{i+1} was reached or -1)
        self.segment_log: list[list[int]] = [[0, 0, -1]]

    # -------------------------------------------------------------- IBVS
    def _ibvs(
        self,
        j: int,
        rows: np.ndarray,
        xy_star: np.ndarray,
        rho_star: np.ndarray | None,
    ) -> tuple[np.ndarray, float]:
        """Command -λ (L J_s)⁺ (x - x*) for tracked ``rows`` towards normalised ``xy_star``.

        Returns (u, the scaled twist (v/d, ω) for a 6-DOF camera; RMS error in pixels). ρ of
        the current points comes from the decomposition of ``t_H_j``.
        """
        c, per = self.bcfg, self.perception
        xy = pixel_to_normalised(per.K, per.trk_uv[rows])
        e = xy - xy_star
        err_px = float(np.sqrt(np.mean(np.sum((e * per.K[[0, 1], [0, 1]]) ** 2, axis=1))))
        kind = c.interaction
        if rho_star is None or not np.all(np.isfinite(rho_star)):
            kind = "current"
        L = None
        if kind in ("current", "mean"):
            dec = per.decompose(j)
            rho = rho_ratios(dec, xy)
            if np.all(np.isfinite(rho)) and np.all(rho > 0):
                L = interaction_matrix_scaled(xy, rho)
            elif rho_star is not None:
                kind = "desired"
            else:
                return self._zero(), err_px
        if kind in ("desired", "mean"):
            Ls = interaction_matrix_scaled(xy_star, rho_star)
            L = Ls if L is None or kind == "desired" else 0.5 * (L + Ls)
        u = ibvs_twist(xy, xy_star, None, c.gain, c.damping, L=L, J=self.parts.J_s)
        return u, err_px

    def _zero(self) -> np.ndarray:
        J_s = self.parts.J_s
        return np.zeros(6 if J_s is None else J_s.shape[1])

    def _enter_final(self) -> None:
        self.phase = "final"
        self.segment = self.N - 1
        self.progress.reset()
        logger.debug("%s step %d: final 2.5D law", self.method, self.k)

    # -------------------------------------------------------------- failures
    def _stall(self, rank: int, value: float, what: str) -> None:
        self.progress.update(rank, value)
        if self.progress.stalled and self.status == "running":
            self.status = "failed"
            self.reason = (
                f"stall: no progress for {self.progress.idle_steps * self.dt_s:.3g} s in the "
                f"{self.phase} phase (segment {self.segment} → ψ{self.segment + 1}, "
                f"{what}={value:.3g})"
            )

    def _too_few(self, n: int) -> bool:
        """Count steps with fewer than ``min_points`` servoed points; fail 'lost' past the limit."""
        if n >= self.bcfg.min_points:
            self._few = 0
            return False
        self._few += 1
        if self._few > self.perception.max_blind:
            self.status = "failed"
            self.reason = (
                f"lost: fewer than {self.bcfg.min_points} points of M_{self.segment} visible "
                f"for {self._few} steps (servoing towards ψ{self.segment + 1})"
            )
        return True

    # -------------------------------------------------------------- the step
    def _on_blind(self) -> None:
        """Called on a step without any direct t_G_i (the camera does not move)."""

    def _path_phase(self, rec: PerceptionRecord):
        """The baseline's law: (u, error px, σ, servoed points, s* uv)."""
        raise NotImplementedError

    def step(self, image_t: np.ndarray) -> StepOutput:
        """Process the camera image ψt (grey uint8) and return the commanded twist."""
        per = self.perception
        if self.status != "running":
            return self._out(self._zero(), 0, np.nan, np.nan, 0.0, {}, None)
        # the direct window, entries and removals follow the current segment
        rec = per.perceive(image_t, min(self.segment, self.N - 1), self.phase == "final")
        tm = rec.timings
        t4 = time.perf_counter()
        if rec.blind:
            # the camera stops ('lost' past max_blind_s)
            if rec.failure:
                self.status, self.reason = "failed", rec.failure
            self._on_blind()
            tm["control"] = 0.0
            self.k += 1
            return self._out(self._zero(), 0, np.nan, np.nan, 0.0, tm, None)
        per.view_regained()
        err_px, sigma, final_err, n_sel = math.nan, math.nan, math.nan, 0
        star_uv = None
        u = self._zero()
        if self.phase != "final":
            u, err_px, sigma, n_sel, star_uv = self._path_phase(rec)
        tilt = per.tilt_deg(min(self.segment + 1, self.N)) if self.phase != "final" else math.nan
        if self.phase == "final" and self.status == "running":
            fin = self.final.step(rec)
            final_err, tilt, n_sel = fin.error, fin.tilt_deg, fin.n_visible_N
            if fin.lost:
                self.status, self.reason = "failed", "lost: ψN's points left the view"
            elif fin.converged:
                self.status, self.reason = "converged", "converged"
            else:
                u = self.final.command(fin, self.parts.J_s)
                self._stall(self.N + 1, fin.mean_error, "|X_t|")
        if self.status != "running":
            u = self._zero()
        tm["control"] = (time.perf_counter() - t4) * 1e3
        self.k += 1
        out = self._out(u, n_sel, final_err, tilt, per.overlap_N(), tm, rec, star_uv)
        out.ibvs_error_px, out.plan_sigma = err_px, sigma
        return out

    def _out(self, u, n_sel, final_err, tilt, overlap, tm, rec, star_uv=None) -> StepOutput:
        per = self.perception
        final = self.phase == "final"
        twist_s = u if self.parts.J_s is None else self.parts.J_s @ u
        out = StepOutput(
            twist=self.parts.metric(u),
            twist_scaled=np.asarray(twist_s, float),
            phase=self.phase,
            status=self.status,
            reason=self.reason,
            i_star=-1,
            segment=self.segment,
            target=self.N if final else self.segment + 1,
            n_tracked=len(per.trk_g),
            V_sizes=np.zeros(self.N + 1, np.int64) if rec is None else rec.V_sizes,
            H_source=per.H_src.copy(),
            potential=math.nan,
            n_visible_selected=int(n_sel),
            n_attracted=0,
            final_error=float(final_err),
            pp_in_psi0=per.pp_in_psi0(),
            tilt_deg=float(tilt),
            overlap_N=float(overlap),
            timings=tm,
            tracked_uv=per.trk_uv.copy(),
            target_uv=None if star_uv is None else np.asarray(star_uv).copy(),
            command=np.asarray(u, float),
        )
        self.history.append(out)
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
        The :class:`~vismem.servo.config.ServoConfig`: perception, d̂, the final law and
        its tolerances, the stall rule.
    dt_s
        Control period, to run the plan in time (the loop's ``dt_s``).
    J_r
        Optional robot Jacobian (see :class:`~vismem.servo.controller.ServoParts`).
    """

    method = "ibvs-sequential"

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg: IBVSSequentialConfig | None = None,
        shared: ServoConfig | None = None,
        dt_s: float = 0.04,
        J_r: np.ndarray | None = None,
    ):
        cfg = cfg or IBVSSequentialConfig()
        super().__init__(path, K_camera, cfg, shared, J_r, dt_s)
        self.reach_hold = periods(cfg.reach_hold_s, self.dt_s)
        self.plan = plan_segments(
            path,
            self.cfg.plane_distance_m,
            cfg.linear_speed_mps,
            cfg.angular_speed_deg_s,
            cfg.min_duration_s,
            self.cfg.perception.normal_hint,
        )
        self._seg_start = 0
        self._within = 0

    def _on_blind(self) -> None:
        # the camera stands still while blind (e.g. occluded): so does the plan
        self._seg_start += 1

    def _path_phase(self, rec):
        c, per = self.bcfg, self.perception
        i = self.segment
        seg = self.plan[i]
        tau = (self.k - self._seg_start) * self.dt_s
        sigma, dsig = profile(c.profile, tau / seg.duration_s if seg.duration_s > 0 else 1.0)
        sigma_dot = dsig / seg.duration_s if seg.duration_s > 0 else 0.0
        plan_done = tau >= seg.duration_s
        if i == self.N - 1 and self.final.should_start(rec, plan_done):
            # the plan reached ψN's view (or ψN is in view): the final law takes over
            self._enter_final()
            return self._zero(), math.nan, sigma, 0, None
        rows, rows_b = per.servo_rows(rec.visible, i)
        if self._too_few(len(rows)):
            return self._zero(), math.nan, sigma, len(rows), None
        xy_b = pixel_to_normalised(
            self.parts.points.K_path[i + 1], self.path.images[i + 1].points_uv[rows_b]
        )
        q = np.column_stack([xy_b, np.ones(len(xy_b))]) @ seg.s_H_b(sigma).T
        xy_star = q[:, :2] / q[:, 2:3]
        rho_star = seg.rho(sigma, xy_star)
        u, err = self._ibvs(i + 1, rows, xy_star, rho_star)
        if c.feedforward and not plan_done:
            u = u + through_robot(seg.twist(sigma, sigma_dot), self.parts.J_s)
        star_uv = normalised_to_pixel(per.K, xy_star)
        if not plan_done:
            self.progress.reset(2 * i)  # following the plan is progress
            return u, err, sigma, len(rows), star_uv
        if i == self.N - 1:
            # the plan of the last segment has run out: hold ψN's positions until the
            # final law's rule holds
            self._stall(2 * i + 1, err, "error_px")
            return u, err, sigma, len(rows), star_uv
        self._within = self._within + 1 if err <= c.reach_tol_px else 0
        if self._within >= self.reach_hold:
            self.segment_log[-1][2] = self.k
            self.segment += 1
            self._seg_start = self.k + 1
            self._within = 0
            self.segment_log.append([self.segment, self.k + 1, -1])
            logger.debug("ibvs-sequential step %d: reached ψ%d (%.2f px)", self.k, i + 1, err)
        self._stall(2 * i + 1, err, "error_px")
        return u, err, sigma, len(rows), star_uv


# --------------------------------------------------------------------------- ibvs-switching
class IBVSSwitchingController(_IBVSAlongPath):
    """``ibvs-switching`` (the paper's second baseline); see the module docstring.

    Parameters are those of :class:`IBVSSequentialController` (nothing is planned in
    time: ``dt_s`` only counts the rules set in seconds).
    """

    method = "ibvs-switching"

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg: IBVSSwitchingConfig | None = None,
        shared: ServoConfig | None = None,
        dt_s: float = 0.04,
        J_r: np.ndarray | None = None,
    ):
        super().__init__(path, K_camera, cfg or IBVSSwitchingConfig(), shared, J_r, dt_s)
        self._M_sizes = self.parts.points.in_M.sum(axis=1)

    def _path_phase(self, rec):
        c, per = self.bcfg, self.perception
        N, in_M = self.N, self.parts.points.in_M
        vis = rec.visible
        # switch as soon as enough points of the next set are visible (possibly several)
        while self.segment < N - 1:
            nxt = self.segment + 1
            n_vis = int(np.sum(vis[:, nxt] & in_M[nxt, per.trk_g]))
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
        if i == N - 1 and self.final.should_start(rec, False):
            self._enter_final()
            return self._zero(), math.nan, math.nan, 0, None
        rows, rows_b = per.servo_rows(vis, i)
        if self._too_few(len(rows)):
            return self._zero(), math.nan, math.nan, len(rows), None
        xy_star = pixel_to_normalised(
            self.parts.points.K_path[i + 1], self.path.images[i + 1].points_uv[rows_b]
        )
        n_b = per.normals[i + 1]
        rho_star = 1.0 / (xy_star @ n_b[:2] + n_b[2])
        u, err = self._ibvs(i + 1, rows, xy_star, rho_star)
        self._stall(i, err, "error_px")
        return u, err, math.nan, len(rows), normalised_to_pixel(per.K, xy_star)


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
    shared: ServoConfig | None = None,
    dt_s: float = 0.04,
    J_r: np.ndarray | None = None,
) -> _IBVSAlongPath:
    """Build the baseline ``method`` ("ibvs-sequential" | "ibvs-switching")."""
    cls, _ = BASELINES[method]
    return cls(path, K_camera, cfg, shared, dt_s, J_r)
