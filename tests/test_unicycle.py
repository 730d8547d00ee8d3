"""The differential-drive robot: its Jacobian, its kinematics, its limits, the route base
and the posture law (vismem/sim/unicycle.py, vismem/posture.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vismem.control import decompose_with_normal
from vismem.geometry import decompose_homography, homography_from_pose, pose_inv, twist_exp
from vismem.posture import (
    GoalView,
    PostureConfig,
    PostureConvergence,
    PostureLaw,
    floor_normal,
    planar_error,
    posture_law,
)
from vismem.sim.unicycle import (
    UnicycleConfig,
    UnicycleRobot,
    integrate_unicycle,
    planar_pose,
    planar_pose_of,
    route_poses,
)

MOUNTS = [
    UnicycleConfig(),
    UnicycleConfig(camera_tilt_deg=25.0, camera_forward_m=0.15, camera_left_m=-0.03),
    UnicycleConfig(camera_height_m=0.5, camera_tilt_deg=40.0, camera_forward_m=-0.05),
]


def _vee_rotation(R: np.ndarray) -> np.ndarray:
    return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


@pytest.mark.parametrize("cfg", MOUNTS)
def test_jacobian_matches_finite_differences(cfg):
    """J_r u is the camera twist (camera frame) of the exact unicycle motion, compared with
    a central difference of the simulated camera poses."""
    rng = np.random.default_rng(1)
    robot = UnicycleRobot(cfg)
    J = robot.jacobian()
    h = 1e-5
    for _ in range(20):
        pose = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)]
        u = np.r_[rng.uniform(-0.2, 0.2), rng.uniform(-1.5, 1.5)]
        T0 = robot.camera_pose(pose)
        Tp = pose_inv(T0) @ robot.camera_pose(integrate_unicycle(pose, u, h))
        Tm = pose_inv(T0) @ robot.camera_pose(integrate_unicycle(pose, u, -h))
        D = (Tp - Tm) / (2 * h)  # the twist's 4x4 hat at t = 0
        twist_fd = np.r_[D[:3, 3], _vee_rotation(D[:3, :3])]
        np.testing.assert_allclose(J @ u, twist_fd, atol=1e-8)


@pytest.mark.parametrize("cfg", MOUNTS)
def test_camera_moves_exactly_by_the_twist_of_J_r(cfg):
    """Over a whole (long) period the camera's motion is exp(dt J_r u): the robot Jacobian
    a controller uses is exact, not a first-order approximation."""
    rng = np.random.default_rng(2)
    robot = UnicycleRobot(cfg)
    for _ in range(10):
        pose = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)]
        u = np.r_[rng.uniform(-0.2, 0.2), rng.uniform(-2.0, 2.0)]
        dt = rng.uniform(0.01, 1.5)
        T0 = robot.camera_pose(pose)
        T1 = robot.camera_pose(integrate_unicycle(pose, u, dt))
        np.testing.assert_allclose(pose_inv(T0) @ T1, twist_exp(dt * robot.J_r @ u), atol=1e-12)


def _body_twist(w_T_a: np.ndarray, w_T_b: np.ndarray) -> np.ndarray:
    """The constant body twist (v_x, v_y, ω)·dt that moves the planar pose a onto b (SE(2) log)."""
    d = pose_inv(w_T_a) @ w_T_b
    dth = math.atan2(d[1, 0], d[0, 0])
    if abs(dth) < 1e-12:
        Vinv = np.eye(2)
    else:
        a, b = math.sin(dth) / dth, (1 - math.cos(dth)) / dth
        Vinv = np.linalg.inv(np.array([[a, -b], [b, a]]))
    return np.r_[Vinv @ d[:2, 3], dth]


def _drive(cfg: UnicycleConfig, n: int, seed: int):
    """Drive with wild random commands; return the ground-truth base poses of every step,
    recovered from the camera pose (w_T_c · c_T_b), and dt."""
    rng = np.random.default_rng(seed)
    robot = UnicycleRobot(cfg)
    robot.set_pose(0.1, -0.2, 0.3)
    dt = 0.04
    poses = [robot.w_T_c @ robot.c_T_b]
    for k in range(n):
        if k % 7 == 0:
            u = np.r_[rng.uniform(-1, 1), rng.uniform(-6, 6)] * rng.choice([0.01, 1, 10])
        st = robot.step(u, dt)
        assert st.ok
        poses.append(robot.w_T_c @ robot.c_T_b)
    return poses, dt


@pytest.mark.parametrize("cfg", MOUNTS[:2])
def test_no_lateral_slip_and_no_limit_exceeded(cfg):
    """From the ground-truth camera poses: the base stays on the floor and upright, the axle
    centre never moves along the axle (the constant twist joining consecutive poses has
    v_y = 0), and the realised (v, ω) respects every speed, wheel and acceleration limit."""
    poses, dt = _drive(cfg, 400, seed=3)
    w_max = math.radians(cfg.max_turn_rate_deg_s)
    a_w = math.radians(cfg.max_turn_accel_deg_s2)
    u_prev = np.zeros(2)
    saturated = {"v": 0, "w": 0, "wheel": 0, "accel": 0}
    for a, b in zip(poses[:-1], poses[1:], strict=True):
        assert abs(b[2, 3]) < 1e-12 and abs(b[2, 2] - 1.0) < 1e-12  # on the floor, upright
        vx, vy, dth = _body_twist(a, b) / dt
        assert abs(vy) < 1e-9, "lateral slip of the axle centre"
        v, w = vx, dth
        tol = 1e-9
        assert abs(v) <= cfg.max_speed_mps + tol
        assert abs(w) <= w_max + tol
        for wheel in (v + w * cfg.track_width_m / 2, v - w * cfg.track_width_m / 2):
            assert abs(wheel) <= cfg.max_wheel_speed_mps + tol
        assert abs(v - u_prev[0]) <= cfg.max_accel_mps2 * dt + tol
        assert abs(w - u_prev[1]) <= a_w * dt + tol
        saturated["v"] += abs(v) > cfg.max_speed_mps - 1e-6
        saturated["w"] += abs(w) > w_max - 1e-6
        saturated["wheel"] += (
            max(abs(v + w * cfg.track_width_m / 2), abs(v - w * cfg.track_width_m / 2))
            > cfg.max_wheel_speed_mps - 1e-6
        )
        saturated["accel"] += (
            abs(v - u_prev[0]) > cfg.max_accel_mps2 * dt - 1e-9
            or abs(w - u_prev[1]) > a_w * dt - 1e-9
        )
        u_prev = np.array([v, w])
    # the commands were wild enough that the limits were reached, not merely respected
    assert saturated["wheel"] > 20 and saturated["accel"] > 20, saturated


def test_speed_saturation_keeps_the_direction():
    cfg = UnicycleConfig(max_accel_mps2=100.0, max_turn_accel_deg_s2=1e5)
    robot = UnicycleRobot(cfg)
    lim = robot.limit(np.array([1.0, 2.0]), 0.04)
    assert lim.speed_scale < 1.0
    assert abs(lim.u[0] * 2.0 - lim.u[1] * 1.0) < 1e-12


def test_reset_places_the_base_under_the_camera_and_refuses_other_poses():
    cfg = MOUNTS[1]
    robot = UnicycleRobot(cfg)
    target = UnicycleRobot(cfg).camera_pose(np.array([0.3, -0.1, 2.0]))
    assert robot.reset(target).ok
    np.testing.assert_allclose(robot.pose, [0.3, -0.1, 2.0], atol=1e-12)
    np.testing.assert_allclose(robot.w_T_c, target, atol=1e-12)
    too_high = target.copy()
    too_high[2, 3] += 0.01
    st = robot.reset(too_high)
    assert not st.ok and st.reason.startswith("unreachable") and "robot.unicycle" in st.reason
    np.testing.assert_allclose(robot.pose, [0.3, -0.1, 2.0], atol=1e-12)  # did not move
    assert not robot.step(np.zeros(6), 0.04).ok  # a camera twist is not a unicycle command


def test_the_camera_looks_forward_down_as_documented():
    from vismem.sim.camera import look_down_pose

    cfg = UnicycleConfig(camera_tilt_deg=20.0, camera_forward_m=0.1)
    robot = UnicycleRobot(cfg)
    th = 0.7
    T = robot.camera_pose(np.array([0.2, 0.1, th]))
    fwd = np.array([math.cos(th), math.sin(th), 0.0])
    np.testing.assert_allclose(T[:3, 3], [0.2 + 0.1 * fwd[0], 0.1 + 0.1 * fwd[1], 0.3], atol=1e-12)
    np.testing.assert_allclose(
        T, look_down_pose(T[:3, 3], math.degrees(th) - 90, 20.0, math.degrees(th)), atol=1e-12
    )
    # image up (camera -y) is the heading, tilted down; the optical axis leans forward
    assert (-T[:3, 1]) @ fwd > 0.9 and T[:3, 2] @ fwd > 0.3


def test_route_poses_every_step_and_turns_in_place():
    W = [(-0.2, 0.1), (-0.2, -0.1), (0.2, -0.1)]
    poses = np.array(route_poses(W, 0.05, 30.0))
    np.testing.assert_allclose(poses[0], [-0.2, 0.1, -math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(poses[-1][:2], W[-1], atol=1e-12)
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    turns = np.abs(np.diff(poses[:, 2]))
    moving = steps > 1e-12
    assert np.all(steps[moving] <= 0.05 + 1e-9) and np.all(turns[moving] < 1e-12)
    # a 90° turn at the corner in three 30° steps, on the spot
    assert np.sum(~moving) == 3 and np.allclose(turns[~moving], math.pi / 6)
    # axle travel 0.2 + 0.4 m: a view every 0.05 m
    assert np.sum(moving) == 12


def test_route_base_views_are_the_robots_camera_poses():
    from vismem.stages.capture_base import BaseViewsConfig, base_views

    mount = UnicycleConfig(camera_tilt_deg=10.0)
    cfg = BaseViewsConfig(
        mode="route", route_waypoints_m=((0.0, 0.0), (0.2, 0.0)), route_step_m=0.1
    )
    views = base_views(cfg, mount)
    assert [n for n, _ in views] == ["route000", "route001", "route002"]
    robot = UnicycleRobot(mount)
    for _, T in views:
        assert robot.reset(T).ok  # reachable by the robot that drove the route
    np.testing.assert_allclose([robot.pose for _ in [0]][0], [0.2, 0.0, 0.0], atol=1e-12)


# --------------------------------------------------------------------------- posture law


def _t_H_N(robot: UnicycleRobot, w_T_c: np.ndarray, w_T_cd: np.ndarray):
    """The true Euclidean t_H_N (desired view into the current one) of the floor."""
    t_T_N = pose_inv(w_T_c) @ w_T_cd
    n_N = w_T_cd[:3, :3].T @ np.array([0.0, 0.0, -1.0])  # the floor's normal, away from ψN
    d_N = float(w_T_cd[2, 3])
    return homography_from_pose(t_T_N, n_N, d_N), n_N


def test_planar_error_from_the_homography_is_the_true_relative_pose():
    rng = np.random.default_rng(4)
    for cfg in MOUNTS:
        robot = UnicycleRobot(cfg)
        for _ in range(10):
            goal = np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-3, 3)]
            cur = np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-3, 3)]
            H, n_N = _t_H_N(robot, robot.camera_pose(cur), robot.camera_pose(goal))
            np.testing.assert_allclose(n_N, floor_normal(robot.b_T_c), atol=1e-12)
            dec = decompose_homography(H, n_hint=n_N)
            err = planar_error(dec.R, dec.t_over_d, cfg.camera_height_m, robot.b_T_c)
            np.testing.assert_allclose(
                planar_error(*decompose_with_normal(H, n_N), cfg.camera_height_m, robot.b_T_c),
                err,
                atol=1e-9,
            )
            truth = planar_pose_of(pose_inv(planar_pose(*goal)) @ planar_pose(*cur))
            np.testing.assert_allclose(err, truth, atol=1e-9)


def _servo_posture(
    cfg_robot, cfg_law, start, goal, noise=0.0, rng=None, max_steps=3000, smart=True, view=None
):
    """The posture law on the pose decomposed from t_H_N (plus optional noise on H);
    ``smart=False``: Aicardi's law alone (no turn-first, forward only); ``view``: the
    :class:`GoalView` that plans the turning round, and ``_servo_posture.fewest_seen`` the
    fewest of its points the true camera had in C_free."""
    robot = UnicycleRobot(cfg_robot)
    robot.set_pose(*start)
    w_T_cd = robot.camera_pose(goal)
    conv = PostureConvergence(cfg_law)
    law = PostureLaw(cfg_law, tuple(robot.b_T_c[:2, 3]), view)
    dt = 0.04
    fewest = math.inf
    us = []
    camera_excursion = 0.0
    steps = max_steps
    for k in range(max_steps):
        camera_excursion = max(
            camera_excursion, float(np.linalg.norm(robot.w_T_c[:2, 3] - w_T_cd[:2, 3]))
        )
        if view is not None:
            fewest = min(fewest, _seen(robot.w_T_c, pose_inv(planar_pose(*goal)), view))
        H, n_N = _t_H_N(robot, robot.w_T_c, w_T_cd)
        if noise:
            H = H + rng.normal(0.0, noise, (3, 3))
        R, t_over_d = decompose_with_normal(H, floor_normal(robot.b_T_c))
        err = planar_error(R, t_over_d, cfg_robot.camera_height_m, robot.b_T_c)
        if conv.update(err):
            steps = k
            break
        robot.step(law.command(err) if smart else posture_law(err, cfg_law), dt)
        us.append(robot.u.copy())
    _servo_posture.camera_excursion = camera_excursion
    _servo_posture.fewest_seen = fewest
    return robot, steps, us


@pytest.mark.parametrize("cfg", MOUNTS[:2])
def test_posture_law_converges_from_random_starts(cfg):
    """20 random starts (0.05–0.4 m away, any heading, goals behind or beside included): the
    robot reaches the desired pose within the tolerance — position and heading."""
    rng = np.random.default_rng(5)
    law = PostureConfig()
    for _ in range(20):
        goal = np.r_[rng.uniform(-0.3, 0.3, 2), rng.uniform(-math.pi, math.pi)]
        r, a = rng.uniform(0.05, 0.4), rng.uniform(-math.pi, math.pi)
        start = np.r_[goal[:2] + r * np.array([math.cos(a), math.sin(a)]), rng.uniform(-3, 3)]
        robot, steps, us = _servo_posture(cfg, law, start, goal)
        assert steps < 3000, f"no convergence from {start} to {goal}"
        e = planar_pose_of(pose_inv(planar_pose(*goal)) @ robot.w_T_b)
        assert math.hypot(e[0], e[1]) <= law.tol_m * 1.01
        assert abs(math.degrees(e[2])) <= law.tol_deg * 1.01
        U = np.array(us)
        assert np.all(np.abs(U[:, 0]) <= cfg.max_speed_mps + 1e-12)
        assert np.all(np.abs(U[:, 1]) <= math.radians(cfg.max_turn_rate_deg_s) + 1e-12)


def test_posture_law_converges_with_a_noisy_homography():
    """Noise on t_H_N (1e-4 per entry, ~0.06 px at f = 600) still converges within 1 cm, 1°."""
    rng = np.random.default_rng(6)
    cfg = MOUNTS[1]
    law = PostureConfig(tol_m=0.004, tol_deg=0.4)
    for _ in range(5):
        goal = np.r_[0.0, 0.0, rng.uniform(-math.pi, math.pi)]
        start = np.r_[rng.uniform(-0.25, 0.25, 2), rng.uniform(-3, 3)]
        robot, steps, _ = _servo_posture(cfg, law, start, goal, noise=1e-4, rng=rng)
        assert steps < 3000
        e = planar_pose_of(pose_inv(planar_pose(*goal)) @ robot.w_T_b)
        assert math.hypot(e[0], e[1]) <= 0.01 and abs(math.degrees(e[2])) <= 1.0


def test_the_25d_law_through_J_r_cannot_reach_a_pose_beside_the_robot():
    """Why the posture law (Brockett): F_a = -ε X_t carried to the wheels by J_r⁺ stops
    short when the goal lies beside the robot — the least-squares command has no component
    that moves the axle sideways — while the posture law gets there."""
    from vismem.control import final_law

    cfg = UnicycleConfig()
    robot = UnicycleRobot(cfg)
    start, goal = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.15, 0.0])
    robot.set_pose(*start)
    w_T_cd = robot.camera_pose(goal)
    Jp = np.linalg.pinv(robot.J_r)
    for _ in range(1500):
        H, n_N = _t_H_N(robot, robot.w_T_c, w_T_cd)
        dec = decompose_homography(H, n_hint=n_N)
        twist_s = final_law(dec.R, dec.t_over_d, 2.0)
        twist = np.r_[cfg.camera_height_m * twist_s[:3], twist_s[3:]]
        robot.step(Jp @ twist, 0.04)
    e_naive = planar_pose_of(pose_inv(planar_pose(*goal)) @ robot.w_T_b)
    assert math.hypot(e_naive[0], e_naive[1]) > 0.03  # stuck a few cm away at least
    robot2, steps, _ = _servo_posture(cfg, PostureConfig(), start, goal)
    e = planar_pose_of(pose_inv(planar_pose(*goal)) @ robot2.w_T_b)
    assert steps < 3000 and math.hypot(e[0], e[1]) < 0.003


@pytest.mark.parametrize("smart", [True, False])
def test_posture_law_from_random_starts_also_without_the_two_choices(smart):
    """Aicardi's law alone (forward only, no turning round below the desired camera)
    converges as well: PostureLaw's choices change the manoeuvre, not the convergence."""
    rng = np.random.default_rng(8)
    cfg, law = MOUNTS[0], PostureConfig()
    for _ in range(8):
        goal = np.r_[rng.uniform(-0.3, 0.3, 2), rng.uniform(-math.pi, math.pi)]
        start = np.r_[goal[:2] + rng.uniform(-0.2, 0.2, 2), rng.uniform(-3, 3)]
        robot, steps, _ = _servo_posture(cfg, law, start, goal, smart=smart)
        e = planar_pose_of(pose_inv(planar_pose(*goal)) @ robot.w_T_b)
        assert steps < 3000 and math.hypot(e[0], e[1]) <= law.tol_m * 1.01


