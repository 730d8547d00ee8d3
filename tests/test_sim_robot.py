"""Simulator robots: the free camera and the UR5 (Pinocchio kinematics, pybullet checks)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vismem.errors import BadInput
from vismem.geometry import pose_inv, twist_exp
from vismem.options import from_mapping
from vismem.sim.camera import look_down_pose
from vismem.sim.robot import (
    FreeCamera,
    RobotConfig,
    UR5Robot,
    find_ur5_urdf,
    make_robot,
)


def _log6(T: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    return pin.log6(pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())).vector


def _rot_err(R: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))


@pytest.fixture(scope="module")
def ur5() -> UR5Robot:
    robot = UR5Robot(RobotConfig())
    yield robot
    robot.close()


def _region_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Camera poses of the default task region: x in [-0.3, 0.3], y in [-0.2, 0.2],
    0.25-0.35 m above the plane, any yaw, tilt up to 30 degrees."""
    return [
        look_down_pose(
            (rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.25, 0.35)),
            yaw_deg=rng.uniform(-180, 180),
            tilt_deg=rng.uniform(0, 30),
            tilt_azimuth_deg=rng.uniform(-180, 180),
        )
        for _ in range(n)
    ]


# -- free camera --------------------------------------------------------------------


def test_free_camera_integration_matches_the_closed_form_screw():
    """A constant twist (a, 0, c, 0, 0, w) is a helix: rotation Rz(w t) about the optical
    axis, position (a/w sin wt, a/w (1 - cos wt), c t) in the start frame."""
    w_T_0 = look_down_pose((0.1, -0.05, 0.3), yaw_deg=25, tilt_deg=10, tilt_azimuth_deg=70)
    cam = FreeCamera()
    assert cam.reset(w_T_0).ok
    a, c, w, dt, n = 0.04, -0.01, 0.7, 0.01, 137
    for _ in range(n):
        assert cam.step(np.array([a, 0.0, c, 0.0, 0.0, w]), dt).ok
    t = n * dt
    T = np.eye(4)
    T[:3, :3] = [
        [math.cos(w * t), -math.sin(w * t), 0],
        [math.sin(w * t), math.cos(w * t), 0],
        [0, 0, 1],
    ]
    T[:3, 3] = [a / w * math.sin(w * t), a / w * (1 - math.cos(w * t)), c * t]
    assert np.abs(cam.w_T_c - w_T_0 @ T).max() < 1e-12
    assert not cam.step(np.array([np.nan, 0, 0, 0, 0, 0]), dt).ok
    assert not cam.step(np.zeros(6), 0.0).ok


def test_make_robot_and_config():
    assert isinstance(make_robot(RobotConfig(kind="free")), FreeCamera)
    cfg = from_mapping(RobotConfig, {"kind": "ur5", "base_xyz": [0.0, -0.4, 0.0]}, "robot")
    assert cfg.base_xyz == (0.0, -0.4, 0.0)
    with pytest.raises(BadInput):
        from_mapping(RobotConfig, {"kind": "ur10"}, "robot")
    with pytest.raises(BadInput):
        find_ur5_urdf("/nonexistent/ur5.urdf")
    urdf = find_ur5_urdf()
    assert urdf.name == "ur5_robot.urdf" and "joint_limited" not in str(urdf)


# -- UR5 ----------------------------------------------------------------------------


def test_ur5_ik_reaches_the_default_region(ur5):
    rng = np.random.default_rng(0)
    poses = _region_poses(rng, 60)
    # the region's extreme corners, highest and lowest, most tilted
    for x in (-0.3, 0.3):
        for y in (-0.2, 0.2):
            for z in (0.25, 0.35):
                for az in (0, 90, 180, 270):
                    poses.append(
                        look_down_pose((x, y, z), yaw_deg=az + 45, tilt_deg=30, tilt_azimuth_deg=az)
                    )
    for w_T_c in poses:
        st = ur5.reset(w_T_c)
        assert st.ok, (w_T_c[:3, 3], st.reason)
        assert np.linalg.norm(ur5.w_T_c[:3, 3] - w_T_c[:3, 3]) <= 1e-6
        assert _rot_err(ur5.w_T_c[:3, :3].T @ w_T_c[:3, :3]) <= 1e-5
        assert st.sigma_min > 0.03  # far from singularities: no damping needed
        assert np.all(ur5.q >= ur5.lower) and np.all(ur5.q <= ur5.upper)
        assert ur5.configuration_problem(ur5.q) == ""


def test_ur5_realises_camera_twists_within_one_percent(ur5):
    rng = np.random.default_rng(1)
    for w_T_c in _region_poses(rng, 10):
        assert ur5.reset(w_T_c).ok
        v = np.r_[rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.3, 0.3, 3)]
        T0 = ur5.w_T_c.copy()
        st = ur5.step(v, 0.01)
        assert st.ok and st.reason == "" and st.velocity_scale == 1.0
        moved = _log6(pose_inv(T0) @ ur5.w_T_c)
        assert np.linalg.norm(moved - 0.01 * v) <= 0.01 * np.linalg.norm(0.01 * v)
        expected = T0 @ twist_exp(0.01 * v)
        assert (
            np.abs(ur5.w_T_c[:3, 3] - expected[:3, 3]).max()
            < 0.01 * np.linalg.norm(0.01 * v[:3]) + 1e-5
        )


def test_ur5_pinocchio_fk_equals_pybullet(ur5):
    rng = np.random.default_rng(2)
    for w_T_c in _region_poses(rng, 5):
        assert ur5.reset(w_T_c).ok
        for _ in range(3):
            ur5.step(np.r_[rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.3, 0.3, 3)], 0.05)
        # default camera offset is zero: the camera frame is tool0
        T_pin = ur5.w_T_c
        T_bullet = ur5.link_pose_bullet("tool0")
        assert np.abs(T_pin - T_bullet).max() < 1e-6


