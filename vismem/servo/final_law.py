"""The final 2.5D law onto ψN (§III-B.7, :class:`FinalLaw`) and the one rule that starts it.

Every method ends with it: once the view is close to ψN (:meth:`FinalLaw.should_start`)
the camera is driven by F_a = -ε X_t on the decomposition of ``t_H_N`` (sign convention
in :mod:`vismem.control`) until the mean of the estimates of X_t over ``hold_s`` is
within both tolerances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from vismem.control import final_law, through_robot
from vismem.geometry import theta_u
from vismem.options import option
from vismem.servo.perception import H_DIRECT, H_NONE, PerceptionRecord, plane_tilt_deg
from vismem.servo.progress import periods


@dataclass(frozen=True)
class FinalLawConfig:
    """The final 2.5D law, when it starts and when it has converged."""

    MOVED_KEYS: ClassVar[dict[str, str]] = {"hold_steps": "servo.final.hold_s (seconds)"}

    gain: float = option(2.0, doc="ε of the final 2.5D law F_a = -ε X_t", unit="1/s", min=0.0)
    tol_translation: float = option(
        1e-3, doc="convergence: |t/d| of t_H_N below this (×d̂ m)", min=0.0
    )
    tol_rotation_deg: float = option(
        0.02, doc="convergence: rotation angle of t_H_N below this", unit="deg", min=0.0
    )
    hold_s: float = option(
        0.32,
        doc="convergence: the mean of the estimates of X_t over this long within both tolerances",
        unit="s",
        min=0.0,
    )
    hold: bool = option(
        True,
        doc="safeguard: convergence on the mean of the estimates of X_t over hold_s; "
        "off: on one estimate",
    )
    switch_overlap: float = option(
        0.6,
        doc="final law only when this fraction of ψN's predicted border area is in the image "
        "(or the law before it has nothing left to do)",
        min=0.0,
        max=1.0,
    )
    switch_min_points: int = option(
        20, doc="final law only with at least this many visible points of ψN", min=4
    )


@dataclass
class FinalStep:
    """One step of the final 2.5D law."""

    #: (v/d, ω) commanded; zero once converged or lost
    twist_scaled: np.ndarray
    #: |X_t| of this step's estimate (t/d and θu stacked); NaN when ψN is lost
    error: float
    #: |mean of the estimates of X_t over hold_s|, what convergence reads
    mean_error: float
    #: tilt of the optical axis from the plane normal of t_H_N, degrees (NaN when lost)
    tilt_deg: float
    #: visible points of ψN
    n_visible_N: int
    #: the mean estimate is within both tolerances
    converged: bool = False
    #: ψN's points left the view (t_H_N not available, or fewer than 4 of them): failed
    lost: bool = False


class FinalLaw:
    """F_a = -ε X_t on t_H_N, with the hold rule for convergence; see the module docstring."""

    def __init__(self, cfg: FinalLawConfig, n_final_eff: int, dt_s: float):
        self.cfg = cfg
        #: estimates of X_t the hold rule averages (hold_s in control periods)
        self.hold_steps = periods(cfg.hold_s, dt_s) if cfg.hold else 1
        #: visible points of ψN needed to start (``switch_min_points``, less for a small ψN)
        self.n_min = n_final_eff
        #: the last :attr:`hold_steps` estimates of X_t
        self.X: list[np.ndarray] = []

    def should_start(self, rec: PerceptionRecord, done: bool) -> bool:
        """The one switch rule of every method: ``t_H_N`` direct, ≥ ``n_min`` points of ψN
        visible, and either ``switch_overlap`` of ψN's predicted border in the image or
        ``done``, the law before it has nothing left to do (the potential: its last set has
        nothing to attract or cannot be brought further in; ibvs-sequential: its plan of
        the last segment has run out)."""
        per = rec.source
        N = per.N
        if per.H_src[N] != H_DIRECT or int(rec.V_sizes[N]) < self.n_min:
            return False
        return done or per.overlap_N() >= self.cfg.switch_overlap

    def step(self, rec: PerceptionRecord) -> FinalStep:
        """The 2.5D law F_a = -ε X_t on the decomposition of t_H_N.

        Converged (``converged``, zero twist) once the mean of the last :attr:`hold_steps`
        estimates of X_t has |t/d| ≤ ``tol_translation`` and an angle ≤
        ``tol_rotation_deg``: image noise makes a single estimate of a near-identity pose
        jitter by ~0.02°. ``lost`` when ψN's points left the view.
        """
        cfg = self.cfg
        per = rec.source
        N = per.N
        nN = int(rec.visible[:, N].sum())
        if per.H_src[N] == H_NONE or nN < 4:
            return FinalStep(np.zeros(6), math.nan, math.nan, math.nan, nN, lost=True)
        dec = per.decompose(N)
        tu = theta_u(dec.R)
        tilt = plane_tilt_deg(dec)
        err = float(np.linalg.norm(np.r_[dec.t_over_d, tu]))
        self.X.append(np.r_[dec.t_over_d, tu])
        hold = self.hold_steps
        self.X = self.X[-hold:]
        X_mean = np.mean(self.X, axis=0)
        within = (
            len(self.X) >= hold
            and np.linalg.norm(X_mean[:3]) <= cfg.tol_translation
            and np.degrees(np.linalg.norm(X_mean[3:])) <= cfg.tol_rotation_deg
        )
        twist_s = np.zeros(6) if within else final_law(dec.R, dec.t_over_d, cfg.gain)
        return FinalStep(twist_s, err, float(np.linalg.norm(X_mean)), tilt, nN, within)

    def command(self, fin: FinalStep, J_s: np.ndarray | None) -> np.ndarray:
        """The robot command of a step: the twist itself for a 6-DOF camera, else the
        least-squares command J_s⁺ F_a (a floor robot uses the posture law instead,
        :class:`~vismem.servo.posture_law.PostureFinalLaw`)."""
        return through_robot(fin.twist_scaled, J_s)
