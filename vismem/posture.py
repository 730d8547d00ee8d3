"""Posture stabilisation of a unicycle to the desired view: the polar-coordinate law of
Aicardi, Casalino, Bicchi & Balestrino, "Closed loop steering of unicycle-like vehicles
via Lyapunov techniques", IEEE Robotics & Automation Magazine 2(1):27–35, 1995.

Why a dedicated law: no smooth time-invariant state feedback stabilises a nonholonomic
unicycle to a pose (Brockett, "Asymptotic stability and feedback stabilization", 1983),
so the 2.5D law −ε X_t carried through the robot Jacobian cannot reach the desired view
(it stops wherever X_t's direction is one the wheels cannot produce). The polar law is
smooth everywhere but at the goal, where the polar coordinates are singular, which is how
it escapes Brockett's condition.

The pose is the one the camera *sees*: from the decomposition of ``t_H_N`` (the desired
camera in the current one, translation known up to the plane distance d̂) and the known
camera mount ``b_T_c``, the desired base in the current base frame is
``b_T_b* = b_T_c · c_T_c* · c_T_b``; its planar part gives the current base in the
desired base's frame, (x, y, φ), on which the law acts. Ground truth is never read.

The law, in the desired base's frame (goal at the origin, heading along x):
e = ‖(x, y)‖, θ = atan2(−y, −x) (the direction from the robot to the goal), α = θ − φ
(that direction seen from the robot's heading), and

    v = γ e cos α,    ω = k α + γ (cos α sin α / α) (α + h θ),

with γ, k, h > 0; V = ½ e² + ½ (α² + h θ²) decreases along every trajectory
(V̇ = −γ e² cos² α − k α² for this λ = 1 form), so e, α, θ → 0: the robot reaches the
position *and* the heading. With cos α < 0 the robot backs up. Within
``position_deadband_m`` of the goal position, where θ is undefined and follows the image
noise, the robot only turns on the spot to the heading (ω = −k φ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vismem.geometry import pose_inv
from vismem.options import option


@dataclass(frozen=True)
class PostureConfig:
    """Aicardi et al.'s polar-coordinate posture law and its convergence test."""

    gain_distance: float = option(
        0.6, doc="γ: rate of the distance to the goal, v = γ e cos α", unit="1/s", min=1e-6
    )
    gain_alpha: float = option(
        2.0, doc="k: rate of the heading error α towards the goal", unit="1/s", min=1e-6
    )
    gain_theta: float = option(
        1.5, doc="h: weight of the goal's approach angle θ against α", min=1e-6
    )
    position_deadband_m: float = option(
        0.001,
        doc="within this distance of the goal position only the heading is corrected (a turn "
        "on the spot): the polar angles are undefined there",
        unit="m",
        min=0.0,
    )
    tol_m: float = option(
        0.002,
        doc="converged when the estimated distance of the base to its desired pose is below "
        "this (mean of the last hold_steps estimates)",
        unit="m",
        min=0.0,
    )
    tol_deg: float = option(
        0.2, doc="... and its estimated heading error below this", unit="deg", min=0.0
    )
    hold_steps: int = option(
        8, doc="convergence is judged on the mean of this many last estimates", min=1
    )


def floor_normal(b_T_c: np.ndarray) -> np.ndarray:
    """The floor's unit normal in the camera frame, pointing away from the camera: known from
    the mount for every view the robot takes, so ``t_H_N`` is decomposed with it
    (:func:`vismem.control.decompose_with_normal`). The algebraic decomposition's normal is
    unobservable near the goal (t/d → 0), where its split of H into R and (t/d) nᵀ turns
    noise of 1e-4 on H into degrees of heading."""
    return b_T_c[:3, :3].T @ np.array([0.0, 0.0, -1.0])


def planar_error(
    t_R_N: np.ndarray, t_t_N_over_d: np.ndarray, d_hat: float, b_T_c: np.ndarray
) -> np.ndarray:
    """(x, y, φ): the current base in the desired base's frame, from the decomposition of
    ``t_H_N`` (``t_R_N``, ``t_t_N / d``), the plane distance estimate d̂ and the mount."""
    c_T_d = np.eye(4)
    c_T_d[:3, :3] = t_R_N
    c_T_d[:3, 3] = d_hat * np.asarray(t_t_N_over_d, float)
    b_T_bd = b_T_c @ c_T_d @ pose_inv(b_T_c)
    bd_T_b = pose_inv(b_T_bd)
    return np.array([bd_T_b[0, 3], bd_T_b[1, 3], math.atan2(bd_T_b[1, 0], bd_T_b[0, 0])])


def polar_coordinates(x: float, y: float, phi: float) -> tuple[float, float, float]:
    """(e, α, θ) of the base pose (x, y, φ) in the goal frame (module docstring)."""
    e = math.hypot(x, y)
    theta = math.atan2(-y, -x) if e > 0 else 0.0
    alpha = math.remainder(theta - phi, 2 * math.pi)
    return e, alpha, theta


def posture_law(pose_err: np.ndarray, cfg: PostureConfig) -> np.ndarray:
    """u = (v, ω) of Aicardi et al.'s law for the base at ``pose_err`` = (x, y, φ) in the
    goal frame."""
    x, y, phi = (float(a) for a in pose_err)
    e, alpha, theta = polar_coordinates(x, y, phi)
    gam, k, h = cfg.gain_distance, cfg.gain_alpha, cfg.gain_theta
    if e <= cfg.position_deadband_m:
        # at the goal position the polar angles are undefined: θ = atan2(−y, −x) follows the
        # image noise of (x, y) and the law would spin the robot; turn on the spot instead
        return np.array([0.0, -k * math.remainder(phi, 2 * math.pi)])
    sinc = math.sin(alpha) / alpha if abs(alpha) > 1e-9 else 1.0
    v = gam * e * math.cos(alpha)
    w = k * alpha + gam * math.cos(alpha) * sinc * (alpha + h * theta)
    return np.array([v, w])


class PostureConvergence:
    """Converged when the mean of the last ``hold_steps`` planar errors is within the
    tolerances (a single near-goal estimate jitters with the image noise)."""

    def __init__(self, cfg: PostureConfig):
        self.cfg = cfg
        self._last: list[np.ndarray] = []

    def update(self, pose_err: np.ndarray) -> bool:
        cfg = self.cfg
        self._last = [*self._last, np.asarray(pose_err, float)][-cfg.hold_steps :]
        if len(self._last) < cfg.hold_steps:
            return False
        m = np.mean(self._last, axis=0)
        return bool(math.hypot(m[0], m[1]) <= cfg.tol_m and abs(math.degrees(m[2])) <= cfg.tol_deg)

    def mean_error(self) -> float:
        """|(x, y)| of the mean estimate, in metres (nan before any estimate)."""
        if not self._last:
            return math.nan
        m = np.mean(self._last, axis=0)
        return float(math.hypot(m[0], m[1]))
