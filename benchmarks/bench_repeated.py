"""Repeated content (issue 14): the graph's false-edge checks and plan-path's check of its
path, scored against ground truth, and the same checks on folders of real photographs.

Run: ``.venv/bin/python benchmarks/bench_repeated.py [--scenes tiles,repeat] [--spacing 0.06]
[--tasks 6] [--servo-tasks 2] [--skip-real] [--tiled 100] [--batch-tasks 10] [--skip-mobile]
[--keep DIR] [--out docs/BENCHMARKS-repeated.md]`` (about 10 minutes on 2 quiet cores).

For each scene of :mod:`vismem.sim.repeated` (seeded: the base grid's jitter, the tasks'
draws) a base is rendered and build-graph run once with both checks off; the checks are
then applied to its verified pairs in each combination (the same function build-graph
calls, so the verdicts are build-graph's), and build-graph is run again with both on to
time them in place. Each accepted edge is true when its homography moves its inliers within
5 px of the true plane homography; recall counts the pairs sharing more than 5 % of
photographed area that have a true edge. Tasks are drawn as benchmarks/batch_servo.py draws
them, over the scene's photos; each is planned on the graph without and with the checks,
with plan-path's own check off and on, and its true prediction error is the median distance
between ψN's points carried into ψ0 by the path's homographies and by the truth. The first
``--servo-tasks`` tasks are servoed (potential, the default UR5) with no check and with every check.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
PAPER = ROOT / "configs" / "paper.yaml"
VISMEM = [sys.executable, "-m", "vismem"]
LINES: list[str] = []

HOW_TO_READ = """\
The checks are those of `vismem.graph_checks` (README, *Repeated content*) and plan-path's
check of its path (`vismem.path_checks`). Each scene's base is built once with both checks
off; every setting but "both" applies the checks to that graph's edges with
`graph_checks.apply_to_pairs`, the function build-graph calls (the checks only ever look at
accepted pairs), and "both" is build-graph run again with the defaults. An accepted edge is
*true* when its homography moves its inliers within 5 px (median) of the true plane
homography; *recall* counts the pairs sharing more than 5 % of photographed area that have
a true edge. Tasks are drawn by benchmarks/batch_servo.py's generator over each scene; a
path's *true prediction error* is the median distance between ψN's points carried into ψ0
by the path's homographies and by the truth. Servo success is batch_servo's: converged
within 1 mm and 0.1° of the desired pose (a servo can converge in the image onto a copy of
its goal, "converged off the goal")."""

SETTINGS = {  # name: (conflicting, loops)
    "no checks": (False, False),
    "conflicting only": (True, False),
    "loops only": (False, True),
    "both": (True, True),
}


def out(line: str = "") -> None:
    print(line, flush=True)
    LINES.append(line)


def scene_config(kind: str, tmp: Path, spacing: float):
    from vismem.config import load_config
    from vismem.sim import repeated
    from vismem.sim.scene import Scene

    cfg = load_config(PAPER)
    sc = repeated.scene_config(kind, tmp / "photos")
    x0, y0, x1, y1 = Scene.from_config(sc).bounds_m
    base = dataclasses.replace(
        cfg.base, x_range_m=(x0 + 0.06, x1 - 0.06), y_range_m=(y0 + 0.05, y1 - 0.05),
        spacing_m=spacing,
    )  # fmt: skip
    return cfg.replace("scene", sc).replace("base", base)


def _checks(conflicting: bool, loops: bool):
    from vismem.graph_checks import GraphChecksConfig

    return GraphChecksConfig(conflicting=conflicting, loops=loops)


def build_off_and_on(cfg, ws_off: Path, ws_on: Path) -> None:
    """The base of ``cfg`` captured in ``ws_off`` and its graph built there with both checks
    off, then in ``ws_on`` (sharing the base and features by hard links) with ``cfg``'s own."""
    from vismem.stages import build_graph, capture_base

    capture_base.run_simulated(cfg, ws_off)
    build_graph.run(cfg.replace("graph_checks", _checks(False, False)), ws_off)
    ws_on.mkdir()
    for f in ("base.h5", "features.h5"):
        os.link(ws_off / f, ws_on / f)
    build_graph.run(cfg, ws_on)