def test_turning_first_keeps_the_camera_near_the_desired_view():
    """The case measured in the mobile batch: the camera over the desired view but the robot
    facing the other way (the potential does not steer the heading). Driving the axle below
    the desired camera, turning there and backing up keeps the camera within about twice its
    offset from the desired camera; Aicardi's law alone loops round and takes it further."""
    cfg = UnicycleConfig(camera_forward_m=0.08)
    goal = np.array([0.0, 0.0, 0.0])
    a = cfg.camera_forward_m
    start = np.array([2 * a, 0.01, math.pi - 0.1])  # camera ~1 cm from the goal's, reversed
    _, steps, _ = _servo_posture(cfg, PostureConfig(), start, goal)
    smart = _servo_posture.camera_excursion
    assert steps < 3000 and smart <= 2 * a + 0.01
    _servo_posture(cfg, PostureConfig(), start, goal, smart=False)
    assert _servo_posture.camera_excursion > 1.5 * smart


K_MOBILE = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
C_FREE = (40.0, 599.0, 40.0, 439.0)


def _seen(w_T_c: np.ndarray, g_T_w: np.ndarray, view: GoalView) -> int:
    """ψN's floor points (goal frame) inside C_free of the true camera w_T_c, projected
    directly (not through GoalView.count, which it checks)."""
    P = np.c_[view.points, np.zeros(len(view.points)), np.ones(len(view.points))]
    c = (pose_inv(g_T_w @ w_T_c) @ P.T)[:3]
    u, v = K_MOBILE[:2] @ (c / c[2])
    inside = (c[2] > 0) & (u >= C_FREE[0]) & (u <= C_FREE[1]) & (v >= C_FREE[2]) & (v <= C_FREE[3])
    return int(inside.sum())


