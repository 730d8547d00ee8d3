"""A differential-drive (unicycle) robot carrying the camera over the floor z = 0.

Geometry (one convention, used by the simulator, the route base and the posture law):

- The floor is the scene plane z = 0 (DESIGN.md §2/§4: the photos lie on it, the camera
  looks down at it from above). The robot rolls on it: its *base frame* b has its origin
  at the centre of the wheel axle on the floor, x forward, y to the left, z up; its pose
  is planar, (x, y, θ) with θ the heading from world +x, counter-clockwise.
- The camera is rigidly mounted ``camera_forward_m`` ahead of the axle (and
  ``camera_left_m`` to its left) at ``camera_height_m`` above the floor. Its optical axis
  points down, tilted forward by ``camera_tilt_deg`` from the vertical; image "up" is the
  robot's forward direction, image x its right. In the world this is
  :func:`vismem.sim.camera.look_down_pose` with yaw θ − 90°, tilt τ towards azimuth θ.

Commands are u = (v, ω): forward speed of the axle centre (m/s) and turn rate (rad/s).
A constant u over dt is a body twist ξ_b = (v, 0, 0, 0, 0, ω); the camera, rigid on the
base, then moves by the twist ``J_r @ u`` in its own frame, exactly:
``w_T_c(t + dt) = w_T_c(t) @ twist_exp(dt · J_r u)`` with ``J_r = Ad(c_T_b) [e_x | e_ω]``,
a constant 6×2 matrix (:func:`robot_jacobian`). The pose is integrated in closed form
(the arc of a circle, or a segment when ω = 0), so the axle centre never slips sideways.

Limits, applied in this order at every step (:meth:`UnicycleRobot.limit`):

1. *speed*: u is scaled uniformly (its direction kept, as every saturation of vismem)
   until |v| ≤ ``max_speed_mps``, |ω| ≤ ``max_turn_rate_deg_s`` and both wheel speeds
   |v ± ω b/2| ≤ ``max_wheel_speed_mps`` (b = ``track_width_m``): a convex polygon of
   admissible commands;
2. *acceleration*: the change from the previous command is scaled uniformly until
   |Δv| ≤ ``max_accel_mps2`` dt and |Δω| ≤ ``max_turn_accel_deg_s2`` dt. The result lies on
   the segment between two admissible commands, so it stays within the speed limits.

Refs: the kinematic unicycle model and its nonholonomic constraint (ẋ sin θ − ẏ cos θ = 0):
Siciliano, Sciavicco, Villani, Oriolo, *Robotics: Modelling, Planning and Control*
(Springer 2009), §11.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vismem.geometry import pose_inv, skew, twist_exp
from vismem.options import option

#: tolerance on the height and attitude of a camera pose given to :meth:`UnicycleRobot.reset`
RESET_TOL_M = 1e-6
RESET_TOL_RAD = 1e-6


@dataclass(frozen=True)
class UnicycleConfig:
    """A differential-drive base and the camera mounted on it."""

    camera_height_m: float = option(
        0.30, doc="height of the camera centre above the floor", unit="m", min=0.01
    )
    camera_tilt_deg: float = option(
        0.0,
        doc="tilt of the optical axis from straight down, towards the front",
        unit="deg",
        min=0.0,
        max=60.0,
    )
    camera_forward_m: float = option(
        0.10, doc="camera centre ahead of the wheel axle's centre", unit="m"
    )
    camera_left_m: float = option(0.0, doc="camera centre left of the robot's axis", unit="m")
    track_width_m: float = option(0.30, doc="distance between the two wheels", unit="m", min=1e-3)
    max_speed_mps: float = option(
        0.08, doc="limit on |v|, the forward speed of the axle centre", unit="m/s", min=1e-4
    )
    max_turn_rate_deg_s: float = option(
        45.0, doc="limit on |ω|, the turn rate", unit="deg/s", min=1e-3
    )
    max_wheel_speed_mps: float = option(
        0.10, doc="limit on each wheel's ground speed |v ± ω b/2|", unit="m/s", min=1e-4
    )
    max_accel_mps2: float = option(
        0.5, doc="limit on |dv/dt| between control periods", unit="m/s²", min=1e-4
    )
    max_turn_accel_deg_s2: float = option(
        360.0, doc="limit on |dω/dt| between control periods", unit="deg/s²", min=1e-3
    )


def camera_mount(cfg: UnicycleConfig) -> np.ndarray:
    """``b_T_c``: the camera pose in the robot's base frame (see the module docstring)."""
    from vismem.sim.camera import look_down_pose

    return look_down_pose(
        (cfg.camera_forward_m, cfg.camera_left_m, cfg.camera_height_m),
        yaw_deg=-90.0,
        tilt_deg=cfg.camera_tilt_deg,
        tilt_azimuth_deg=0.0,
    )