def score_edges(base, names, feats, photos, G, inliers, accepted, pairs_ij):
    """(true edges, false edges, recall over pairs sharing > 5 % photographed area)."""
    from vismem.sim.repeated import edge_truth, shared_photo_fraction

    true_set, n_false = set(), 0
    for k, (i, j) in enumerate(pairs_ij):
        if not accepted[k]:
            continue
        a, b = names[i], names[j]
        ok, _ = edge_truth(
            G[k], base.K[a], base.ground_truth_w_T_c[a], base.K[b], base.ground_truth_w_T_c[b],
            feats[b].keypoints_uv[np.asarray(inliers[k])[:, 1]],
        )  # fmt: skip
        if ok:
            true_set.add((i, j))
        else:
            n_false += 1
    n = len(names)
    need = [
        (i, j) for i in range(n) for j in range(i + 1, n)
        if shared_photo_fraction(base, photos, names[i], names[j]) > 0.05
    ]  # fmt: skip
    recall = sum(p in true_set for p in need) / max(len(need), 1)
    return len(true_set), n_false, recall, len(need)


def graph_table(ws_off: Path, ws_on: Path, cfg) -> dict:
    """Precision/recall of the accepted edges under each setting. ``ws_off``'s graph was
    built with the checks off: each setting applies them to its edges (build-graph's own
    function; the checks only ever look at accepted pairs); "both" is ``ws_on``'s graph,
    built with the checks on."""
    from vismem.base import read_base
    from vismem.config import config_from_yaml
    from vismem.features import read_features
    from vismem.graph_checks import apply_to_pairs
    from vismem.sim.scene import Scene
    from vismem.stages.build_graph import read_graph

    base = read_base(ws_off / "base.h5")
    names, feats, _ = read_features(ws_off / "features.h5")
    photos = Scene.from_config(config_from_yaml(base.scene_yaml).scene).photo_polygons()

    def edges_of(ws):
        g = read_graph(ws / "graph.h5")
        return g, [
            (int(g.edge_i[e]), int(g.edge_j[e]), g.i_G_j[e], g.matches(e), 0, True, "accepted", 0)
            for e in range(len(g.edge_i))
        ]

    _, results = edges_of(ws_off)
    ij = [(r[0], r[1]) for r in results]
    out("| setting | edges | true | false | precision | recall (> 5 % shared) | rejected "
        "conflicting / loops | refitted | check seconds |")  # fmt: skip
    out("|---|---|---|---|---|---|---|---|---|")
    verdicts = {}
    for name, (c, lp) in SETTINGS.items():
        if name == "both":
            g_on, on = edges_of(ws_on)
            p = g_on.pairs
            G, inl = [r[2] for r in on], [r[3] for r in on]
            acc = np.ones(len(on), bool)
            n_c = int(sum(x == "conflicting observations" for x in p["reason"]))
            n_l = int(sum(x == "inconsistent loops" for x in p["reason"]))
            with __import__("h5py").File(ws_on / "graph.h5") as f:
                refits = int((f["pairs"]["conflict_refits"][()] > 0).sum())
                secs = float(f["timing"].attrs["seconds_conflicting"]) + float(
                    f["timing"].attrs["seconds_loops"]
                )
            n_true, n_false, recall, n_need = score_edges(
                base, names, feats, photos, G, inl, acc, [(r[0], r[1]) for r in on]
            )
        else:
            t = time.perf_counter()
            chk = cfg.replace("graph_checks", _checks(c, lp))
            _, res = apply_to_pairs(results, ws_off / "base.h5", ws_off / "features.h5", names, chk)
            secs = time.perf_counter() - t
            n_true, n_false, recall, n_need = score_edges(
                base, names, feats, photos, res.G, res.inliers, res.accepted, ij
            )
            n_c, n_l, refits = (
                res.rejected_conflicting,
                res.rejected_loops,
                int((res.refits > 0).sum()),
            )
        prec = n_true / max(n_true + n_false, 1)
        out(
            f"| {name} | {n_true + n_false} | {n_true} | {n_false} | {prec:.3f} | "
            f"{recall:.3f} of {n_need} | {n_c} / {n_l} | {refits} | {secs:.1f} |"
        )
        verdicts[name] = (prec, recall)
    out()
    return verdicts