def test_the_planned_turning_round_keeps_the_desired_views_points_in_view():
    """Measured on seed 1 of the mobile batch: ψN's points all on its left third (one photo),
    the robot 17 cm from the goal facing 155° away. Turning round below the desired camera
    the short way took all but a few of them out of C_free (the run was lost); the plan on
    ψN's points (pivot on the goal's line, drive direction, the turn's sense) keeps enough of
    them in view all along (measured: 97 of the 216 against 18), and still converges."""
    cfg = UnicycleConfig(camera_forward_m=0.08, track_width_m=0.16, max_speed_mps=0.05,
                         max_turn_rate_deg_s=30.0, max_wheel_speed_mps=0.07)  # fmt: skip
    robot = UnicycleRobot(cfg)
    uu, vv = np.meshgrid(np.linspace(10, 270, 14), np.linspace(80, 470, 20))
    view = GoalView(np.c_[uu.ravel(), vv.ravel()], K_MOBILE, robot.b_T_c, K_MOBILE, C_FREE)
    goal = np.array([0.3, -0.2, 1.0])
    start_g = np.array([0.098, 0.140, math.radians(-155.5)])  # in the goal's frame
    start = planar_pose_of(planar_pose(*goal) @ planar_pose(*start_g))
    at_goal = view.count(np.zeros((1, 3)))[0]
    assert at_goal == _seen(robot.camera_pose(goal), pose_inv(planar_pose(*goal)), view)
    law = PostureConfig()
    r, steps, _ = _servo_posture(cfg, law, start, goal, view=view)
    planned = _servo_posture.fewest_seen
    e = planar_pose_of(pose_inv(planar_pose(*goal)) @ r.w_T_b)
    assert steps < 3000 and math.hypot(e[0], e[1]) <= law.tol_m * 1.01
    assert abs(math.degrees(e[2])) <= law.tol_deg * 1.01
    _servo_posture(cfg, PostureConfig(plan_view=False), start, goal, view=view)
    unplanned = _servo_posture.fewest_seen
    assert planned >= 0.3 * at_goal and planned >= 3 * unplanned, (planned, unplanned, at_goal)
