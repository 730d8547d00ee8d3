"""The paper's controller (§III-B, ``--method potential``): one call per camera image ψt.

:class:`PotentialController` is a composition of the servo's parts, each in its module:

- :class:`~vismem.servo.path_points.PathPoints`: the path's points and ids, the
  subsampled matching sets, composed homographies, plane normals;
- :class:`~vismem.servo.perception.Perception`: steps 1–3 (tracking, direct and
  composed fits, anchoring, entering points, blind search, visibility), one
  :class:`~vismem.servo.perception.PerceptionRecord` per image;
- :class:`~vismem.servo.potential_law.PotentialLaw`: steps 4–6 (i*, the attracted
  points, the force, escalation);
- :class:`~vismem.servo.final_law.FinalLaw`: step 7, the 2.5D law, and the one rule
  that starts it;
- :class:`~vismem.servo.progress.Progress`: the stall detector.

The baselines (:mod:`vismem.servo.baselines`) compose the same perception, final law
and progress with their own IBVS laws. Losing the view: while no M_i has N_M visible
points (after the view was once seen) the camera stops, i* is kept and the points are
searched for with the last good homographies; such a step makes no progress, and
after ``progress.stall_s`` of them the run fails "lost". Failures are statuses with a
reason, never exceptions: "stall: ...", "lost: ...". The controller never reads
simulator ground truth: it sees the images, the path, the intrinsics and its config.
"""

from __future__ import annotations

import time

import numpy as np

from vismem.control import scaled_jacobian
from vismem.log import logger
from vismem.path import ImagePath
from vismem.servo.config import ServoConfig
from vismem.servo.final_law import FinalLaw
from vismem.servo.path_points import PathPoints
from vismem.servo.perception import (
    H_COMPOSED,
    H_DIRECT,
    H_NONE,
    H_SOURCE_NAMES,
    Perception,
    appearance_ok,
    plane_tilt_deg,
)
from vismem.servo.potential_law import PotentialLaw
from vismem.servo.progress import Progress
from vismem.servo.record import StepOutput

__all__ = [
    "H_COMPOSED",
    "H_DIRECT",
    "H_NONE",
    "H_SOURCE_NAMES",
    "PotentialController",
    "ServoController",
    "ServoParts",
    "appearance_ok",
    "plane_tilt_deg",
]


class ServoParts:
    """What every method shares: path points, perception, final law, progress, d̂, J_r.

    Parameters
    ----------
    path, K_camera, cfg
        The image path, the live camera's intrinsics, the :class:`ServoConfig`.
    J_r
        Optional robot Jacobian (6×m): metric camera twist = J_r u for the robot command
        u; None for a camera with 6 degrees of freedom (u is the twist).
    dt_s
        The control period: the rules set in seconds are counted in periods of it.
    """

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg: ServoConfig,
        J_r: np.ndarray | None = None,
        dt_s: float = 0.04,
    ):
        pc = cfg.perception
        self.cfg = cfg
        self.path = path
        self.points = PathPoints(
            path,
            pc.max_points_per_set,
            pc.normal_hint,
            pc.n_m,
            pc.small_set_fraction,
            cfg.final.switch_min_points,
        )
        self.N = path.N
        self.dt_s = float(dt_s)
        self.perception = Perception(self.points, K_camera, pc, self.dt_s)
        self.final = FinalLaw(cfg.final, self.points.n_final_eff, self.dt_s)
        self.progress = Progress(cfg.progress, self.dt_s)
        self.J_r = None if J_r is None else np.asarray(J_r, float)
        #: J_s: the robot Jacobian for scaled twists (v/d, ω); None for a 6-DOF camera
        self.J_s = None if J_r is None else scaled_jacobian(self.J_r, cfg.plane_distance_m)

    def metric(self, u: np.ndarray) -> np.ndarray:
        """The metric camera twist (v [m/s], ω) of a command u of the scaled laws."""
        twist_s = u if self.J_s is None else self.J_s @ u
        # np.concatenate: np.r_'s index-trick dispatch costs ~10 µs a step
        return np.concatenate((self.cfg.plane_distance_m * twist_s[:3], twist_s[3:]))


