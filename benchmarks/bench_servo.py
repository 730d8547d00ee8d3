"""Timings of the servo loop: the whole step (render + controller + robot) and its parts.

Run: ``.venv/bin/python benchmarks/bench_servo.py [--robot free|ur5|both] [--task u|small]``.
Prints min / median / max milliseconds of the closed-loop step on a synthetic path over the
default scene (built as the tests build theirs, ``tests/servo_fixtures.py``), the median of
each part, and micro-benchmarks of the pieces (KLT with the forward-backward check for
100-300 points, one homography fit, the velocity solve). Single-threaded OpenCV, as in the
tests. The target is a median step ≤ 5 ms at 640×480.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from servo_fixtures import SMALL_TASK, U_TASK, detect_corners, make_path, pose  # noqa: E402

from vismem.control import grad_uv_to_xy, potential_force, visibility_potential  # noqa: E402
from vismem.geometry import apply_homography, estimate_homography  # noqa: E402
from vismem.servo.controller import PotentialConfig  # noqa: E402
from vismem.servo.loop import TIMING_PARTS, LoopConfig, run_closed_loop  # noqa: E402
from vismem.sim.camera import plane_homography  # noqa: E402
from vismem.sim.robot import FreeCamera, RobotConfig, UR5Robot  # noqa: E402
from vismem.tracking import KLTTracker, TrackerConfig  # noqa: E402


def _stats(ts) -> str:
    ts = np.asarray(ts, float)
    return f"{ts.min():7.3f} {np.median(ts):7.3f} {ts.max():7.3f}"


def _time(fn, repeats: int = 200) -> np.ndarray:
    for _ in range(5):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t) * 1e3
    return out


def closed_loop(sp, robot_kind: str) -> None:
    if robot_kind == "ur5":
        robot = UR5Robot(RobotConfig())
        assert robot.reset(sp.poses[0]).ok
    else:
        robot = FreeCamera(sp.poses[0])
    cpu = []

    def tick(k, out, last=[time.process_time()]):  # noqa: B006 - a per-call clock
        now = time.process_time()
        cpu.append((now - last[0]) * 1e3)
        last[0] = now

    res = run_closed_loop(
        sp.path, PotentialConfig(), robot, sp.renderer, LoopConfig(max_steps=3000),
        sp.poses[-1], np.random.default_rng(0), progress=tick,
    )  # fmt: skip
    T = np.asarray(res.rows["timing_ms"])
    total = T.sum(axis=1)
    s = res.summary
    print(
        f"\nclosed loop, {robot_kind}: {s['reason']} after {s['steps']} steps, final error "
        f"{s['final_error_mm']:.3f} mm / {s['final_error_deg']:.4f} deg, "
        f"median {np.median(np.asarray(res.rows['n_tracked'])):.0f} tracked points"
    )
    print(f"  {'part':<14} {'min':>7} {'median':>7} {'max':>7}  (ms)")
    print(f"  {'step total':<14} {_stats(total)}")
    # process CPU time of whole steps (incl. recording), insensitive to other processes;
    # its resolution is coarse on some systems, so only the mean is shown
    print(f"  {'step CPU time':<14} mean {np.mean(cpu[1:]):.3f}")
    for i, name in enumerate(TIMING_PARTS):
        print(f"  {name:<14} {_stats(T[:, i])}")


def micro(sp) -> None:
    R = sp.renderer
    K = R.K
    a_pose, b_pose = pose(-0.2, -0.1), pose(-0.197, -0.1015, 0.301)
    a, b = R.render(a_pose), R.render(b_pose)
    corners = detect_corners(a, 400)
    print(f"\n  {'piece':<34} {'min':>7} {'median':>7} {'max':>7}  (ms)")
    print(f"  {'render 640x480':<34} {_stats(_time(lambda: R.render(b_pose)))}")
    for n in (100, 200, 300):
        tr = KLTTracker(TrackerConfig())
        pts = corners[:n]

        def klt(tr=tr, pts=pts):
            tr.set_reference(a)
            tr.track(b, pts)

        print(f"  {f'KLT + FB check, {len(pts)} points':<34} {_stats(_time(klt))}")
    G = plane_homography(K, b_pose, K, a_pose)
    src = corners[:80]
    dst = apply_homography(G, src) + np.random.default_rng(0).normal(0, 0.05, src.shape)
    print(
        f"  {'LS homography, 80 points':<34} "
        f"{_stats(_time(lambda: cv2.findHomography(src, dst, 0)))}"
    )
    print(
        f"  {'RANSAC homography, 80 points':<34} "
        f"{_stats(_time(lambda: estimate_homography(dst, src, 'ransac', 2.0, 0.995, 200)))}"
    )
    uv = np.column_stack([np.linspace(610, 700, 40), np.linspace(100, 380, 40)])
    xy = (uv - K[:2, 2]) / K[0, 0]

    def solve():
        _, g = visibility_potential(uv, (40, 599, 40, 439), 0.05, 0.5)
        potential_force(xy, np.ones(len(xy)), grad_uv_to_xy(g, K), 3e-4, 0.05)

    print(f"  {'potential + force, 40 points':<34} {_stats(_time(solve))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robot", choices=["free", "ur5", "both"], default="both")
    ap.add_argument("--task", choices=["u", "small"], default="u")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    task = U_TASK if args.task == "u" else SMALL_TASK
    sp = make_path([pose(x, y) for x, y in task])
    print(f"path: {sp.path.N + 1} images, {sum(len(p.idx_i) for p in sp.path.pairs)} matches")
    micro(sp)
    for kind in ("free", "ur5") if args.robot == "both" else (args.robot,):
        closed_loop(sp, kind)


if __name__ == "__main__":
    main()
