"""Figures of build-graph and index (issue 3): extraction, matching, a 10-photo base,
queries, retrieval-mode scaling, approximate-search recall, paper vs sift descriptors.

Run: ``.venv/bin/python benchmarks/bench_graph_index.py [--quick] [--out FILE]``.
Prints min / median / max and writes the tables to ``docs/BENCHMARKS-graph-index.md``
(``--out``). ``--quick`` skips the 400-image scaling run and the large-base recall.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from vismem.base import read_base
from vismem.config import load_config
from vismem.executors import one_thread, restore_threads
from vismem.features import FeatureConfig, extract, read_features
from vismem.matching import match_pair
from vismem.retrieval import IndexConfig, VoteIndex
from vismem.sim.camera import (
    clip_convex,
    covered_area,
    look_down_pose,
    plane_footprint,
    polygon_area,
)
from vismem.sim.photos import load_photo
from vismem.sim.render import Renderer
from vismem.sim.scene import PhotoPlacement, Scene, SceneConfig
from vismem.stages import build_graph, capture_base
from vismem.stages import index as index_stage

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
VISMEM = [sys.executable, "-m", "vismem"]
LINES: list[str] = []


def out(line: str = "") -> None:
    print(line, flush=True)
    LINES.append(line)


def stats(ts) -> str:
    ts = np.asarray(ts, float)
    return f"{ts.min():.1f} / {np.median(ts):.1f} / {ts.max():.1f}"


def machine() -> str:
    model = platform.processor() or "unknown"
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, OpenCV " + (
        f"{cv2.__version__}"
    )


def timed(fn, repeats: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return ts


def paper_base(tmp: Path) -> Path:
    ws = tmp / "paper"
    capture_base.run_simulated(load_config(PAPER), ws)
    return ws


def overlap_truth(base, scene: Scene):
    """(i, j) → photographed area seen by both views / smaller footprint."""
    n = len(base.names)
    F = [plane_footprint(base.K[m], base.ground_truth_w_T_c[m], *base.size(m)) for m in base.names]
    photos = scene.photo_polygons()
    ov = {}
    for i in range(n):
        for j in range(i + 1, n):
            both = clip_convex(F[i], F[j])
            a = covered_area(both, photos)
            ov[(i, j)] = a / min(polygon_area(F[i]), polygon_area(F[j]))
    return ov


# --- 1, 2: extraction and matching at 640×480 --------------------------------------------


def bench_extract_match(ws: Path) -> None:
    base = read_base(ws / "base.h5")
    images = [base.images[n] for n in base.names if base.images[n].std() > 10][:12]
    out("## Extraction and matching at 640×480 (simulated paper base)")
    out()
    out("OpenCV's default threads (2) for extraction; matching single-threaded, as in")
    out("build-graph's workers. Matching = k-NN + ratio test (+ mutual for orb/paper) +")
    out("MAGSAC++ homography + sanity check, over the base's overlapping neighbour pairs.")
    out()
    out("| descriptor | points/image | extraction ms/image (min/med/max) | matching ms/pair |")
    out("|---|---|---|---|")
    cv2.setNumThreads(2)
    for kind in ("sift", "orb", "paper"):
        cfg = FeatureConfig(kind=kind)
        ts = []
        feats = []
        for img in images:
            ts += timed(lambda img=img, cfg=cfg: extract(img, cfg), 3)
            feats.append(extract(img, cfg))
        before = one_thread()  # OpenCV and FAISS on one thread, as the workers
        mts = []
        names = [n for n in base.names if base.images[n].std() > 10][:12]
        for a in range(len(images)):
            for b in range(a + 1, min(len(images), a + 3)):
                size = base.size(names[a])
                t = time.perf_counter()
                match_pair(feats[a], feats[b], size, size)
                mts.append((time.perf_counter() - t) * 1e3)
        restore_threads(before)
        npts = np.median([len(f) for f in feats])
        out(f"| {kind} | {npts:.0f} | {stats(ts)} | {stats(mts)} |")
    out()


# --- 3: a 10-image base of ~1100×850 real photos with --jobs 2 ----------------------------


def photo_folder(tmp: Path) -> Path:
    """10 overlapping 1100×850 views of a 2200×1400 canvas of four bundled photos, each
    view slightly rotated and scaled."""
    tiles = [load_photo(n) for n in ("astronaut", "coffee", "chelsea", "rocket")]
    canvas = np.zeros((1400, 2200), np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, 2)
        canvas[r * 700 : (r + 1) * 700, c * 1100 : (c + 1) * 1100] = cv2.resize(t, (1100, 700))
    d = tmp / "photos10"
    d.mkdir()
    rng = np.random.default_rng(0)
    centres = [(550 + 275 * i, 425 + 550 * j) for j in range(2) for i in range(5)]
    for k, (cx, cy) in enumerate(centres):
        M = cv2.getRotationMatrix2D(
            (float(cx), float(cy)), rng.uniform(-8, 8), rng.uniform(0.9, 1.1)
        )
        M[:, 2] += (550 - cx, 425 - cy)  # the view's centre at the crop's centre
        view = cv2.warpAffine(canvas, M, (1100, 850), flags=cv2.INTER_AREA)
        cv2.imwrite(str(d / f"view{k:02d}.png"), view)
    return d


def bench_photo_base(tmp: Path, repeats: int) -> None:
    d = photo_folder(tmp)
    walls, stage = [], []
    summary = {}
    for r in range(repeats):
        ws = tmp / f"photos_ws{r}"
        cmd = VISMEM + ["build-graph", "-w", str(ws), "--images", str(d), "--jobs", "2", "--json"]
        t = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        walls.append(time.perf_counter() - t)
        summary = json.loads(res.stdout)
        stage.append(summary["seconds"])
    out("## A 10-image base of 1100×850 photos, exhaustive, --jobs 2")
    out()
    out("`vismem build-graph -w WS --images photos10/ --jobs 2 --json` on 10 overlapping")
    out("1100×850 views of bundled photos (ingestion, SIFT, 45 pairs, graph.h5).")
    out()
    out("| figure | min / median / max |")
    out("|---|---|")
    out(f"| command wall time, s (incl. Python start) | {stats(walls)} |")
    out(f"| stage time (`seconds` of --json), s | {stats(stage)} |")
    out(f"| result | {summary['edges']} edges, {summary['components']} component(s) |")
    out()


# --- 4: queries against 20k descriptors ---------------------------------------------------


def bench_query(ws: Path) -> None:
    names, feats, _ = read_features(ws / "features.h5")
    X = np.concatenate([feats[n].descriptors for n in names])
    ids = np.concatenate([np.full(len(feats[n]), i) for i, n in enumerate(names)])
    keep = np.random.default_rng(0).choice(len(X), 20000, replace=False)
    descs = [X[keep][ids[keep] == i] for i in range(len(names))]
    index = VoteIndex.build(descs, names, IndexConfig())
    out("## Queries against 20 000 base descriptors (exact, FAISS IndexFlatL2, k = 5)")
    out()
    out("| query descriptors | vote ms (min/med/max) |")
    out("|---|---|")
    for nq in (1000, 2000):
        q = feats[names[3]].descriptors[:nq]
        out(f"| {len(q)} | {stats(timed(lambda q=q: index.votes(q), 10))} |")
    out()


# --- 5: retrieval-mode scaling 100 → 400 images -------------------------------------------


def tiled_scene(n_side: int) -> SceneConfig:
    """Photos tiled on a square grid with a 0.15 m pitch, cycling through eight photos and
    four orientations so that neighbourhoods look alike at any base size."""
    names = ["astronaut", "coins", "camera", "chelsea", "coffee", "hubble_deep_field",
             "retina", "rocket"]  # fmt: skip
    photos = []
    for r in range(n_side):
        for c in range(n_side):
            k = r * n_side + c
            photos.append(
                PhotoPlacement(
                    names[(k * 3 + r) % 8], (0.15 * c, 0.15 * r), 0.14, 90.0 * ((k + r) % 4)
                )
            )
    return SceneConfig(photos=tuple(photos), margin_m=0.05)


def bench_scaling(tmp: Path, sizes=(100, 400)) -> None:
    out("## Retrieval pair selection: 100 → 400 images")
    out()
    out("Bases on tiled photo scenes of the same density (a view every 0.06 m at 0.3 m,")
    out("640×480); `--pairs retrieval` (top_k 10, IVF index over 400 descriptors/image),")
    out("--jobs 2. Time of `build_graph.run` (extraction, retrieval, matching, writing).")
    out()
    out("| images | pairs tested | edges | components | seconds | pairs/image |")
    out("|---|---|---|---|---|---|")
    times = {}
    for n in sizes:
        side = int(round(np.sqrt(n)))
        extent = 0.06 * (side - 1)
        cfg = load_config(PAPER)
        cfg = cfg.replace("scene", tiled_scene(int(np.ceil((extent + 0.35) / 0.15)) + 1))
        cfg = cfg.replace(
            "base",
            replace(
                cfg.base,
                x_range_m=(0.0, extent),
                y_range_m=(0.0, extent),
                spacing_m=0.06,
                heights_m=(0.30,),
            ),
        )
        cfg = cfg.replace("graph", replace(cfg.graph, pairs="retrieval", jobs=2))
        ws = tmp / f"scale{n}"
        capture_base.run_simulated(cfg, ws)
        t = time.perf_counter()
        build_graph.run(cfg, ws)
        times[n] = time.perf_counter() - t
        s = build_graph.summary(ws / "graph.h5")
        out(
            f"| {s['images']} | {s['pairs_tested']} | {s['edges']} | {s['components']} | "
            f"{times[n]:.1f} | {s['pairs_tested'] / s['images']:.1f} |"
        )
        if n == max(sizes):
            _, feats, _ = read_features(ws / "features.h5")
            bench_recall(feats)
    out()
    if len(times) == 2:
        a, b = sorted(times)
        out(f"Time ratio {b}/{a} images: {times[b] / times[a]:.2f}× (images ratio {b / a:.0f}×).")
        out()


# --- 6: approximate search recall against exact --------------------------------------------

_RECALL: list[str] = []


def bench_recall(feats: dict) -> None:
    rng = np.random.default_rng(1)
    everything = sorted(feats)
    held_out = set(rng.choice(len(everything), 5, replace=False).tolist())
    # the query images are left out of the base: a base descriptor's nearest is itself
    names = [n for k, n in enumerate(everything) if k not in held_out]
    descs = [feats[n].descriptors for n in names]
    total = sum(len(d) for d in descs)
    queries = [feats[everything[k]].descriptors[:1000] for k in sorted(held_out)]
    Q = np.concatenate(queries)
    rows = []
    exact = VoteIndex.build(descs, names, IndexConfig())
    t = time.perf_counter()
    _, Ie = exact.search(Q, 5)
    te = (time.perf_counter() - t) * 1e3 / len(queries)
    top_e = [exact.query(q, top=1)[0][0] for q in queries]
    rows.append(("exact", 0.0, te, 1.0, 1.0, 1.0))
    for kind, extra in (("ivf", {}), ("hnsw", {})):
        t = time.perf_counter()
        idx = VoteIndex.build(descs, names, IndexConfig(kind=kind, **extra))
        tb = time.perf_counter() - t
        t = time.perf_counter()
        _, Ia = idx.search(Q, 5)
        ta = (time.perf_counter() - t) * 1e3 / len(queries)
        r1 = float(np.mean(Ia[:, 0] == Ie[:, 0]))
        r5 = float(np.mean([len(set(a) & set(b)) / 5 for a, b in zip(Ia, Ie, strict=True)]))
        top = [idx.query(q, top=1)[0][0] for q in queries]
        rows.append((kind, tb, ta, r1, r5, float(np.mean(np.array(top) == np.array(top_e)))))
    _RECALL.append(f"## Approximate search against exact ({total} SIFT descriptors)")
    _RECALL.append("")
    _RECALL.append(
        "Real RootSIFT descriptors of the 400-image base less 5 held-out images, whose 1000"
    )
    _RECALL.append(
        "strongest descriptors each are the queries; k = 5; recall@k = share of the exact k"
    )
    d = IndexConfig()
    _RECALL.append(f"neighbours found. Defaults: ivf nprobe {d.ivf_nprobe}, hnsw M {d.hnsw_m}, "
                   f"efSearch {d.hnsw_ef_search}.")  # fmt: skip
    _RECALL.append("")
    _RECALL.append("| index | build s | search ms/query | recall@1 | recall@5 | same top-1 image |")
    _RECALL.append("|---|---|---|---|---|---|")
    for kind, tb, ta, r1, r5, same in rows:
        _RECALL.append(f"| {kind} | {tb:.1f} | {ta:.1f} | {r1:.3f} | {r5:.3f} | {same:.2f} |")
    _RECALL.append("")


# --- 7: the paper's descriptor against SIFT ----------------------------------------------


def bench_paper_vs_sift(ws_paper: Path, tmp: Path) -> None:
    cfg0 = load_config(PAPER)
    scene = Scene.from_config(cfg0.scene)
    photos = scene.photo_polygons()
    base = read_base(ws_paper / "base.h5")
    ov = overlap_truth(base, scene)
    renderer = Renderer(scene, cfg0.camera)
    rng = np.random.default_rng(2024)
    views = []
    K, size = cfg0.camera.K, cfg0.camera.size
    while len(views) < 50:
        w_T_c = look_down_pose(
            (rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.27, 0.36)),
            yaw_deg=rng.uniform(-180, 180),
            tilt_deg=rng.uniform(0, 10),
            tilt_azimuth_deg=rng.uniform(0, 360),
        )
        F = plane_footprint(K, w_T_c, *size)
        if covered_area(F, photos) >= 0.25 * polygon_area(F):
            views.append((F, renderer.render(w_T_c)))
    out("## The paper's descriptor (Harris + local jet) against SIFT and ORB")
    out()
    out("Simulated paper base (35 views, 640×480), exhaustive pairs; ground truth = the")
    out("photographed area both views see. Recall over pairs sharing > 5 %, precision = edges")
    out("whose views share photographed area. Retrieval: 50 unseen random views (any yaw),")
    out("top-1 shares > 1 % photographed area with the query.")
    out()
    out("| descriptor | dim | build-graph s (jobs 2) | edges | recall | precision | "
        "top-1 retrieval | query ms (extract + vote) |")  # fmt: skip
    out("|---|---|---|---|---|---|---|---|")
    for kind in ("sift", "paper", "orb"):
        ws = tmp / f"cmp_{kind}"
        ws.mkdir()
        shutil.copy(ws_paper / "base.h5", ws / "base.h5")
        cfg = cfg0.replace("features", replace(cfg0.features, kind=kind))
        cfg = cfg.replace("graph", replace(cfg.graph, jobs=2))
        t = time.perf_counter()
        build_graph.run(cfg, ws)
        tb = time.perf_counter() - t
        index_stage.run(cfg, ws)
        g = build_graph.read_graph(ws / "graph.h5")
        edges = set(zip(g.edge_i.tolist(), g.edge_j.tolist(), strict=True))
        pos = {p for p, o in ov.items() if o > 0.05}
        recall = len(pos & edges) / max(len(pos), 1)
        precision = sum(ov[e] > 0 for e in edges) / max(len(edges), 1)
        index = index_stage.open_index(ws / "index.h5")
        hits, qts = 0, []
        for F, img in views:
            t = time.perf_counter()
            res = index.query_image(img, top=1)
            qts.append((time.perf_counter() - t) * 1e3)
            if not res:
                continue
            name = res[0][0]
            Fb = plane_footprint(base.K[name], base.ground_truth_w_T_c[name], *base.size(name))
            both = clip_convex(F, Fb)
            hits += len(both) >= 3 and covered_area(both, photos) > 0.01 * polygon_area(F)
        dim = index.votes.descriptors.shape[1] * (8 if kind == "orb" else 1)
        out(
            f"| {kind} | {dim}{' bits' if kind == 'orb' else ''} | {tb:.1f} | {len(edges)} | "
            f"{recall:.3f} | {precision:.3f} | {hits}/50 | {stats(qts)} |"
        )
    out()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="skip the 400-image runs")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the 10-photo build")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "BENCHMARKS-graph-index.md")
    ap.add_argument(
        "--sections",
        default="extract,photos,query,compare,scaling",
        help="comma-separated subset of extract, photos, query, compare, scaling",
    )
    a = ap.parse_args()
    todo = set(a.sections.split(","))
    import logging

    logging.getLogger("vismem").setLevel(logging.ERROR)
    from vismem import progress

    progress.set_enabled(False)
    out("# build-graph and index: benchmark figures")
    out()
    out(f"Machine: {machine()}.")
    flag = " --quick" if a.quick else ""
    out(f"Command: `.venv/bin/python benchmarks/bench_graph_index.py{flag}`")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    out(f"Load average at the start (1, 5, 15 min): {load}.")
    out("(min / median / max where repeated).")
    out()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ws = paper_base(tmp)
        build_graph.run(load_config(PAPER), ws)
        if "extract" in todo:
            bench_extract_match(ws)
        if "photos" in todo:
            bench_photo_base(tmp, a.repeats)
        if "query" in todo:
            bench_query(ws)
        if "compare" in todo:
            bench_paper_vs_sift(ws, tmp)
        if "scaling" in todo:
            bench_scaling(tmp, (100,) if a.quick else (100, 400))
    LINES.extend(_RECALL)
    for line in _RECALL:
        print(line)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    out(f"Load average at the end (1, 5, 15 min): {load} (other work shares these 2 cores;")
    out("a load above ~2 inflates every time above).")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(LINES).rstrip() + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
