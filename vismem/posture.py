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
    turn_first_deg: float = option(
        60.0,
        doc="if the heading error exceeds this when the law starts, the robot first drives its "
        "axle below the desired camera and turns there (PostureLaw); 180: never",
        unit="deg",
        min=0.0,
        max=180.0,
    )
    pivot_tol_m: float = option(
        0.01,
        doc="turning round: the axle centre is at the pivot (below the desired camera) within this",
        unit="m",
        min=1e-4,
    )
    plan_view: bool = option(
        True,
        doc="turning round: choose the pivot on the desired heading's line, the drive direction "
        "and the turn's sense that keep most of ψN's points in C_free (GoalView, predicted from "
        "the pose estimate and the calibration); off: the pivot below the desired camera, the "
        "shorter turn, driving and turning at once",
    )
    pivot_search_m: float = option(
        0.15,
        doc="turning round with plan_view: pivots searched along the desired heading's line "
        "within this of the desired axle, every centimetre",
        unit="m",
        min=0.0,
    )
    direction_hysteresis_deg: float = option(
        20.0,
        doc="drive backwards when the goal lies behind (|α| > 90°); switch direction only when "
        "|α| exceeds 90° plus this",
        unit="deg",
        min=0.0,
        max=90.0,
    )
    tol_m: float = option(
        0.002,
        doc="converged when the estimated distance of the base to its desired pose is below "
        "this (mean of the estimates over hold_s)",
        unit="m",
        min=0.0,
    )
    tol_deg: float = option(
        0.2, doc="... and its estimated heading error below this", unit="deg", min=0.0
    )
    hold_s: float = option(
        0.32,
        doc="convergence is judged on the mean of the estimates over this long",
        unit="s",
        min=0.0,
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
    """u = (v, ω) of Aicardi et al.'s law, driving forward, for the base at ``pose_err`` =
    (x, y, φ) in the goal frame."""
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


def lyapunov(pose_err: np.ndarray, cfg: PostureConfig) -> float:
    """Aicardi's V = ½e² + ½(α² + hθ²) (e in metres) of a pose, driving forward."""
    x, y, phi = (float(a) for a in pose_err)
    e, alpha, theta = polar_coordinates(x, y, phi)
    if e <= cfg.position_deadband_m:
        return 0.5 * math.remainder(phi, 2 * math.pi) ** 2
    return 0.5 * e * e + 0.5 * (alpha * alpha + cfg.gain_theta * theta * theta)


def _planar(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (m, 2, 2) and positions (m, 2) of planar poses (m, 3) = (x, y, θ)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2), poses[:, :2]


class GoalView:
    """What the robot knows of the desired view before it moves: ψN's trackable points on the
    floor, in the desired base's frame, and how its own camera sees the floor (the mount,
    the intrinsics, C_free). :meth:`count` predicts how many of those points a base pose
    keeps in C_free; from the pose estimate and the calibration only, never the simulator.

    Parameters
    ----------
    uv_N
        (n, 2) pixels of ψN's points (those the servo tracks).
    K_N
        ψN's intrinsics; ψN is the robot's own camera on the desired base (``b_T_c``).
    b_T_c, K, c_free
        The mount, the live camera's intrinsics and C_free (u_min, u_max, v_min, v_max).
    """

    def __init__(self, uv_N, K_N, b_T_c, K, c_free):
        self.b_T_c = np.asarray(b_T_c, float)
        self.K = np.asarray(K, float)
        self.c_free = tuple(float(c) for c in c_free)
        uv = np.asarray(uv_N, float).reshape(-1, 2)
        rays = self.b_T_c[:3, :3] @ np.linalg.solve(K_N, np.c_[uv, np.ones(len(uv))].T)
        o = self.b_T_c[:3, 3]
        down = rays[2] < -1e-9
        #: (n, 2) the points on the floor z = 0, desired base frame
        self.points = (o[:, None] - rays[:, down] * (o[2] / rays[2, down])).T[:, :2]

    def count(self, poses: np.ndarray) -> np.ndarray:
        """(m,) points inside C_free for each base pose (m, 3) (x, y, θ) in the goal frame."""
        R, p = _planar(np.asarray(poses, float).reshape(-1, 3))
        q = np.einsum("mji,mnj->mni", R, self.points[None] - p[:, None])  # in the base
        q3 = np.concatenate([q, np.zeros(q.shape[:2] + (1,))], -1) - self.b_T_c[:3, 3]
        c = q3 @ self.b_T_c[:3, :3]  # in the camera: R_bcᵀ (q - t)
        z = c[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * c[..., 0] / z + self.K[0, 2]
            v = self.K[1, 1] * c[..., 1] / z + self.K[1, 2]
        u_m, u_M, v_m, v_M = self.c_free
        inside = (z > 0) & (u >= u_m) & (u <= u_M) & (v >= v_m) & (v <= v_M)
        return inside.sum(axis=1)


def turn_remaining(phi: float, sense: int) -> float:
    """The heading change still to turn to the desired heading, the long way round when
    ``sense`` (±1) says so and the short way is not already nearly done."""
    r = math.remainder(-phi, 2 * math.pi)
    if sense and sense * r < 0 and abs(r) > math.radians(20.0):
        r += sense * 2 * math.pi
    return r


def plan_turning_round(
    start: np.ndarray, view: GoalView, pivots: np.ndarray
) -> tuple[np.ndarray, bool, int, int]:
    """The turning round that keeps most of ψN's points in C_free, predicted by ``view``:
    from ``start`` (x, y, φ) turn on the spot to face the pivot (forwards) or to turn one's
    back to it (backwards), drive straight to it, turn on the spot to the desired heading
    (either sense). Returns (pivot, forwards, sense, the fewest points predicted in C_free
    along it); among equals the first pivot of ``pivots``, forwards, the shorter turn."""
    start = np.asarray(start, float)
    best = None
    f = np.linspace(0.0, 1.0, 16)
    for P in np.asarray(pivots, float).reshape(-1, 2):
        d = P - start[:2]
        for forwards in (True, False):
            head = math.atan2(d[1], d[0]) + (0.0 if forwards else math.pi)
            face = math.remainder(head - start[2], 2 * math.pi)
            legs = [
                np.c_[np.tile(start[:2], (16, 1)), start[2] + f * face],
                np.c_[start[:2] + f[:, None] * d, np.full(16, head)],
            ]
            seen = min(int(view.count(leg).min()) for leg in legs)
            short = turn_remaining(head, 0)
            for sense in sorted((1, -1), key=lambda s: s * short < 0):
                r = turn_remaining(head, sense)
                spin = np.c_[np.tile(P, (32, 1)), head + np.linspace(0.0, r, 32)]
                score = min(seen, int(view.count(spin).min()))
                if best is None or score > best[3]:
                    best = (P.copy(), forwards, sense, score)
    return best


def _reversed(pose_err: np.ndarray) -> np.ndarray:
    """The same pose for the robot driving backwards: base and goal both turned by π, so
    the position in the goal frame changes sign and the relative heading does not."""
    return np.array([-pose_err[0], -pose_err[1], pose_err[2]], float)


class PostureLaw:
    """Aicardi et al.'s law, and how a floor robot whose camera is ahead of its axle turns
    round without losing the desired view (measured: docs/mobile.md).

    The potential does not steer the heading, so the robot may reach ψN's neighbourhood
    facing away from the desired heading. The polar law then loops round the goal and the
    camera, ``pivot`` ahead of the axle, sweeps the desired view out of the image. So, if
    the heading error exceeds ``turn_first_deg`` when the law starts:

    1. *to the pivot*: the axle centre drives (forwards or backwards, whichever faces it)
       to the floor point below the *desired camera*, ``pivot`` in the goal frame;
    2. *turn*: it turns on the spot there to within ``2°`` of the desired heading: the
       camera circles the desired camera's position at the radius of its offset;
    3. *polar law*: Aicardi's law finishes (the goal now lies just behind: it backs up).

    The polar law drives forwards when the goal lies ahead (|α| ≤ 90°) and backwards
    otherwise (the law of the reversed robot, :func:`_reversed`), switching only when |α|
    exceeds 90° + ``direction_hysteresis_deg``. Each stage decreases its own measure
    (:meth:`progress_value`, what the stall detector reads), and the stages come in order.
    """

    def __init__(
        self,
        cfg: PostureConfig,
        pivot: tuple[float, float] = (0.0, 0.0),
        view: GoalView | None = None,
    ):
        self.cfg = cfg
        self.pivot = np.asarray(pivot, float)
        #: what the camera would see of ψN from a pose: with it (and ``plan_view``) the
        #: turning round is planned to keep ψN's points in view (:func:`plan_turning_round`)
        self.view = view
        #: "pivot", "turn" or "polar"; None before the first command
        self.stage: str | None = None
        self.backwards = False
        #: the planned turning round: drive direction to the pivot (None: either, steering
        #: while driving), the turn's sense (0: the shorter), the points it keeps in C_free
        self.drive_forwards: bool | None = None
        self.sense = 0
        self.planned_points = -1
        #: planned: the robot still turns on the spot to face the pivot
        self.facing = False

    def _plan(self, pose_err: np.ndarray) -> None:
        """Plan the turning round on ψN's points (``view``), once, as it starts."""
        if self.view is None or not self.cfg.plan_view:
            return
        s = np.arange(-self.cfg.pivot_search_m, self.cfg.pivot_search_m + 1e-9, 0.01)
        s = s[np.argsort(np.abs(s - self.pivot[0]), kind="stable")]  # nearest the default first
        pivots = np.r_[self.pivot[None], np.c_[s, np.full(len(s), self.pivot[1])]]
        P, self.drive_forwards, self.sense, self.planned_points = plan_turning_round(
            pose_err, self.view, pivots
        )
        self.pivot = P
        self.facing = True

    def _to_pivot(self, pose_err: np.ndarray) -> tuple[float, float]:
        """(distance, bearing) of the pivot from the axle, the bearing from the heading."""
        d = self.pivot - np.asarray(pose_err[:2], float)
        bearing = math.remainder(math.atan2(d[1], d[0]) - float(pose_err[2]), 2 * math.pi)
        return float(math.hypot(*d)), bearing

    def command(self, pose_err: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        phi = math.remainder(float(pose_err[2]), 2 * math.pi)
        if self.stage is None:
            self.stage = "pivot" if abs(phi) > math.radians(cfg.turn_first_deg) else "polar"
            if self.stage == "pivot":
                self._plan(pose_err)
        if self.stage == "pivot":
            dist, bearing = self._to_pivot(pose_err)
            if dist > cfg.pivot_tol_m:
                facing = self._facing(bearing)
                if self.facing and abs(facing) > math.radians(10.0):
                    # planned: turn on the spot first, as the plan predicted the view for
                    return np.array([0.0, cfg.gain_alpha * facing])
                self.facing = False
                return np.array(
                    [cfg.gain_distance * dist * math.cos(bearing), cfg.gain_alpha * facing]
                )
            self.stage = "turn"
        if self.stage == "turn":
            r = turn_remaining(phi, self.sense)
            if abs(r) > math.radians(2.0):
                return np.array([0.0, cfg.gain_alpha * r])
            self.stage = "polar"
        e, alpha, _ = polar_coordinates(*(float(a) for a in pose_err))
        if e > cfg.position_deadband_m:
            a_now = abs(math.remainder(alpha + (math.pi if self.backwards else 0.0), 2 * math.pi))
            if a_now > math.pi / 2 + math.radians(cfg.direction_hysteresis_deg):
                self.backwards = not self.backwards
        if self.backwards:
            v, w = posture_law(_reversed(pose_err), cfg)
            return np.array([-v, w])
        return posture_law(pose_err, cfg)

    def _facing(self, bearing: float) -> float:
        """The heading change that points the robot's front (or its back) at the pivot."""
        forwards = self.drive_forwards
        if forwards is None:
            forwards = abs(bearing) <= math.pi / 2
        return bearing if forwards else math.remainder(bearing - math.pi, 2 * math.pi)

    def progress_value(self, pose_err: np.ndarray) -> float:
        """What the current stage decreases, scaled so that every value of a stage lies
        below every value of the stage before (a stage change is progress) while the
        relative fall within a stage is that stage's own: planned, 1e7 × the heading change
        left to face the pivot (rad, ≥ 10°); 1e6 × the distance to the pivot (m, ≥
        ``pivot_tol_m``), then 1e3 × the turn left (rad, ≥ 2°), then Aicardi's V (< 13)."""
        if self.stage == "pivot":
            dist, bearing = self._to_pivot(pose_err)
            if self.facing:
                return 1e7 * abs(self._facing(bearing))
            return 1e6 * dist
        if self.stage == "turn":
            return 1e3 * abs(turn_remaining(float(pose_err[2]), self.sense))
        return lyapunov(_reversed(pose_err) if self.backwards else pose_err, self.cfg)


class PostureConvergence:
    """Converged when the mean of the planar errors over ``hold_s`` is within the
    tolerances (a single near-goal estimate jitters with the image noise)."""

    def __init__(self, cfg: PostureConfig, dt_s: float = 0.04):
        self.cfg = cfg
        #: estimates averaged (``hold_s`` in control periods, at least one)
        self.hold_steps = max(1, int(round(cfg.hold_s / dt_s)))
        self._last: list[np.ndarray] = []

    def update(self, pose_err: np.ndarray) -> bool:
        cfg = self.cfg
        self._last = [*self._last, np.asarray(pose_err, float)][-self.hold_steps :]
        if len(self._last) < self.hold_steps:
            return False
        m = np.mean(self._last, axis=0)
        return bool(math.hypot(m[0], m[1]) <= cfg.tol_m and abs(math.degrees(m[2])) <= cfg.tol_deg)

    def mean_error(self) -> float:
        """|(x, y)| of the mean estimate, in metres (nan before any estimate)."""
        if not self._last:
            return math.nan
        m = np.mean(self._last, axis=0)
        return float(math.hypot(m[0], m[1]))
