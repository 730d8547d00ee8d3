"""Timings of the servo loop, and a seeded batch of random tasks for the robustness study.

Run: ``.venv/bin/python benchmarks/bench_servo.py [--robot free|ur5|both] [--task u|small]``.
Prints min / median / max milliseconds of the closed-loop step on a synthetic path over the
default scene (built as the tests build theirs, ``tests/servo_fixtures.py``), the median of
each part, the controller alone (image in -> twist out, without the simulated camera's
render and the robot), and micro-benchmarks of the pieces (KLT with the forward-backward
check for 100-300 points, one homography fit, the velocity solve). Single-threaded OpenCV,
as in the tests. The target (issue 13) is a median loop step ≤ 3 ms at 640×480 on the UR5 and
the U path; with ``--robot ur5 --task u`` the default and the fast tracking run in
alternating pairs and are recorded in benchmarks/results.json (``servo_loop``), the
controller alone beside them for reference.

``--batch N [--seed S] [--case base|noise2|K+10|K-10|d*2|d/2|occluder|all]`` instead runs N
random tasks along the U of the default scene (initial and desired views at opposite
ends with random yaws, intermediate views every ~0.11 m, paths built from ground-truth
matches as in the tests) on the free camera, and prints the success rate (converged with
≤ 1 mm and ≤ 0.1°) and the failures with their reasons, for: no perturbation; image noise
σ = 2 grey levels; intrinsics wrong by ±10 %; plane distance estimate d̂ wrong by ×2 or
×½; an occluder crossing the image for a second at a random time.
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
from vismem.servo.config import ServoConfig  # noqa: E402
from vismem.servo.controller import PotentialController  # noqa: E402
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


def fast_tracking() -> ServoConfig:
    """The servo config with the KLT of issue 13: predicted starts, adaptive pyramid depth."""
    import dataclasses

    cfg = ServoConfig()
    trk = dataclasses.replace(cfg.perception.tracker, predict_motion=True, adaptive_levels=True)
    return dataclasses.replace(cfg, perception=dataclasses.replace(cfg.perception, tracker=trk))


def closed_loop(sp, robot_kind: str, cfg: ServoConfig | None = None, label: str = ""):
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

    cfg = cfg or ServoConfig()
    controller = PotentialController(sp.path, sp.renderer.K, cfg)
    ctrl_ms = []
    step = controller.step

    def timed_step(image):
        # the controller alone, image in -> twist out (its history record included): the
        # loop's step adds the simulated camera's render and the robot
        t = time.perf_counter()
        out = step(image)
        ctrl_ms.append((time.perf_counter() - t) * 1e3)
        return out

    controller.step = timed_step
    res = run_closed_loop(
        sp.path, cfg, robot, sp.renderer, LoopConfig(max_steps=3000), sp.poses[-1],
        np.random.default_rng(0), controller=controller, progress=tick,
    )  # fmt: skip
    T = np.asarray(res.rows["timing_ms"])
    total = T.sum(axis=1)
    s = res.summary
    print(
        f"\nclosed loop, {robot_kind}{label}: {s['reason']} after {s['steps']} steps, final error "
        f"{s['final_error_mm']:.3f} mm / {s['final_error_deg']:.4f} deg, "
        f"median {np.median(np.asarray(res.rows['n_tracked'])):.0f} tracked points"
    )
    print(f"  {'part':<14} {'min':>7} {'median':>7} {'max':>7}  (ms)")
    print(f"  {'step total':<14} {_stats(total)}")
    print(f"  {'controller':<14} {_stats(ctrl_ms)}  (image in -> twist out)")
    # process CPU time of whole steps (incl. recording), insensitive to other processes;
    # its resolution is coarse on some systems, so only the mean is shown
    print(f"  {'step CPU time':<14} mean {np.mean(cpu[1:]):.3f}")
    for i, name in enumerate(TIMING_PARTS):
        print(f"  {name:<14} {_stats(T[:, i])}")
    return total, T, np.asarray(ctrl_ms)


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


CASES = ("base", "noise2", "K+10", "K-10", "d*2", "d/2", "occluder")


def _u_centreline(s: float) -> np.ndarray:
    C = np.array(
        [(-0.245, 0.08), (-0.245, -0.15), (-0.15, -0.16), (0.15, -0.16), (0.245, -0.15),
         (0.245, 0.08)]
    )  # fmt: skip
    seg = np.linalg.norm(np.diff(C, axis=0), axis=1)
    cum = np.r_[0, np.cumsum(seg)]
    i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
    return C[i] + (s - cum[i]) / seg[i] * (C[i + 1] - C[i]), float(cum[-1])


def batch(n: int, seed: int, cases: tuple[str, ...]) -> None:
    import dataclasses

    from vismem.path import ImagePath

    length = _u_centreline(0.0)[1]
    for case in cases:
        rng = np.random.default_rng(seed)
        ok, fails, t0 = 0, [], time.perf_counter()
        for trial in range(n):
            s0, s1 = rng.uniform(0, 0.25 * length), rng.uniform(0.75 * length, length)
            if rng.random() < 0.5:
                s0, s1 = length - s0, length - s1
            k = max(2, int(np.ceil(abs(s1 - s0) / 0.11)))
            poses = []
            for j, s in enumerate(np.linspace(s0, s1, k + 1)):
                p = _u_centreline(s)[0] + rng.normal(0, 0.01, 2)
                yaw = rng.uniform(-180, 180) if j in (0, k) else rng.uniform(-30, 30)
                poses.append(pose(p[0], p[1], rng.uniform(0.28, 0.32), yaw_deg=yaw))
            occluder_at = float(rng.uniform(1, 8))
            sp = make_path(poses)
            cfg, loop = ServoConfig(), LoopConfig(max_steps=3000)
            K, path = sp.renderer.K.copy(), sp.path
            if case == "noise2":
                loop = LoopConfig(max_steps=3000, image_noise_sigma_grey=2.0)
            elif case in ("K+10", "K-10"):
                K[:2, :2] *= 1.1 if case == "K+10" else 0.9
                images = [dataclasses.replace(im, K=K.copy()) for im in path.images]
                path = ImagePath(images, path.pairs, path.meta)
            elif case in ("d*2", "d/2"):
                cfg = ServoConfig(plane_distance_m=0.6 if case == "d*2" else 0.15)
            elif case == "occluder":
                loop = LoopConfig(max_steps=3000, occluder_start_s=occluder_at)
            ctrl = PotentialController(path, K, cfg)
            res = run_closed_loop(
                path, cfg, FreeCamera(sp.poses[0]), sp.renderer, loop, sp.poses[-1],
                np.random.default_rng(trial), controller=ctrl,
            )  # fmt: skip
            s = res.summary
            good = s["converged"] and s["final_error_mm"] <= 1.0 and s["final_error_deg"] <= 0.1
            ok += good
            if not good:
                fails.append(
                    f"    task {trial}: {s['reason']} ({s['final_error_mm']:.3f} mm, "
                    f"{s['final_error_deg']:.4f} deg)"
                )
        dt = time.perf_counter() - t0
        print(f"{case:<9} {ok}/{n} converged within 1 mm and 0.1 deg ({dt:.0f} s)")
        for f in fails:
            print(f)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robot", choices=["free", "ur5", "both"], default="both")
    ap.add_argument("--task", choices=["u", "small"], default="u")
    ap.add_argument("--batch", type=int, default=0, help="run N random tasks instead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--case", choices=[*CASES, "all"], default="base")
    ap.add_argument(
        "--pairs",
        type=int,
        default=3,
        help="UR5 on the U: alternating runs of the default and the fast tracking",
    )
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if args.batch:
        batch(args.batch, args.seed, CASES if args.case == "all" else (args.case,))
        return
    task = U_TASK if args.task == "u" else SMALL_TASK
    sp = make_path([pose(x, y) for x, y in task])
    print(f"path: {sp.path.N + 1} images, {sum(len(p.idx_i) for p in sp.path.pairs)} matches")
    micro(sp)
    for kind in ("free", "ur5") if args.robot == "both" else (args.robot,):
        if kind != "ur5" or args.task != "u":
            closed_loop(sp, kind)
            continue
        # alternating pairs, so that the load's drift falls on both tracking configs alike
        runs = {"default": [], "fast": []}
        for _ in range(args.pairs):
            for name, cfg in (("default", ServoConfig()), ("fast", fast_tracking())):
                runs[name].append(closed_loop(sp, kind, cfg, f", {name} tracking"))
        _record_step(runs)


def _record_step(runs: dict) -> None:
    """The servo-loop target of issue 13 in benchmarks/results.json: the median step of each
    tracking config (the median over its runs of each run's median), and their ratio."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import results

    out, med, ctrl = {}, {}, {}
    for name, rs in runs.items():
        meds = [float(np.median(total)) for total, _, _ in rs]
        med[name] = float(np.median(meds))
        ctrl_meds = [float(np.median(c)) for _, _, c in rs]
        ctrl[name] = float(np.median(ctrl_meds))
        parts = {
            n: float(np.median([np.median(T[:, i]) for _, T, _ in rs]))
            for i, n in enumerate(TIMING_PARTS)
        }
        out[name] = {
            "step_ms_per_run": results.stats(meds),
            "controller_step_ms_per_run": results.stats(ctrl_meds),
            "parts_median_ms": parts,
        }
    ratios = [
        float(np.median(f[0])) / float(np.median(d[0]))
        for d, f in zip(runs["default"], runs["fast"], strict=True)
    ]
    out["fast_over_default"] = results.stats(ratios)
    load = results.load()
    out["load"] = load
    print(
        f"\nmedian step: default {med['default']:.2f} ms, fast tracking {med['fast']:.2f} ms; "
        f"fast/default per pair {', '.join(f'{r:.2f}' for r in ratios)}; the controller "
        f"alone: default {ctrl['default']:.2f} ms, fast {ctrl['fast']:.2f} ms"
    )
    parts = out["default"]["parts_median_ms"]
    results.record(
        "servo_loop",
        out,
        [results.target(
            "servo loop step, UR5, 640×480, U path (median), default tracking", "≤ 3 ms",
            f"{med['default']:.2f} ms (track {parts['track']:.2f} ms; load {load[0]:.1f})",
            med["default"] <= 3.0,
            "the default KLT starts every point where it was, over the full pyramid",
        ), results.target(
            "servo loop step, UR5, 640×480, U path (median), fast tracking "
            "(servo.perception.tracker.predict_motion, adaptive_levels)", "≤ 3 ms",
            f"{med['fast']:.2f} ms (track {out['fast']['parts_median_ms']['track']:.2f} ms; "
            f"{np.median(ratios):.2f}× the default's step in alternating pairs)",
            med["fast"] <= 3.0,
            "opt-in: the batches and the docs' figures run the default tracking",
        ), results.target(
            "the controller alone in that loop (image in → twist out, without the simulated "
            "camera's render and the robot), default tracking", "≤ 3 ms (the loop's target, "
            "for reference)",
            f"{ctrl['default']:.2f} ms (fast tracking {ctrl['fast']:.2f} ms)",
            ctrl["default"] <= 3.0,
            "the target above is the loop's step; this row does not replace it",
        )],
    )  # fmt: skip


if __name__ == "__main__":
    main()
