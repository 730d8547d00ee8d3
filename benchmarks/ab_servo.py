"""The servo loop step of the working tree against a git revision, as ratios within one run.

Run: ``.venv/bin/python benchmarks/ab_servo.py --base REV [--pairs 8] [--runs 2]``.
The revision's ``vismem`` and ``tests`` are extracted (``git archive``) to a temporary
folder; then, ``--pairs`` times, one process of each tree (in alternating order) runs
``--runs`` closed loops of the UR5 on bench_servo.py's U task (single-threaded OpenCV, as
the loop sets it) and reports the median of each part over its runs. Printed: each part's
min / median / max over the processes, per tree, and of the ratio new / base of the pairs,
which is what survives the noise of a shared machine. The two trees' run summaries (steps,
final error, path lengths) are compared too: a speed change must not change the results.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("step", "render", "track", "homographies", "control", "robot")


def worker(tree: str, runs: int) -> None:
    sys.path[:0] = [tree, str(Path(tree) / "tests")]
    import cv2

    import vismem

    assert Path(vismem.__file__).resolve().is_relative_to(Path(tree).resolve()), vismem.__file__
    from servo_fixtures import U_TASK, make_path, pose

    from vismem.servo.config import ServoConfig
    from vismem.servo.loop import LoopConfig, run_closed_loop
    from vismem.sim.robot import RobotConfig, UR5Robot

    cv2.setNumThreads(1)
    sp = make_path([pose(x, y) for x, y in U_TASK])
    robot = UR5Robot(RobotConfig())
    medians, summary = [], None
    for _ in range(runs):
        assert robot.reset(sp.poses[0]).ok
        res = run_closed_loop(
            sp.path, ServoConfig(), robot, sp.renderer, LoopConfig(max_steps=3000),
            sp.poses[-1], np.random.default_rng(0),
        )  # fmt: skip
        T = np.asarray(res.rows["timing_ms"])
        medians.append([float(np.median(T.sum(axis=1))), *map(float, np.median(T, axis=0))])
        s = res.summary
        summary = {
            k: float(s[k]).hex() if isinstance(s[k], float) else s[k]
            for k in ("steps", "final_error_mm", "final_error_deg", "pp_path_length_px",
                      "path_length_m", "reason")
        }  # fmt: skip
    print(json.dumps({"medians": np.median(medians, axis=0).tolist(), "summary": summary}))


def _stats(a: np.ndarray) -> str:
    return f"{a.min():6.3f} {np.median(a):6.3f} {a.max():6.3f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--base", help="git revision to compare against")
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--runs", type=int, default=2, help="closed loops per process")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.worker, args.runs)
        return 0
    if not args.base:
        ap.error("--base REV is required")
    with tempfile.TemporaryDirectory() as tmp:
        arch = subprocess.run(
            ["git", "-C", str(ROOT), "archive", args.base, "vismem", "tests"],
            check=True, capture_output=True,
        ).stdout  # fmt: skip
        subprocess.run(["tar", "-x", "-C", tmp], input=arch, check=True)
        trees = {"base": tmp, "new": str(ROOT)}
        got: dict[str, list] = {"base": [], "new": []}
        summaries = {}
        for i in range(args.pairs):
            for name in ("base", "new") if i % 2 == 0 else ("new", "base"):
                out = subprocess.run(
                    [sys.executable, __file__, "--worker", trees[name], "--runs", str(args.runs)],
                    check=True, capture_output=True, text=True, env={**os.environ},
                ).stdout  # fmt: skip
                rec = json.loads(out.strip().splitlines()[-1])
                got[name].append(rec["medians"])
                summaries[name] = rec["summary"]
                print(f"pair {i} {name:<4} " + " ".join(f"{x:6.3f}" for x in rec["medians"]))
    B, N = np.array(got["base"]), np.array(got["new"])
    print(f"\n{'part (ms)':<13} {'base min/med/max':>20} {'new min/med/max':>20} "
          f"{'new/base min/med/max':>21}")  # fmt: skip
    for j, name in enumerate(PARTS):
        print(f"{name:<13} {_stats(B[:, j]):>20} {_stats(N[:, j]):>20} "
              f"{_stats(N[:, j] / B[:, j]):>21}")  # fmt: skip
    same = summaries["base"] == summaries["new"]
    print(f"\nsummaries {'identical' if same else 'DIFFER'}: {summaries['new']}")
    if not same:
        print(f"base: {summaries['base']}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