def draw_tasks(cfg, n: int, first_seed: int = 0) -> list:
    from batch_servo import DrawRules, draw_task

    from vismem.sim.scene import Scene

    scene = Scene.from_config(cfg.scene)
    x0, y0, x1, y1 = scene.bounds_m
    rules = DrawRules(
        x_range_m=(x0 + 0.05, x1 - 0.05), y_range_m=(y0 + 0.04, y1 - 0.04), max_draws=4000
    )
    tasks, seed = [], first_seed
    while len(tasks) < n and seed < first_seed + 5 * n:
        t = draw_task(seed, scene.photo_polygons(), cfg.camera.K, cfg.camera.size, rules)
        if t is not None:
            tasks.append(t)
        seed += 1
    return tasks


def plan_tasks(ws_by_setting: dict[str, Path], cfg, tasks, servo_n: int) -> None:
    from vismem.errors import TaskFailed
    from vismem.path_io import read_path
    from vismem.run_io import read_run
    from vismem.stages import plan_path, servo_sim

    rows = []
    for t in tasks:
        row = {"task": t.name}
        for graph_name, ws in ws_by_setting.items():
            for verify in (False, True):
                key = f"{graph_name}, path check {'on' if verify else 'off'}"
                plan = dataclasses.replace(cfg.plan, verify_path=verify)
                tname = f"{t.name}_{'v' if verify else 'n'}"
                tcfg = cfg.replace("plan", plan).replace(
                    "task", dataclasses.replace(cfg.task, name=tname, initial=t.initial,
                                                desired=t.desired),
                )  # fmt: skip
                try:
                    p = plan_path.run(tcfg, ws, task=tname, overwrite=True)
                except TaskFailed as e:
                    row[key] = {"error": float("nan"), "removed": 0, "why": str(e)[:60]}
                    continue
                _, _, attrs = read_path(p)
                entry = {
                    "error": attrs["composition_error_px"]["median"],
                    "removed": len(attrs.get("edges_removed", [])),
                }
                no_checks = graph_name == "graph unchecked" and not verify
                every_check = graph_name == "graph checked" and verify
                if len(rows) < servo_n and (no_checks or every_check):
                    rec = read_run(
                        servo_sim.run(tcfg, ws, task=tname, method="potential", overwrite=True)[0]
                    )
                    entry["servo"] = bool(rec.summary["converged"])
                    entry["servo_mm"] = float(rec.summary["final_error_mm"])
                    entry["servo_deg"] = float(rec.summary["final_error_deg"])
                row[key] = entry
        rows.append(row)
    keys = [k for k in rows[0] if k != "task"] if rows else []
    out("True prediction error of each planned path (median px; `–` no path), edges plan-path "
        "removed in brackets, servo outcome (potential, UR5) where run:")  # fmt: skip
    out()
    out("| task | " + " | ".join(keys) + " |")
    out("|---|" + "---|" * len(keys))
    for r in rows:
        cells = []
        for k in keys:
            e = r[k]
            c = "–" if not np.isfinite(e["error"]) else f"{e['error']:.1f}"
            if e.get("removed"):
                c += f" [{e['removed']}]"
            if "servo" in e:
                # success as benchmarks/batch_servo.py counts it: converged within 1 mm and
                # 0.1° of the desired pose (a servo can converge in the image onto a copy)
                tight = e["servo"] and e["servo_mm"] <= 1.0 and e["servo_deg"] <= 0.1
                verdict = "ok" if tight else "converged off the goal" if e["servo"] else "FAIL"
                c += f", servo {verdict} ({e['servo_mm']:.1f} mm, {e['servo_deg']:.2f}°)"
            cells.append(c)
        out(f"| {r['task']} | " + " | ".join(cells) + " |")
    out()
    for k in keys:
        errs = np.array([r[k]["error"] for r in rows], float)
        ok = errs[np.isfinite(errs)]
        worst = f"{ok.max():.1f}" if len(ok) else "–"
        out(f"- {k}: {len(ok)}/{len(rows)} tasks planned, {int((ok <= 5).sum())} within 5 px "
            f"median, worst {worst} px")  # fmt: skip
    out()


