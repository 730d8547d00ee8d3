"""The differential-drive robot driven by the visual memory: the potential through the robot
Jacobian, the posture law at the end, in the closed loop on rendered images."""

from __future__ import annotations

import math

import numpy as np
import pytest
from servo_fixtures import make_path

from vismem.config import Config
from vismem.geometry import pose_inv
from vismem.servo.loop import run_closed_loop
from vismem.sim.robot import make_robot
from vismem.stages.servo_sim import make_controller

MOBILE = {
    "robot": {
        "kind": "unicycle",
        "unicycle": {
            "camera_forward_m": 0.08,
            "track_width_m": 0.16,
            "max_speed_mps": 0.05,
            "max_turn_rate_deg_s": 30.0,
            "max_wheel_speed_mps": 0.07,
            "max_accel_mps2": 0.25,
            "max_turn_accel_deg_s2": 180.0,
        },
    },
    "servo": {"potential": {"damped": False}},
    "loop": {"max_steps": 1500},
}

#: axle poses (x, y, heading) of the robot's views: down the left column of the U, turning
#: left along the bottom row
L_ROUTE = [(-0.24, 0.10, -90.0), (-0.24, -0.02, -90.0), (-0.20, -0.12, -40.0), (-0.08, -0.16, 0.0)]


@pytest.fixture(scope="module")
def mobile_run():
    cfg = Config(MOBILE)
    robot = make_robot(cfg.robot)
    poses = [robot.camera_pose(np.array([x, y, math.radians(h)])) for x, y, h in L_ROUTE]
    sp = make_path(poses)
    assert robot.reset(poses[0]).ok
    ctrl = make_controller("potential", cfg, sp.path, sp.renderer.K, robot)
    res = run_closed_loop(
        sp.path, cfg.servo, robot, sp.renderer, cfg.loop, w_T_c_desired=poses[-1],
        controller=ctrl, rng=np.random.default_rng(0),
    )  # fmt: skip
    return cfg, robot, res, poses


@pytest.mark.slow
def test_the_unicycle_reaches_the_desired_view(mobile_run):
    _, _, res, _ = mobile_run
    s = res.summary
    assert res.converged, res.reason
    assert s["final_error_mm"] <= 10.0 and s["final_error_deg"] <= 1.0
    assert np.any(np.asarray(res.rows["phase"]) == 1)  # the posture law finished it


@pytest.mark.slow
def test_the_servoed_unicycle_never_slips_nor_exceeds_a_limit(mobile_run):
    """From the ground-truth camera poses of the run: the base stays on the floor, moves
    without lateral slip, and its realised (v, ω) respects every limit."""
    cfg, robot, res, _ = mobile_run
    c = cfg.robot.unicycle
    dt = cfg.loop.dt_s
    W = np.asarray(res.rows["w_T_c"])
    U = np.asarray(res.rows["command"])
    assert len(U) == len(W)
    bases = [T @ robot.c_T_b for T in W]
    for a, b in zip(bases[:-1], bases[1:], strict=True):
        d = pose_inv(a) @ b
        assert abs(b[2, 3]) < 1e-9 and abs(b[2, 2] - 1) < 1e-9
        dth = math.atan2(d[1, 0], d[0, 0])
        # the chord of a no-slip arc lies along the mean heading: no lateral component
        half = dth / 2
        lateral = -math.sin(half) * d[0, 3] + math.cos(half) * d[1, 3]
        assert abs(lateral) < 1e-9
    w_max = math.radians(c.max_turn_rate_deg_s)
    tol = 1e-9
    assert np.all(np.abs(U[:, 0]) <= c.max_speed_mps + tol)
    assert np.all(np.abs(U[:, 1]) <= w_max + tol)
    wheels = np.abs(U[:, :1] + np.outer(U[:, 1], [1, -1]) * c.track_width_m / 2)
    assert np.all(wheels <= c.max_wheel_speed_mps + tol)
    dU = np.abs(np.diff(np.vstack([np.zeros(2), U]), axis=0))
    assert np.all(dU[:, 0] <= c.max_accel_mps2 * dt + tol)
    assert np.all(dU[:, 1] <= math.radians(c.max_turn_accel_deg_s2) * dt + tol)


@pytest.mark.slow
def test_the_floor_figures_of_the_run(mobile_run, tmp_path):
    """The report's floor-robot figures drawn from the run: the axle track (camera pose
    times the mount's inverse) stays on the floor, and both figures are written."""
    from vismem.report.figures.mobile import floor_trajectories, wheel_commands
    from vismem.sim.scene import Scene, default_scene_config

    cfg, robot, res, poses = mobile_run
    W = np.asarray(res.rows["w_T_c"])
    bases = W @ robot.c_T_b
    assert np.allclose(bases[:, 2, 3], 0.0, atol=1e-9)
    runs = {"potential": {"camera_xy": W[:, :2, 3], "axle_xy": bases[:, :2, 3],
                          "heading": np.arctan2(bases[:, 1, 0], bases[:, 0, 0])}}  # fmt: skip
    photos = Scene.from_config(default_scene_config()).photo_polygons()
    files = floor_trajectories(
        tmp_path / "floor.png", photos=photos, runs=runs,
        path_centres=np.array([p[:2, 3] for p in poses]),
    )  # fmt: skip
    series = {"potential": {k: np.asarray(res.rows[k]) for k in ("t_s", "command", "phase")}}
    files += wheel_commands(tmp_path / "wheels.png", series, limits=(0.05, math.radians(30)))
    for f in files:
        assert f.stat().st_size > 5000, f
