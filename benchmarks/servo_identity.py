"""Do the servo trajectories of the working tree equal those of a git revision, bit for bit?

Run: ``.venv/bin/python benchmarks/servo_identity.py --base REV [--workspace workspaces/paper]
[--seeds 0,1,2]`` (about 30 s on a quiet machine; minutes under load). For a speed change
that must not change any trajectory (issue 13): the same runs are made by the revision's
code (``git archive`` of vismem, tests and benchmarks into a temporary folder) and by the
working tree, each in its own process, and every per-step array of every run is compared
exactly (NaN equal to NaN); only the step times are left out.

The runs: servo-sim on the paper task with every method and on paper-rotated (potential),
on a copy of ``--workspace`` (a workspace where ``make demo`` has run: base, graph, index and
the two paths); batch_servo's tasks of ``--seeds`` (planned once, in that copy, by the
working tree) as ``base`` on the UR5 and ``noise`` and ``occluder`` on the free camera; and
bench_servo's U path on the UR5 (default and fast tracking) and on the free camera, whose
tracked points, twist and homography sources are hashed at every step.

Prints one line per run, identical or the arrays that differ; exits 1 if any differs.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: step arrays left out of the comparison: they are clocks
CLOCKS = {"timing_ms"}


def _stage_run(path: Path) -> dict:
    from vismem.run_io import read_run

    rec = read_run(path)
    d = {k: np.asarray(v) for k, v in rec.steps.items() if k not in CLOCKS}
    d["summary"] = {k: v for k, v in rec.summary.items() if "_ms" not in k}
    d["anim_tracked_uv"] = [np.asarray(a) for a in rec.anim_tracked_uv]
    d["w_T_c"] = rec.w_T_c
    return d


def _u_path_runs(out: dict) -> None:
    import dataclasses

    from servo_fixtures import U_TASK, make_path, pose

    from vismem.servo.config import ServoConfig
    from vismem.servo.loop import LoopConfig, run_closed_loop
    from vismem.sim.robot import FreeCamera, RobotConfig, UR5Robot

    cfg = ServoConfig()
    trk = dataclasses.replace(cfg.perception.tracker, predict_motion=True, adaptive_levels=True)
    fast = dataclasses.replace(cfg, perception=dataclasses.replace(cfg.perception, tracker=trk))
    sp = make_path([pose(x, y) for x, y in U_TASK])
    for name, kind, scfg in (
        ("U/ur5", "ur5", cfg),
        ("U/ur5-fast", "ur5", fast),
        ("U/free", "free", cfg),
    ):
        if kind == "ur5":
            robot = UR5Robot(RobotConfig())
            assert robot.reset(sp.poses[0]).ok
        else:
            robot = FreeCamera(sp.poses[0])
        h = hashlib.sha256()

        def tick(k, o, h=h):
            for a in (o.tracked_uv, o.twist):
                h.update(np.ascontiguousarray(a, float).tobytes())
            h.update(np.asarray(o.H_source, np.int8).tobytes())

        res = run_closed_loop(
            sp.path, scfg, robot, sp.renderer, LoopConfig(max_steps=3000), sp.poses[-1],
            np.random.default_rng(0), progress=tick,
        )  # fmt: skip
        d = {k: [np.asarray(x) for x in v] for k, v in res.rows.items() if k not in CLOCKS}
        d["summary"] = {k: v for k, v in res.summary.items() if "_ms" not in k}
        d["per_step_hash"] = h.hexdigest()
        out[name] = d


def worker(tree: str, ws: Path, seeds: list[int], dump: Path) -> None:
    sys.path[:0] = [tree, str(Path(tree) / "tests"), str(Path(tree) / "benchmarks")]
    import cv2

    import vismem

    assert Path(vismem.__file__).resolve().is_relative_to(Path(tree).resolve()), vismem.__file__
    import batch_servo as bs

    from vismem.config import load_config
    from vismem.stages import servo_sim

    cv2.setNumThreads(1)
    out: dict = {}
    cfg = load_config(ROOT / "configs" / "paper.yaml")
    for p in servo_sim.run(cfg, ws, task="paper", method="all", overwrite=True):
        out[f"paper/{p.stem}"] = _stage_run(p)
    rcfg = load_config(ROOT / "configs" / "paper-rotated.yaml")
    for p in servo_sim.run(rcfg, ws, task=rcfg.task.name, method="potential", overwrite=True):
        out[f"paper-rotated/{p.stem}"] = _stage_run(p)
    photos, reachable = bs.task_world(cfg)
    for seed in seeds:
        _, tcfg = bs.plan_task(cfg, ws, seed, bs.DrawRules(), photos, reachable, replan=False)
        if tcfg is None:
            continue  # redrawn: no path, the same for both trees
        for variant in ("base", "noise", "occluder"):
            vcfg = bs._variant_config(tcfg, variant, "ur5" if variant == "base" else "free", seed)
            p = servo_sim.run(vcfg, ws, task=tcfg.task.name, method="potential", overwrite=True)
            out[f"batch{seed}/{variant}"] = _stage_run(p[0])
    _u_path_runs(out)
    dump.write_bytes(pickle.dumps(out))


def same(a, b) -> bool:
    """Exact equality of nested dicts / lists / arrays / scalars (NaN equal to NaN)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return a == b


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--base", help="git revision to compare against")
    ap.add_argument("--workspace", type=Path, default=ROOT / "workspaces" / "paper")
    ap.add_argument("--seeds", default="0,1,2", help="batch_servo task seeds")
    ap.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",") if s]
    if args.worker:
        tree, ws, dump = args.worker
        worker(tree, Path(ws), seeds, Path(dump))
        return 0
    if not args.base:
        ap.error("--base REV is required")
    need = ["base.h5", "graph.h5", "index.h5", "paths/paper.h5", "paths/paper-rotated.h5"]
    missing = [n for n in need if not (args.workspace / n).exists()]
    if missing:
        print(
            f"servo_identity.py: --workspace {args.workspace} lacks {', '.join(missing)}; "
            "expected a workspace where `make demo` has run.",
            file=sys.stderr,
        )
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        arch = subprocess.run(
            ["git", "-C", str(ROOT), "archive", args.base, "vismem", "tests", "benchmarks"],
            check=True, capture_output=True,
        ).stdout  # fmt: skip
        base_tree = Path(tmp) / "base"
        base_tree.mkdir()
        subprocess.run(["tar", "-x", "-C", str(base_tree)], input=arch, check=True)
        ws = Path(tmp) / "ws"
        shutil.copytree(args.workspace, ws, ignore=shutil.ignore_patterns("runs", "report"))
        got = {}
        # the working tree first: it plans the batch tasks, which the revision then reuses
        for name, tree in (("new", str(ROOT)), ("base", str(base_tree))):
            dump = Path(tmp) / f"{name}.pkl"
            subprocess.run(
                [sys.executable, __file__, "--seeds", args.seeds, "--worker", tree, str(ws),
                 str(dump)],
                check=True,
            )  # fmt: skip
            got[name] = pickle.loads(dump.read_bytes())
    B, N = got["base"], got["new"]
    bad = 0
    for k in sorted(set(B) | set(N)):
        if k not in B or k not in N:
            print(f"{k:<26} only in {'the working tree' if k in N else args.base}")
            bad += 1
            continue
        diff = [f for f in sorted(set(B[k]) | set(N[k])) if not same(B[k].get(f), N[k].get(f))]
        print(f"{k:<26} {'identical' if not diff else 'DIFFERS: ' + ', '.join(diff)}")
        bad += bool(diff)
    print(f"\n{len(N)} runs: " + ("all identical" if not bad else f"{bad} differ"))
    return int(bad > 0)


if __name__ == "__main__":
    raise SystemExit(main())
