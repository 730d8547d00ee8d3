"""Timings of the simulator's per-step work: rendering, free-camera and UR5 steps.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--repeats N]``. Prints min / median /
max milliseconds per call over N repeats (default 300) on the default scene.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vismem.sim.camera import CameraConfig, look_down_pose
from vismem.sim.render import Renderer
from vismem.sim.robot import FreeCamera, RobotConfig, UR5Robot
from vismem.sim.scene import Scene, default_scene_config


def _time(fn, repeats: int) -> tuple[float, float, float]:
    for _ in range(5):
        fn()
    ts = np.empty(repeats)
    for i in range(repeats):
        t = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t
    return float(ts.min() * 1e3), float(np.median(ts) * 1e3), float(ts.max() * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=300)
    n = ap.parse_args().repeats

    t = time.perf_counter()
    scene = Scene.from_config(default_scene_config())
    print(
        f"scene composition: {(time.perf_counter() - t) * 1e3:.1f} ms, "
        f"texture {scene.texture.shape}"
    )

    rng = np.random.default_rng(0)
    poses = [
        look_down_pose(
            (rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.25, 0.35)),
            yaw_deg=rng.uniform(-180, 180),
            tilt_deg=rng.uniform(0, 30),
            tilt_azimuth_deg=rng.uniform(-180, 180),
        )
        for _ in range(n)
    ]
    rows = []
    for label, cam in (
        ("render pyramid", CameraConfig()),
        ("render pyramid + noise 1.0", CameraConfig(noise_sigma_grey=1.0)),
        ("render none", CameraConfig(antialias="none")),
        ("render supersample x3", CameraConfig(antialias="supersample")),
    ):
        r = Renderer(scene, cam)
        it = iter(poses * 2)
        rows.append((label, _time(lambda r=r, it=it: r.render(next(it)), n)))

    free = FreeCamera(look_down_pose((0.0, 0.0, 0.3)))
    v = np.array([0.01, -0.005, 0.002, 0.01, 0.02, 0.05])
    rows.append(("FreeCamera.step", _time(lambda: free.step(v, 0.01), n)))

    for label, cfg in (
        ("UR5Robot.step", RobotConfig()),
        ("UR5Robot.step (no collision check)", RobotConfig(check_collisions=False)),
    ):
        ur5 = UR5Robot(cfg)
        ur5.reset(look_down_pose((0.0, 0.0, 0.3)))
        rows.append((label, _time(lambda ur5=ur5: ur5.step(v, 0.01), n)))
        it = iter(poses * 2)
        if cfg.check_collisions:
            rows.append(
                ("UR5Robot.reset (IK)", _time(lambda ur5=ur5, it=it: ur5.reset(next(it)), n))
            )
        ur5.close()

    print(f"{'operation':38s} {'min':>8s} {'median':>8s} {'max':>8s}   (ms, {n} repeats)")
    for label, (lo, med, hi) in rows:
        print(f"{label:38s} {lo:8.3f} {med:8.3f} {hi:8.3f}")


if __name__ == "__main__":
    main()