def planar_pose(x: float, y: float, theta: float) -> np.ndarray:
    """``w_T_b`` (4×4) of the planar pose (x, y, θ) on the floor."""
    c, s = math.cos(theta), math.sin(theta)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = (x, y)
    return T


def robot_jacobian(b_T_c: np.ndarray) -> np.ndarray:
    """J_r (6×2): the camera twist (v, ω) in the camera frame produced by u = (v, ω_z).

    The body twist of the base is ξ_b = (v e_x, ω e_z); the camera's is its adjoint
    ``Ad(c_T_b) ξ_b``: ω_c = c_R_b ω_b and v_c = c_R_b (v_b + ω_b × b_p_c).
    """
    R_cb = b_T_c[:3, :3].T
    p = b_T_c[:3, 3]
    e_x, e_z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    J = np.zeros((6, 2))
    J[:3, 0] = R_cb @ e_x
    J[:3, 1] = R_cb @ (skew(e_z) @ p)
    J[3:, 1] = R_cb @ e_z
    return J


def integrate_unicycle(pose: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """(x, y, θ) after driving with the constant command u = (v, ω) for dt: the exact arc."""
    x, y, th = (float(a) for a in pose)
    v, w = float(u[0]), float(u[1])
    dth = w * dt
    # chord of the arc: length v dt · sinc(ωdt/2), along the mean heading θ + ωdt/2
    half = 0.5 * dth
    chord = v * dt * (math.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0)
    mid = th + half
    return np.array([x + chord * math.cos(mid), y + chord * math.sin(mid), th + dth])


@dataclass(frozen=True)
class LimitedCommand:
    """A command after the limits: what the wheels realise, and what limited it."""

    u: np.ndarray
    speed_scale: float
    accel_scale: float


class UnicycleRobot:
    """A differential-drive robot (see the module docstring); the robot interface of
    :mod:`vismem.sim.robot` with commands u = (v, ω) instead of camera twists."""

    kind = "unicycle"
    #: number of command components (the robot Jacobian is 6 × m)
    n_commands = 2

    def __init__(self, cfg: UnicycleConfig | None = None):
        self.cfg = cfg = cfg or UnicycleConfig()
        self.b_T_c = camera_mount(cfg)
        self.c_T_b = pose_inv(self.b_T_c)
        self.J_r = robot_jacobian(self.b_T_c)
        self.pose = np.zeros(3)
        #: the command realised in the last step (the acceleration limit's reference)
        self.u = np.zeros(2)
        self.w_T_c = self.b_T_c.copy()

    # -- kinematics -----------------------------------------------------------------

    def jacobian(self) -> np.ndarray:
        """J_r (6×2), constant: the camera twist in the camera frame is ``J_r @ u``."""
        return self.J_r

    @property
    def w_T_b(self) -> np.ndarray:
        return planar_pose(*self.pose)

    def camera_pose(self, pose: np.ndarray) -> np.ndarray:
        """``w_T_c`` of the camera when the base is at ``pose`` = (x, y, θ)."""
        return planar_pose(*pose) @ self.b_T_c

    def limit(self, u_cmd: np.ndarray, dt: float) -> LimitedCommand:
        """The command the wheels realise for the requested ``u_cmd`` (module docstring)."""
        c = self.cfg
        v, w = float(u_cmd[0]), float(u_cmd[1])
        w_max = math.radians(c.max_turn_rate_deg_s)
        half_b = 0.5 * c.track_width_m
        ratios = [
            abs(v) / c.max_speed_mps,
            abs(w) / w_max,
            abs(v + w * half_b) / c.max_wheel_speed_mps,
            abs(v - w * half_b) / c.max_wheel_speed_mps,
        ]
        s_speed = 1.0 / max(1.0, *ratios)
        u_sat = np.array([v, w]) * s_speed
        du = u_sat - self.u
        a_lim = np.array([c.max_accel_mps2, math.radians(c.max_turn_accel_deg_s2)]) * dt
        peak = float(np.max(np.abs(du) / a_lim))
        s_acc = 1.0 if peak <= 1.0 else 1.0 / peak
        return LimitedCommand(self.u + s_acc * du, s_speed, s_acc)

    # -- the robot interface --------------------------------------------------------

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """Put the base at (x, y, θ), at rest."""
        self.pose = np.array([x, y, theta], float)
        self.u = np.zeros(2)
        self.w_T_c = self.camera_pose(self.pose)

    def base_pose_of_camera(self, w_T_c: np.ndarray) -> tuple[np.ndarray | None, str]:
        """(x, y, θ) of the base that puts the camera at ``w_T_c``, or (None, why not)."""
        w_T_b = np.asarray(w_T_c, float) @ self.c_T_b
        z_axis = w_T_b[:3, 2]
        tilt = math.acos(max(-1.0, min(1.0, float(z_axis[2]))))
        if abs(w_T_b[2, 3]) > RESET_TOL_M or tilt > RESET_TOL_RAD:
            c = self.cfg
            return None, (
                f"the camera of this unicycle sits {c.camera_height_m:g} m above the floor, "
                f"tilted {c.camera_tilt_deg:g} deg forward (robot.unicycle); this camera pose "
                f"would put the base {w_T_b[2, 3]:.4g} m above the floor, tilted "
                f"{math.degrees(tilt):.3g} deg. Give views at that height and tilt, the tilt "
                "towards the heading (tilt_azimuth_deg = yaw_deg + 90)"
            )
        return planar_pose_of(w_T_b), ""

    def reset(self, w_T_c: np.ndarray):
        """Put the robot, at rest, where its camera is at ``w_T_c``; refused (the robot does
        not move) if no floor pose of the base gives that camera pose."""
        from vismem.sim.robot import RobotStatus

        w_T_c = np.asarray(w_T_c, float)
        if w_T_c.shape != (4, 4) or not np.isfinite(w_T_c).all():
            return RobotStatus(False, "bad pose: expected a finite 4x4 matrix")
        pose, why = self.base_pose_of_camera(w_T_c)
        if pose is None:
            return RobotStatus(False, f"unreachable: {why}")
        self.set_pose(*pose)
        return RobotStatus(True)

    def step(self, u_cmd: np.ndarray, dt: float):
        """Drive for ``dt`` seconds with the command ``u_cmd`` = (v, ω), within the limits."""
        from vismem.sim.robot import RobotStatus

        u_cmd = np.asarray(u_cmd, float)
        if u_cmd.shape != (2,) or not np.isfinite(u_cmd).all() or not dt > 0:
            return RobotStatus(False, "bad command: the unicycle takes a finite (v, ω) and dt > 0")
        lim = self.limit(u_cmd, dt)
        self.pose = integrate_unicycle(self.pose, lim.u, dt)
        self.u = lim.u
        self.w_T_c = self.camera_pose(self.pose)
        notes = []
        if lim.speed_scale < 1.0:
            notes.append(f"speed limit: scaled by {lim.speed_scale:.3g}")
        if lim.accel_scale < 1.0:
            notes.append(f"acceleration limit: scaled by {lim.accel_scale:.3g}")
        return RobotStatus(True, "; ".join(notes), velocity_scale=lim.speed_scale)

    def close(self) -> None:
        pass


def planar_pose_of(w_T_b: np.ndarray) -> np.ndarray:
    """(x, y, θ) of a base pose on the floor (its translation and heading)."""
    return np.array([w_T_b[0, 3], w_T_b[1, 3], math.atan2(w_T_b[1, 0], w_T_b[0, 0])], float)


def camera_twist_exact(J_r: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """``c(t)_T_c(t+dt)``: the camera's motion over dt under the constant command u."""
    return twist_exp(dt * (J_r @ np.asarray(u, float)))


def route_poses(waypoints: np.ndarray, step_m: float, turn_step_deg: float) -> list[np.ndarray]:
    """Base poses (x, y, θ) every ``step_m`` of axle travel along a driven route.

    The robot drives the polyline ``waypoints`` (n, 2) straight from one waypoint to the
    next, heading along the segment, and turns in place at each inner waypoint; during a
    turn a pose is kept every ``turn_step_deg`` (the camera, ahead of the axle, swings
    across the floor as the robot turns, so views of a long turn would share little).
    The first and the last waypoint are always kept.
    """
    P = np.asarray(waypoints, float).reshape(-1, 2)
    poses: list[np.ndarray] = []
    heading = None
    carried = 0.0  # axle travel since the last kept pose
    for a, b in zip(P[:-1], P[1:], strict=True):
        seg = b - a
        length = float(np.hypot(*seg))
        th = math.atan2(seg[1], seg[0])
        if heading is None:
            poses.append(np.array([a[0], a[1], th]))
        else:
            turn = math.remainder(th - heading, 2 * math.pi)
            n = int(math.ceil(abs(math.degrees(turn)) / turn_step_deg - 1e-9))
            if n and np.hypot(*(poses[-1][:2] - a)) > 1e-9:
                poses.append(np.array([a[0], a[1], heading]))  # arriving at the waypoint
            poses.extend(np.array([a[0], a[1], heading + turn * k / n]) for k in range(1, n + 1))
            th = heading + turn
            if n:
                carried = 0.0
        heading = th
        s = step_m - carried
        while s < length - 1e-9:
            q = a + seg * (s / length)
            poses.append(np.array([q[0], q[1], heading]))
            s += step_m
        carried = length - (s - step_m)
    last = poses[-1]
    end = P[-1]
    if np.hypot(*(last[:2] - end)) > 1e-9:
        poses.append(np.array([end[0], end[1], heading]))
    return poses