def test_ur5_velocity_limit_scales_uniformly(ur5):
    assert ur5.reset(look_down_pose((0.1, 0.0, 0.3))).ok
    v = np.array([1.5, -0.5, 0.3, 0.0, 0.0, 2.0])  # far beyond the joint speed limit
    T0 = ur5.w_T_c.copy()
    q0 = ur5.q.copy()
    st = ur5.step(v, 0.01)
    assert st.ok and st.velocity_scale < 1.0 and "joint velocity limit" in st.reason
    qd = (ur5.q - q0) / 0.01
    assert np.max(np.abs(qd)) == pytest.approx(ur5.v_max.max(), rel=1e-9)
    moved = _log6(pose_inv(T0) @ ur5.w_T_c)
    # same direction as commanded, shorter
    cos = moved @ v / (np.linalg.norm(moved) * np.linalg.norm(v))
    assert cos > 0.9999 and np.linalg.norm(moved) < 0.01 * np.linalg.norm(v)


def test_ur5_joint_limit_stops_with_a_reason(ur5):
    assert ur5.reset(look_down_pose((0.0, 0.0, 0.3))).ok
    # turning about the optical axis winds wrist_3 up to its ±2π limit
    for _ in range(400):
        q_before, T_before = ur5.q.copy(), ur5.w_T_c.copy()
        st = ur5.step(np.array([0, 0, 0, 0, 0, 1.0]), 0.05)
        if not st.ok:
            break
    assert not st.ok and st.reason == "joint limit: wrist_3_joint"
    assert np.array_equal(ur5.q, q_before) and np.array_equal(ur5.w_T_c, T_before)
    # turning back is allowed
    assert ur5.step(np.array([0, 0, 0, 0, 0, -1.0]), 0.05).ok


def test_ur5_unreachable_and_inadmissible_poses(ur5):
    assert ur5.reset(look_down_pose((0.0, 0.0, 0.3))).ok
    q0 = ur5.q.copy()
    st = ur5.reset(look_down_pose((2.0, 0.0, 0.3)))
    assert not st.ok and st.reason == "unreachable"
    assert np.array_equal(ur5.q, q0)
    # a camera below the table: the arm would have to go through it
    st = ur5.reset(look_down_pose((0.0, 0.0, -0.05)))
    assert not st.ok and st.reason.startswith("unreachable")
    assert np.array_equal(ur5.q, q0)
    assert not ur5.reset(np.full((4, 4), np.nan)).ok


def test_ur5_collisions_are_reported(ur5):
    home = ur5.nominal_q()
    assert ur5.configuration_problem(home) == ""
    folded = home.copy()
    folded[2] = 3.0  # elbow folded onto the base
    assert ur5.configuration_problem(folded).startswith("self-collision:")
    dipped = np.array([0.0, 0.3, 0.5, -math.pi / 2, -math.pi / 2, 0.0])  # upper arm down
    assert ur5.configuration_problem(dipped).startswith("below table:")
    st = ur5.set_joints(folded)
    assert not st.ok and st.reason.startswith("self-collision:")
    # driving the camera down into the table stops before it goes through
    assert ur5.reset(look_down_pose((0.1, 0.0, 0.1))).ok
    for _ in range(200):
        st = ur5.step(np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0]), 0.02)
        if not st.ok:
            break
    assert not st.ok and st.reason.startswith("below table:"), st.reason
    assert ur5.w_T_c[2, 3] > 0.0


def test_ur5_damps_near_singularity(ur5):
    wrist_singular = ur5.nominal_q()
    wrist_singular[4] = 0.0  # wrist 1 and wrist 3 axes aligned
    st = ur5.set_joints(wrist_singular)
    assert st.ok and st.sigma_min < 1e-6
    q0 = ur5.q.copy()
    st = ur5.step(np.array([0.0, 0.0, 0.0, 0.5, 0.5, 0.0]), 0.01)
    assert st.ok and "near singularity" in st.reason
    assert (
        np.all(np.isfinite(ur5.q)) and np.max(np.abs(ur5.q - q0)) <= ur5.v_max.max() * 0.01 + 1e-12
    )


def test_ur5_camera_offset(ur5):
    cfg = RobotConfig(camera_offset_xyz=(0.0, 0.03, 0.05), camera_offset_rpy_deg=(0.0, 0.0, 90.0))
    robot = UR5Robot(cfg)
    try:
        q = ur5.nominal_q(0.3)
        assert robot.set_joints(q).ok and ur5.set_joints(q).ok
        tool = ur5.w_T_c  # default: camera frame = tool0
        expect = tool.copy()
        expect[:3, 3] = tool[:3, 3] + tool[:3, :3] @ [0.0, 0.03, 0.05]
        expect[:3, :3] = tool[:3, :3] @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
        assert np.abs(robot.w_T_c - expect).max() < 1e-12
        # the offset camera still realises its own twist
        assert robot.reset(look_down_pose((0.0, 0.05, 0.3), yaw_deg=40)).ok
        T0 = robot.w_T_c.copy()
        v = np.array([0.02, -0.01, 0.01, 0.1, -0.05, 0.2])
        assert robot.step(v, 0.01).ok
        moved = _log6(pose_inv(T0) @ robot.w_T_c)
        assert np.linalg.norm(moved - 0.01 * v) <= 0.01 * np.linalg.norm(0.01 * v)
    finally:
        robot.close()