class ServoController:
    """What a controller of every method holds: the shared parts, the step count, the
    status and the history; a method adds its own law and :meth:`step`."""

    method = "?"
    #: the phase before the final law
    first_phase = "?"

    def __init__(
        self, path: ImagePath, K_camera: np.ndarray, cfg: ServoConfig, J_r=None, dt_s=0.04
    ):
        self.cfg = cfg
        self.parts = ServoParts(path, K_camera, cfg, J_r, dt_s)
        self.dt_s = self.parts.dt_s
        self.perception = self.parts.perception
        self.final = self.parts.final
        self.progress = self.parts.progress
        self.path = path
        self.N = path.N
        self.history: list[StepOutput] = []
        #: steps done so far
        self.k = 0
        self.phase = self.first_phase
        self.status = "running"
        self.reason = ""

    def set_final_law(self, final: FinalLaw) -> None:
        """Replace the final law (a floor robot's posture law: :mod:`vismem.servo.posture_law`)."""
        self.parts.final = self.final = final


class PotentialController(ServoController):
    """The paper's controller; call :meth:`step` with each new camera image.

    Parameters
    ----------
    path
        ψ0 (initial) … ψN (desired) with the matching sets and homographies.
    K_camera
        (3, 3) intrinsics of the live camera.
    cfg
        Options (:class:`~vismem.servo.config.ServoConfig`).
    J_r
        Optional robot Jacobian (see :class:`ServoParts`).
    dt_s
        The control period (the loop's ``dt_s``).
    """

    method = "potential"
    first_phase = "potential"

    def __init__(
        self,
        path: ImagePath,
        K_camera: np.ndarray,
        cfg: ServoConfig | None = None,
        J_r: np.ndarray | None = None,
        dt_s: float = 0.04,
    ):
        super().__init__(path, K_camera, cfg or ServoConfig(), J_r, dt_s)
        self.law = PotentialLaw(self.cfg.potential, self.parts.points.n_m_eff)

    @property
    def i_star(self) -> int:
        return self.law.i_star

    def step(self, image_t: np.ndarray) -> StepOutput:
        """Process the camera image ψt (grey uint8) and return the commanded twist."""
        cfg, N, per, law = self.cfg, self.N, self.perception, self.law
        if self.status != "running":
            return self._record(np.zeros(6), np.zeros(6), 0.0, 0, 0, np.nan, np.nan, 0.0, {})
        rec = per.perceive(image_t, law.i_star, self.phase == "final")
        tm = rec.timings
        t4 = time.perf_counter()
        if rec.blind:
            if rec.failure:
                self.status, self.reason = "failed", rec.failure
            tm["control"] = 0.0
            self.k += 1
            return self._record(np.zeros(6), np.zeros(6), np.nan, 0, 0, np.nan, np.nan, 0.0, tm)
        vis, counts = rec.visible, rec.visible_in_M
        if not len(law.seen(rec)) and self.phase == "potential" and per.had_view:
            # the view is lost although a few points are left (an occluder covers most of
            # it): moving on homographies fitted to that strip would take the camera away
            # from where the last good ones predict the hidden points; stop, keep i*, search
            tm["control"] = 0.0
            per.view_lost()
            self.progress.idle()
            if self.progress.stalled:
                self.status = "failed"
                self.reason = (
                    f"lost: no matching set has N_M = {cfg.perception.n_m} visible points, "
                    f"{per.lost_steps} steps without the view "
                    f"({self.progress.idle_steps} without progress)"
                )
            self.k += 1
            n_sel = int(counts[law.i_star])
            return self._record(
                np.zeros(6), np.zeros(6), np.nan, n_sel, 0, np.nan, np.nan, 0.0, tm, rec.V_sizes
            )
        per.view_regained()
        i_star = law.select(rec)
        overlap = per.overlap_N()
        if self.phase == "potential" and self.progress.half_stalled and law.escalate():
            # a local minimum: attract the next set from now on (until i* changes), with a
            # fresh stall budget since V now measures other points
            self.progress.reset(self.progress.rank)
        att_uv = law.attracted(rec)[0] if self.phase == "potential" else np.zeros((0, 2))
        if self.phase == "potential" and self.final.should_start(rec, law.done(rec, att_uv)):
            # close to ψN: most of its border in view, or the last set has nothing left to
            # attract (or cannot be brought further in) while enough of ψN's points are seen
            self.phase = "final"
            self.progress.reset()
            logger.debug("step %d: switch to the final law (overlap %.2f)", self.k, overlap)
        V, final_err, tilt = 0.0, np.nan, np.nan
        u = np.zeros(6 if self.parts.J_s is None else self.parts.J_s.shape[1])
        if self.phase == "potential":
            ps = law.step(rec, att_uv, self.parts.J_s)
            u, V, tilt = ps.u, ps.V, ps.tilt_deg
            self.progress.update(i_star, V, law.ahead(rec))
        else:
            fin = self.final.step(rec)
            final_err, tilt = fin.error, fin.tilt_deg
            if fin.lost:
                self.status, self.reason = "failed", "lost: ψN's points left the view"
            elif fin.converged:
                self.status, self.reason = "converged", "converged"
            else:
                u = self.final.command(fin, self.parts.J_s)
                # progress on the mean of the last estimates, as convergence
                self.progress.update(N, fin.mean_error)
        if self.status == "running" and self.progress.stalled:
            self.status = "failed"
            what = f"V={V:.3g}" if self.phase == "potential" else f"|X_t|={final_err:.3g}"
            self.reason = (
                f"stall: no progress for {self.progress.idle_steps * self.dt_s:.3g} s in the "
                f"{self.phase} phase (i*={i_star}, {what}, {len(att_uv)} points to attract)"
            )
        if self.status != "running":
            u = np.zeros_like(u)
        twist_s = u if self.parts.J_s is None else self.parts.J_s @ u
        twist = self.parts.metric(u)
        tm["control"] = (time.perf_counter() - t4) * 1e3
        n_sel = (
            int(counts[i_star])
            if self.phase == "potential"
            else int(np.sum(vis[:, N] & self.parts.points.in_M[N - 1, per.trk_g]))
        )
        self.k += 1
        return self._record(
            twist, twist_s, V, n_sel, len(att_uv), final_err, tilt, overlap, tm, rec.V_sizes,
            att_uv, u,
        )  # fmt: skip

    def _record(
        self, twist, twist_s, V, n_sel, n_att, final_err, tilt, overlap, tm, V_sizes=None,
        att_uv=None, u=None,
    ) -> StepOutput:  # fmt: skip
        """Append this step's :class:`StepOutput` to :attr:`history` and return it."""
        per = self.perception
        final = self.phase == "final"
        out = StepOutput(
            twist=np.asarray(twist, float),
            twist_scaled=np.asarray(twist_s, float),
            phase=self.phase,
            status=self.status,
            reason=self.reason,
            i_star=self.law.i_star,
            segment=-1,
            target=self.N if final else min(self.law.i_star + 1, self.N),
            n_tracked=len(per.trk_g),
            V_sizes=np.zeros(self.N + 1, np.int64) if V_sizes is None else V_sizes,
            H_source=per.H_src.copy(),
            potential=float(V),
            n_visible_selected=int(n_sel),
            n_attracted=int(n_att),
            final_error=float(final_err),
            pp_in_psi0=per.pp_in_psi0(),
            tilt_deg=float(tilt),
            overlap_N=float(overlap),
            timings=tm,
            tracked_uv=per.trk_uv.copy(),
            target_uv=None if att_uv is None else np.asarray(att_uv).copy(),
            command=np.asarray(twist_s if u is None else u, float),
        )
        self.history.append(out)
        return out
