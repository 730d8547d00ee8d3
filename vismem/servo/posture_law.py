"""The final law of a floor robot (``robot.kind: unicycle``): the posture law of
:mod:`vismem.posture` on the pose seen in ``t_H_N``, in place of the 2.5D law.

A unicycle cannot follow −ε X_t (Brockett; docs/mobile.md): the 2.5D law carried to the
wheels by J_r⁺ stops short of a goal beside the robot. :class:`PostureFinalLaw` starts
with the same rule (:meth:`FinalLaw.should_start`) and decomposes ``t_H_N`` with the
floor's normal known from the camera mount, the translation scaled by d̂; the planar pose
of the base relative to the desired one then feeds :class:`vismem.posture.PostureLaw`,
whose command u = (v, ω) goes to the wheels as it is.
"""

from __future__ import annotations

import math

import numpy as np

from vismem.control import decompose_with_normal
from vismem.geometry import euclidean_from_pixel
from vismem.posture import (
    GoalView,
    PostureConfig,
    PostureConvergence,
    PostureLaw,
    floor_normal,
    planar_error,
)
from vismem.servo.final_law import FinalLaw, FinalLawConfig, FinalStep
from vismem.servo.perception import H_NONE, PerceptionRecord, plane_tilt_deg


class PostureFinalLaw(FinalLaw):
    """The posture law as a final law (module docstring).

    Parameters
    ----------
    cfg, n_final_eff, dt_s
        As :class:`FinalLaw` (the switch rule is the same).
    posture
        :class:`~vismem.posture.PostureConfig` (``servo.posture``).
    b_T_c
        The camera's mount on the base (``UnicycleRobot.b_T_c``): robot calibration.
    d_hat
        The plane-distance estimate (``servo.plane_distance_m``), here the camera height.
    J_s
        The robot Jacobian for scaled twists, to record the camera twist a command makes.
    """

    def __init__(
        self,
        cfg: FinalLawConfig,
        n_final_eff: int,
        dt_s: float,
        posture: PostureConfig,
        b_T_c: np.ndarray,
        d_hat: float,
        J_s: np.ndarray,
    ):
        super().__init__(cfg, n_final_eff, dt_s)
        self.b_T_c = np.asarray(b_T_c, float)
        self.n_floor = floor_normal(self.b_T_c)
        self.d_hat = float(d_hat)
        self.J_s = np.asarray(J_s, float)
        self.law = PostureLaw(posture, tuple(self.b_T_c[:2, 3]))
        self.convergence = PostureConvergence(posture, dt_s)
        #: the planar error (x, y, φ) of the base in the desired base's frame, last estimate
        self.pose_err = np.full(3, np.nan)
        self._u = np.zeros(self.J_s.shape[1])

    def step(self, rec: PerceptionRecord) -> FinalStep:
        """One step: the pose from t_H_N, the command, convergence and the stage's progress
        measure (as ``mean_error``, what the stall detector reads)."""
        per = rec.source
        N = per.N
        nN = int(rec.visible[:, N].sum())
        self._u = np.zeros(self.J_s.shape[1])
        if per.H_src[N] == H_NONE or nN < 4:
            return FinalStep(np.zeros(6), math.nan, math.nan, math.nan, nN, lost=True)
        if self.law.view is None:
            # ψN's points as the robot's camera would see them (the turning round keeps them
            # in view): ψN's pixels, the mount, the intrinsics and C_free, no simulator
            pts = per.pts
            self.law.view = GoalView(
                pts.uv(N, pts.img_g[N]), pts.K_path[N], self.b_T_c, per.K, per.C_free
            )
        H = euclidean_from_pixel(per.G[N], per.K, per.pts.K_path[N])
        R, t_over_d = decompose_with_normal(H, self.n_floor)
        err = planar_error(R, t_over_d, self.d_hat, self.b_T_c)
        self.pose_err = err
        within = self.convergence.update(err)
        if not within:
            self._u = self.law.command(err)
        # |X_t|'s counterpart: the position error and the heading error times d̂
        size = float(math.hypot(err[0], err[1]) + abs(err[2]) * self.d_hat)
        tilt = plane_tilt_deg(per.decompose(N))
        return FinalStep(self.J_s @ self._u, size, self.law.progress_value(err), tilt, nN, within)

    def command(self, fin: FinalStep, J_s: np.ndarray | None) -> np.ndarray:
        """The wheels' command of the last step, as the posture law gave it."""
        return self._u.copy()