def bench_scene(kind: str, tmp: Path, spacing: float, n_tasks: int, servo_n: int) -> dict:
    from vismem.stages import build_graph, capture_base, index

    cfg = scene_config(kind, tmp, spacing)
    ws_off = tmp / f"{kind}_off"
    capture_base.run_simulated(cfg, ws_off)
    cfg_off = cfg.replace("graph_checks", _checks(False, False))
    t = time.perf_counter()
    build_graph.run(cfg_off, ws_off)
    t_off = time.perf_counter() - t
    index.run(cfg_off, ws_off)
    ws_on = tmp / f"{kind}_on"
    ws_on.mkdir()
    for f in ("base.h5", "features.h5", "index.h5"):
        os.link(ws_off / f, ws_on / f)
    t = time.perf_counter()
    build_graph.run(cfg, ws_on)
    t_on = time.perf_counter() - t
    from vismem.stages.build_graph import summary

    s_on, s_off = summary(ws_on / "graph.h5"), summary(ws_off / "graph.h5")
    out(f"## Scene `{kind}` ({s_on['images']} base views, grid spacing {spacing} m)")
    out()
    out(f"build-graph, checks off: {s_off['edges']} edges in {t_off:.1f} s; both on: "
        f"{s_on['edges']} edges ({s_on['rejected_conflicting']} rejected as conflicting, "
        f"{s_on['rejected_loops']} by loops) in {t_on:.1f} s (features reused; load "
        f"{os.getloadavg()[0]:.1f}).")  # fmt: skip
    out()
    verdicts = graph_table(ws_off, ws_on, cfg)
    tasks = draw_tasks(cfg, n_tasks)
    plan_tasks({"graph unchecked": ws_off, "graph checked": ws_on}, cfg, tasks, servo_n)
    return verdicts


def bench_tiled_base(tmp: Path, n: int = 100) -> None:
    """bench_graph_index.py's scaling scene (eight photos cycled over a grid, so photos
    repeat), retrieval pairs: what the checks do to a base whose repetitions were not made
    for them."""
    from bench_graph_index import tiled_scene

    from vismem.config import load_config

    side = int(round(np.sqrt(n)))
    extent = 0.06 * (side - 1)
    cfg = load_config(PAPER)
    cfg = cfg.replace("scene", tiled_scene(int(np.ceil((extent + 0.35) / 0.15)) + 1))
    base = dataclasses.replace(
        cfg.base, x_range_m=(0.0, extent), y_range_m=(0.0, extent), spacing_m=0.06
    )
    cfg = cfg.replace("base", base).replace(
        "graph", dataclasses.replace(cfg.graph, pairs="retrieval")
    )
    ws_off, ws_on = tmp / "tiled_off", tmp / "tiled_on"
    build_off_and_on(cfg, ws_off, ws_on)
    out(f"## bench_graph_index.py's tiled scene ({n} views, retrieval pairs)")
    out()
    out("Eight photos cycled over a grid in four orientations: photos repeat, but no two "
        "neighbourhoods are alike.")  # fmt: skip
    out()
    graph_table(ws_off, ws_on, cfg)


