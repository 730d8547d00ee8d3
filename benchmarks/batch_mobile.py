"""The mobile robot's batch (issue 15): seeded random tasks for the differential-drive robot
of ``configs/mobile.yaml`` over the U of photos on the floor, through the whole pipeline,
with the three methods.

Run: ``.venv/bin/python benchmarks/batch_mobile.py [--n 20] [--seed 0]
[--methods potential,ibvs-sequential,ibvs-switching] [--jobs 1|2]
[--out docs/BENCHMARKS-mobile-batch.md] [--raw runs.pkl]``.

The image base of ``configs/mobile.yaml`` is built once (capture-base, build-graph, index) in
a temporary workspace. Each task is drawn from its own seed with the task generator of
``benchmarks/batch_servo.py`` (its ``DrawRules`` and ``draw_task``), the views being ones the
robot's camera can take: at the camera height, the tilt of the mount towards a random
heading; each footprint sees enough photo area, the two are far apart and share (almost) no
photo area, and the robot can be placed at both. plan-path links them to the graph; a task
without a path, or with a path of fewer than 3 images, is redrawn from the next seed. Every
method then runs on every accepted task with ``--robot unicycle``.

*Success* (issue 15): the run converged and the ground-truth final error is ≤ 1 cm and ≤ 1°.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib.util
import math
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "mobile.yaml"
METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
TARGET_RATE = 0.9
TOL_MM, TOL_DEG = 10.0, 1.0


def _batch_servo():
    """benchmarks/batch_servo.py as a module: its task generator and run description."""
    name = "batch_servo"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / "batch_servo.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


bs = _batch_servo()


def rules_for(mount) -> bs.DrawRules:
    """The batch's rules with the robot's camera height (the yaw and tilt are the robot's)."""
    h = mount.camera_height_m
    return bs.DrawRules(z_range_m=(h, h), yaw_max_deg=180.0, tilt_max_deg=mount.camera_tilt_deg)


def robot_view_drawer(mount):
    """``draw_view(rng, rules)`` of views the unicycle's camera can take: camera position
    uniform in the rules' ranges at the camera height, heading θ uniform; yaw θ − 90°, the
    mount's tilt towards θ (docs/mobile.md, geometry)."""
    from vismem.sim.views import ViewSpec

    def draw(rng: np.random.Generator, rules) -> ViewSpec:
        heading = float(rng.uniform(-180.0, 180.0))
        return ViewSpec(
            xyz=(
                float(rng.uniform(*rules.x_range_m)),
                float(rng.uniform(*rules.y_range_m)),
                mount.camera_height_m,
            ),
            yaw_deg=heading - 90.0,
            tilt_deg=mount.camera_tilt_deg,
            tilt_azimuth_deg=heading,
        )

    return draw


def success(row: dict) -> bool:
    return (
        bool(row["converged"])
        and row["final_error_mm"] <= TOL_MM
        and row["final_error_deg"] <= TOL_DEG
    )


_STATE: dict = {}


def _setup(ws: Path, methods: tuple[str, ...], config: Path = CONFIG) -> None:
    import cv2

    from vismem.config import load_config
    from vismem.sim.scene import Scene
    from vismem.sim.unicycle import UnicycleRobot

    cv2.setNumThreads(1)
    cfg = load_config(config)
    robot = UnicycleRobot(cfg.robot.unicycle)

    def reachable(w_T_c):
        st = robot.reset(w_T_c)
        return st.ok, st.reason

    _STATE.update(
        cfg=cfg,
        ws=ws,
        photos=Scene.from_config(cfg.scene).photo_polygons(),
        reachable=reachable,
        methods=methods,
        rules=rules_for(cfg.robot.unicycle),
        draw=robot_view_drawer(cfg.robot.unicycle),
    )


def _command_stats(rec) -> dict:
    """Peak |v|, |ω| and wheel speed the robot realised (from the run's recorded commands)."""
    U = np.asarray(rec.steps.get("command", np.zeros((0, 2))), float).reshape(-1, 2)
    if not len(U):
        return {"max_v": math.nan, "max_w_deg": math.nan}
    return {
        "max_v": float(np.max(np.abs(U[:, 0]))),
        "max_w_deg": float(np.degrees(np.max(np.abs(U[:, 1])))),
    }


def process_seed(seed: int) -> dict:
    """Draw, plan and servo one task with every method."""
    from vismem.errors import TaskFailed
    from vismem.path_io import read_path
    from vismem.run_io import read_run
    from vismem.stages import plan_path, servo_sim

    cfg, ws, rules = _STATE["cfg"], _STATE["ws"], _STATE["rules"]
    cam = cfg.camera
    t0 = time.perf_counter()
    task = bs.draw_task(
        seed, _STATE["photos"], cam.K, cam.size, rules, _STATE["reachable"], _STATE["draw"]
    )
    if task is None:
        return {"seed": seed, "status": "redrawn", "why": "no acceptable pair of views"}
    out = {"seed": seed, "task": task}
    name = f"mobile{seed}"
    tcfg = cfg.replace(
        "task", dataclasses.replace(cfg.task, name=name, initial=task.initial, desired=task.desired)
    )
    tcfg = tcfg.replace("loop", dataclasses.replace(tcfg.loop, seed=seed))
    try:
        plan_path.run(tcfg, ws, task=name, overwrite=True)
    except TaskFailed as e:
        return {**out, "status": "redrawn", "why": f"no path: {e}"}
    path, gt, _ = read_path(ws / "paths" / f"{name}.h5")
    out.update(n_images=path.N + 1, matches=[len(p.idx_i) for p in path.pairs])
    if rules.min_path_images > path.N + 1:
        return {**out, "status": "redrawn", "why": f"path of {path.N + 1} images (< 3)"}
    out["plan_s"] = time.perf_counter() - t0
    runs = {}
    for m in _STATE["methods"]:
        t = time.perf_counter()
        run_path = servo_sim.run(tcfg, ws, task=name, method=m, robot="unicycle", overwrite=True)[0]
        rec = read_run(run_path)
        row = bs._describe(rec.summary, rec.steps, rec.w_T_c, gt, path.N)
        row.update(_command_stats(rec), wall_s=time.perf_counter() - t)
        runs[m] = row
    out.update(status="accepted", runs=runs)
    return out


# --- report ----------------------------------------------------------------------------------


def _rates(accepted: list[dict], methods) -> list[str]:
    n = len(accepted)
    L = [
        "| method | converged | ≤ 1 cm & 1° | rate | target ≥ 90 % | median steps | "
        "median final error mm / ° | median path m | max |v| m/s | max |ω| °/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        rows = [a["runs"][m] for a in accepted]
        if not rows:
            continue
        conv = sum(bool(r["converged"]) for r in rows)
        ok = sum(map(success, rows))
        good = [r for r in rows if success(r)]
        L.append(
            f"| {m} | {conv}/{n} | {ok}/{n} | {ok / n:.0%} | "
            f"{'met' if ok / n >= TARGET_RATE else 'NOT met'} | "
            f"{np.median([r['steps'] for r in rows]):.0f} | "
            f"{bs._f(np.median([r['final_error_mm'] for r in good]) if good else None, 2)} / "
            f"{bs._f(np.median([r['final_error_deg'] for r in good]) if good else None, 2)} | "
            f"{bs._f(np.median([r['path_length_m'] for r in rows]), 3)} | "
            f"{bs._f(max(r['max_v'] for r in rows), 3)} | "
            f"{bs._f(max(r['max_w_deg'] for r in rows), 1)} |"
        )
    return L


def _failures(accepted: list[dict], methods) -> list[str]:
    L = []
    for m in methods:
        for a in accepted:
            r = a["runs"][m]
            if success(r):
                continue
            t = a["task"]
            L.append(
                f"- **{m}**, seed {t.seed} ({a['n_images']} images): initial "
                f"{bs._fmt_view(t.initial)}, desired {bs._fmt_view(t.desired)}: "
                f"{'converged but ' if r['converged'] else ''}{r['reason']} after {r['steps']} "
                f"steps; reached i* = {r['max_i_star']} of N-1 = {r['N'] - 1}, "
                + (
                    f"final law from step {r['final_start_step']}"
                    if r["reached_final"]
                    else "never switched to the final law"
                )
                + f"; ended {r['end_to_goal_mm']:.0f} mm from the goal, final error "
                f"{bs._f(r['final_error_mm'], 2)} mm / {bs._f(r['final_error_deg'], 2)}°"
            )
    return L or ["None."]


def _rows(accepted: list[dict], methods) -> list[str]:
    L = [
        "| seed | initial | desired | dist m | imgs | "
        + " | ".join(f"{m}: ok, steps, mm, °, path m" for m in methods)
        + " |",
        "|---|---|---|---|---|" + "---|" * len(methods),
    ]
    for a in accepted:
        t = a["task"]
        cells = []
        for m in methods:
            r = a["runs"][m]
            cells.append(
                f"{'yes' if success(r) else 'NO'}, {r['steps']}, {bs._f(r['final_error_mm'], 2)}, "
                f"{bs._f(r['final_error_deg'], 2)}, {bs._f(r['path_length_m'], 2)}"
            )
        L.append(
            f"| {t.seed} | {bs._fmt_view(t.initial)} | {bs._fmt_view(t.desired)} | "
            f"{t.distance_m:.3f} | {a['n_images']} | " + " | ".join(cells) + " |"
        )
    return L


def report(accepted, redrawn, methods, info, wall_s) -> str:
    dirty = info["dirty"].splitlines()
    L = [
        "# Mobile robot batch (issue 15)",
        "",
        f"Generated by `benchmarks/batch_mobile.py`: the whole pipeline of `{info['config']}` "
        "(a differential-drive robot, its camera 0.3 m above the floor of photos; docs/mobile.md) "
        "on seeded random tasks, every method with `--robot unicycle`. Do not edit by hand: "
        "rerun the command.",
        "",
        f"- command: `{info['command']}`",
        f"- date: {info['date']}",
        f"- machine: {info['cpu']}, nproc {info['nproc']}, Python {info['python']}; load "
        f"average {info['load'][0]:.1f} at the start, {info['load_end'][0]:.1f} at the end "
        "(shared machine)",
        f"- code: commit {info['commit']}"
        + (f" with uncommitted changes in `{'`, `'.join(x[3:] for x in dirty)}`" if dirty else ""),
        f"- wall time: {wall_s / 60:.1f} min (base built in {info['base_s']:.0f} s)",
        "",
        f"*Success*: converged (the method's own verdict; the final phase is the posture law, "
        f"`servo.posture`) and the ground-truth final camera error ≤ {TOL_MM:g} mm and ≤ "
        f"{TOL_DEG:g}°. Target (issue 15): ≥ {TARGET_RATE:.0%} for the batch.",
        "",
        "## Success rates",
        "",
        *_rates(accepted, methods),
        "",
        "## Failures",
        "",
        *_failures(accepted, methods),
        "",
        "## Tasks",
        "",
        f"Task seeds from `{info['first_seed']}`: {info['rules']}; views are the robot's "
        "(camera at its height, yaw = heading − 90°, the mount's tilt towards the heading).",
        "",
        f"{len(accepted)} tasks accepted from {len(accepted) + len(redrawn)} candidate seeds; "
        f"{len(redrawn)} redrawn" + (":" if redrawn else "."),
        *[f"- seed {r['seed']}: {r['why']}" for r in redrawn],
        "",
        "## Per-task rows",
        "",
        *_rows(accepted, methods),
        "",
    ]
    return "\n".join(L)


def build_base(ws: Path, config: Path = CONFIG) -> float:
    from vismem.config import load_config
    from vismem.stages import build_graph, capture_base, index

    t = time.perf_counter()
    cfg = load_config(config)
    capture_base.run_simulated(cfg, ws)
    build_graph.run(cfg.replace("graph", dataclasses.replace(cfg.graph, jobs=2)), ws)
    index.run(cfg, ws)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=20, help="tasks of the batch")
    ap.add_argument("--seed", type=int, default=0, help="task seeds start at 1000*seed")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    ap.add_argument("--config", type=Path, default=CONFIG, help="the mobile config")
    ap.add_argument("--jobs", type=int, choices=[1, 2], default=1)
    ap.add_argument("--workspace", type=Path, help="reuse/keep this workspace (default: temp)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "BENCHMARKS-mobile-batch.md",
                    help="markdown file to write ('-': print only)")  # fmt: skip
    ap.add_argument("--raw", type=Path, help="also pickle the raw results to this file")
    args = ap.parse_args()
    methods = tuple(m for m in args.methods.split(",") if m)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown methods {bad}; expected {METHODS}")
    info = bs.machine()
    info["date"] = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    info["command"] = ".venv/bin/python benchmarks/batch_mobile.py " + shlex.join(sys.argv[1:])
    info["first_seed"] = 1000 * args.seed
    conf = args.config.resolve()
    info["config"] = str(conf.relative_to(ROOT)) if conf.is_relative_to(ROOT) else str(conf)
    info["commit"] = info["commit"] or "(not a git checkout)"
    t_start = time.perf_counter()
    accepted: list[dict] = []
    redrawn: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="vismem-mobile-") as tmp:
        ws = args.workspace or Path(tmp) / "ws"
        info["base_s"] = 0.0 if (ws / "index.h5").exists() else build_base(ws, args.config)
        pool = None
        if args.jobs > 1:
            import multiprocessing

            pool = multiprocessing.get_context("spawn").Pool(
                args.jobs, initializer=_setup, initargs=(ws, methods, args.config)
            )
        else:
            _setup(ws, methods, args.config)
        rules = rules_for_config(args.config).describe()
        info["rules"] = rules.replace("by the UR5 (IK)", "by the unicycle")
        try:
            seeds = (1000 * args.seed + k for k in range(500))
            results = pool.imap(process_seed, seeds) if pool else map(process_seed, seeds)
            for r in results:
                if r["status"] == "accepted":
                    accepted.append(r)
                    oks = " ".join(
                        f"{m}:{'ok' if success(x) else 'FAIL'}" for m, x in r["runs"].items()
                    )
                    _log(f"[{len(accepted)}/{args.n}] seed {r['seed']} ({r['n_images']} "
                         f"images): {oks}")  # fmt: skip
                else:
                    redrawn.append(r)
                    _log(f"seed {r['seed']} redrawn: {r['why']}")
                if len(accepted) == args.n:
                    break
        finally:
            if pool:
                pool.terminate()
                pool.join()
    info["load_end"] = os.getloadavg()
    wall_s = time.perf_counter() - t_start
    if args.raw:
        import pickle

        args.raw.write_bytes(pickle.dumps((accepted, redrawn, methods, info, wall_s)))
    text = report(accepted, redrawn, methods, info, wall_s)
    print(text)
    if str(args.out) != "-":
        args.out.write_text(text)
        _log(f"wrote {args.out}")


def rules_for_config(config: Path = CONFIG) -> bs.DrawRules:
    from vismem.config import load_config

    return rules_for(load_config(config).robot.unicycle)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