def bench_paper_batch(tmp: Path, n_tasks: int) -> None:
    """The paper base (that of benchmarks/batch_servo.py): the checks must cost it no edge,
    and plan-path's check must leave the batch generator's paths as they were."""
    from batch_servo import DrawRules, draw_task

    from vismem.config import load_config
    from vismem.errors import TaskFailed
    from vismem.path_io import read_path
    from vismem.sim.scene import Scene
    from vismem.stages import index, plan_path

    cfg = load_config(PAPER)
    ws_off, ws_on = tmp / "paper_off", tmp / "paper_on"
    build_off_and_on(cfg, ws_off, ws_on)
    index.run(cfg, ws_on)
    out("## The paper base (configs/paper.yaml, as benchmarks/batch_servo.py builds it)")
    out()
    graph_table(ws_off, ws_on, cfg)
    scene = Scene.from_config(cfg.scene)
    same, removed, errs, planned = 0, 0, [], 0
    for seed in range(n_tasks):
        # the batch's generator without its UR5 reachability filter (planning only)
        t = draw_task(seed, scene.photo_polygons(), cfg.camera.K, cfg.camera.size, DrawRules())
        if t is None:
            continue
        paths = {}
        for verify in (False, True):
            name = f"b{seed}_{int(verify)}"
            tcfg = cfg.replace("plan", dataclasses.replace(cfg.plan, verify_path=verify))
            tcfg = tcfg.replace(
                "task",
                dataclasses.replace(cfg.task, name=name, initial=t.initial, desired=t.desired),
            )
            try:
                p, _, attrs = read_path(plan_path.run(tcfg, ws_on, task=name))
            except TaskFailed:
                paths[verify] = None
                continue
            paths[verify] = [im.name for im in p.images]
            if verify:
                removed += len(attrs["edges_removed"])
                errs.append(attrs["composition_error_px"]["median"])
        planned += paths[True] is not None
        same += paths[False] == paths[True]
    out(
        f"plan-path on {n_tasks} tasks of the batch's generator (seeds 0–{n_tasks - 1}, without "
        f"the UR5 reachability filter): {planned} planned, {same} paths identical with the "
        f"path check on and off, {removed} edges removed; true prediction error median of "
        f"each path ≤ {max(errs) if errs else float('nan'):.2f} px."
    )
    out()


def bench_other_bases(tmp: Path) -> None:
    """The mobile robot's bases (benchmarks/batch_mobile.py's grid, route_shortcut.py's
    taught route): photos that do not repeat, so the checks must cost them no edge."""
    from vismem.config import load_config

    for name in ("mobile.yaml", "mobile-route.yaml"):
        cfg = load_config(ROOT / "configs" / name)
        ws_off, ws_on = tmp / f"{name}_off", tmp / f"{name}_on"
        build_off_and_on(cfg, ws_off, ws_on)
        out(f"## The base of configs/{name}")
        out()
        graph_table(ws_off, ws_on, cfg)


def bench_real_folders(tmp: Path) -> None:
    """build-graph on folders of real photographs, checks on and off: no edge may go."""
    import cv2
    from bench_graph_index import photo_folder

    from vismem.sim.photos import load_photo

    folders = {"10 views of four photos (bench_graph_index)": photo_folder(tmp)}
    # the tests' folder: overlapping crops of one photo in mixed formats
    d = tmp / "crops"
    d.mkdir()
    photo = cv2.resize(load_photo("astronaut"), (900, 700))
    for k, (x0, y0, x1, y1) in enumerate(
        [(0, 0, 400, 300), (150, 60, 560, 380), (320, 150, 720, 470), (470, 300, 880, 690)]
    ):
        cv2.imwrite(str(d / f"a{k}.png"), photo[y0:y1, x0:x1])
    folders["4 crops of one photo (tests' photo_folder)"] = d
    # the same 10 views with what separates real exposures: gain, offset, vignetting, blur,
    # noise and JPEG, different for each view
    d2 = tmp / "photos10_exposure"
    d2.mkdir()
    rng = np.random.default_rng(7)
    for p in sorted(folders["10 views of four photos (bench_graph_index)"].iterdir()):
        im = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        h, w = im.shape
        yy, xx = np.mgrid[0:h, 0:w]
        vignette = 1 - 0.35 * (((xx - w / 2) / w) ** 2 + ((yy - h / 2) / h) ** 2) * 2
        im = im * rng.uniform(0.7, 1.3) * vignette + rng.uniform(-25, 25)
        im = cv2.GaussianBlur(im, (0, 0), rng.uniform(0.3, 1.2))
        im = np.clip(im + rng.normal(0, 3, im.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(d2 / (p.stem + ".jpg")), im, [cv2.IMWRITE_JPEG_QUALITY, 80])
    folders["the 10 views with gain, offset, vignetting, blur, noise, JPEG 80"] = d2
    out("## Real-photo folders")
    out()
    out("| folder | edges, checks off | edges, checks on | rejected conflicting / loops | "
        "agreement outside the inliers' hull (min over edges) |")  # fmt: skip
    out("|---|---|---|---|---|")
    import h5py

    for label, folder in folders.items():
        res = {}
        for on in (False, True):
            ws = tmp / f"ws_{folder.name}_{on}"
            cfg_file = tmp / f"checks_{on}.yaml"
            cfg_file.write_text(
                f"graph_checks: {{conflicting: {str(on).lower()}, loops: {str(on).lower()}}}\n"
            )
            r = subprocess.run(
                VISMEM + ["build-graph", "-w", str(ws), "--images", str(folder), "--config",
                          str(cfg_file), "--json", "-q"],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            res[on] = json.loads(r.stdout)
            if on:
                with h5py.File(ws / "graph.h5") as f:
                    a = f["pairs"]["conflict_agree_outside"][()]
                    worst = np.nanmin(a) if np.isfinite(a).any() else float("nan")
        out(
            f"| {label} | {res[False]['edges']} | {res[True]['edges']} | "
            f"{res[True]['rejected_conflicting']} / {res[True]['rejected_loops']} | {worst:.2f} |"
        )
    out()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="tiles,repeat")
    ap.add_argument("--spacing", type=float, default=0.06)
    ap.add_argument("--tasks", type=int, default=6)
    ap.add_argument("--servo-tasks", type=int, default=2)
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-mobile", action="store_true", help="skip the mobile robot's bases")
    ap.add_argument("--batch-tasks", type=int, default=10, help="paper-base tasks; 0: skip")
    ap.add_argument("--tiled", type=int, default=100, help="views of the tiled scene; 0: skip")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "BENCHMARKS-repeated.md")
    ap.add_argument(
        "--keep", type=Path, default=None,
        help="keep the workspaces in this (new or empty) folder, for analysis; default: a "
        "temporary folder removed at the end",
    )  # fmt: skip
    a = ap.parse_args()
    out("# Repeated content: false edges, checked graphs and paths")
    out()
    cmd = " ".join(["benchmarks/bench_repeated.py"] + sys.argv[1:])
    load = os.getloadavg()[0]
    out(f"Generated by `{cmd}` on {time.strftime('%d %b %Y')}, load at start {load:.1f} on "
        f"{os.cpu_count()} cores (timings under it); do not edit.")  # fmt: skip
    out()
    out(HOW_TO_READ)
    out()
    with contextlib.ExitStack() as stack:
        if a.keep is None:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        else:
            a.keep.mkdir(parents=True, exist_ok=True)
            if any(a.keep.iterdir()):
                sys.exit(f"--keep {a.keep}: the folder is not empty (expected a new or empty one)")
            tmp = a.keep
        try:
            for kind in filter(None, a.scenes.split(",")):
                bench_scene(kind, tmp, a.spacing, a.tasks, a.servo_tasks)
            if not a.skip_real:
                bench_real_folders(tmp)
            if a.tiled:
                bench_tiled_base(tmp, a.tiled)
            if a.batch_tasks:
                bench_paper_batch(tmp, a.batch_tasks)
            if not a.skip_mobile:
                bench_other_bases(tmp)
        except BaseException as e:  # what ran is written, with how the run ended
            out(f"**The run stopped here** ({type(e).__name__}: {e}); the sections above are "
                "complete.")  # fmt: skip
            raise
        finally:
            a.out.write_text("\n".join(LINES) + "\n")


if __name__ == "__main__":
    main()
