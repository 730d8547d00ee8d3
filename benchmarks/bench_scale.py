"""Scaling of build-graph and index with the number of base images (issue 13).

Simulated bases of 100, 400, 1600 (and, with ``--big``, 6400) images: the tiled photo scene
of ``bench_graph_index.py`` grown with the base (a larger plane, more photos, the same
density: a view every 0.06 m at 0.3 m, 640×480). For each size:

- ``vismem build-graph --pairs retrieval --jobs J`` and ``vismem index`` as commands, with
  their wall time and peak memory (resident set of the command and all its worker
  processes together, sampled every 0.2 s). The graph is the one a user gets: retrieval's
  top_k pairs (``graph.expand`` off, the default); ``--expand`` measures the expansion
  through verified neighbours instead;
- the edges an exhaustive graph would have with ≥ 50 inliers, and the share of them the
  retrieval graph keeps (target ≥ 95 %), up to 1600 images. Exhaustive matching of 1600
  images is 1.3 million pairs (hours on 2 cores), so the reference verifies, with
  build-graph's own matcher and seeds, every pair whose two views' footprints on the plane
  overlap at all (ground truth, used only to score): a pair that sees no common plane
  cannot have 50 inliers of a correct homography. At 100 images the benchmark also runs
  the true exhaustive build-graph (all 4950 pairs) and checks that it has no ≥ 50-inlier
  edge outside the overlapping pairs, and build-graph with the other selection
  (``graph.expand`` on when the main graph has it off, and the reverse), up to
  ``--variant-up-to`` images (100 by default: the expansion takes over 26 min at 400);
- per graph: the reference pairs the selection tested (pair recall, independent of the
  graph's checks) and kept as edges, and the edge precision (an edge is true when its
  homography moves its inliers within 5 px of the true plane homography).

Growth exponents: least-squares slope of log(time) and log(memory) against log(images).
Target: exponent ≤ 1.1 for build-graph with ``--pairs retrieval``.

Run: ``.venv/bin/python benchmarks/bench_scale.py [--sizes 100,400,1600] [--big]
[--jobs N] [--expand]``. Writes the ``scaling`` section of benchmarks/results.json and
docs/BENCHMARKS-scale.md (``scaling_distinct``, docs/BENCHMARKS-scale-distinct.md with
``--scene distinct``); a run whose largest base is under 1600 images (``make bench``'s bounded
run: 100 and 400) writes ``scaling_upto400`` and docs/BENCHMARKS-scale-upto400.md instead, so
that it never replaces the full grid's figures. The default sizes take about 15–25 minutes
on 2 cores; ``--big`` adds 6400 images (retrieval only, no edge check; about as long again, or
more).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import results  # noqa: E402

ROOT = HERE.parent
PAPER = ROOT / "configs" / "paper.yaml"
OUT_MD = ROOT / "docs" / "BENCHMARKS-scale.md"
VISMEM = [sys.executable, "-m", "vismem"]
STRONG = 50  # inliers of an edge the retrieval graph must keep
#: row-key prefix of the variant graph, by its graph.expand
ALT = {False: "seeds_only", True: "expanded"}
SELECTION = {False: "retrieval alone (graph.expand off)", True: "retrieval + expansion"}


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    return kids


def _tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants."""
    kids, todo, total = _children(), [pid], 0
    while todo:
        p = todo.pop()
        todo.extend(kids.get(p, []))
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            pass
    return total


def run_measured(cmd: list[str], timeout: float) -> tuple[float, int, str]:
    """(wall seconds, peak resident bytes of the process tree, stdout) of ``cmd``."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = [0]
    done = threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            done.wait(0.2)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    finally:
        done.set()
        th.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
    return time.perf_counter() - t, peak[0], out


def procedural_picture(seed: tuple[int, ...], size: int = 400) -> np.ndarray:
    """A grey picture of random shapes (ellipses, polygons, strokes) on a smooth background,
    different for every seed: content that no other tile repeats."""
    import cv2

    rng = np.random.default_rng([13, *seed])
    g = rng.uniform(0, 1, (6, 6)).astype(np.float32)
    img = 90 + 70 * cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC)
    for _ in range(160):
        grey = float(rng.uniform(0, 255))
        kind = int(rng.integers(3))
        cx, cy = rng.uniform(0, size, 2)
        r = rng.uniform(3, 35)
        if kind == 0:
            axes = (int(r), int(r * rng.uniform(0.3, 1)))
            angle = float(rng.uniform(0, 180))
            cv2.ellipse(img, (int(cx), int(cy)), axes, angle, 0, 360, grey, -1, cv2.LINE_AA)
        elif kind == 1:
            k = int(rng.integers(3, 6))
            pts = (np.array([cx, cy]) + rng.uniform(-r, r, (k, 2))).astype(np.int32)
            cv2.fillPoly(img, [pts], grey, cv2.LINE_AA)
        else:
            end = (np.array([cx, cy]) + rng.uniform(-2 * r, 2 * r, 2)).astype(int)
            width = int(rng.integers(1, 5))
            cv2.line(img, (int(cx), int(cy)), tuple(end.tolist()), grey, width, cv2.LINE_AA)
    return np.clip(cv2.GaussianBlur(img, (0, 0), 0.8), 0, 255).astype(np.uint8)


def distinct_scene(n_side: int, folder: Path):
    """tiled_scene's grid (same pitch, width and density), each tile a different procedural
    picture (written to ``folder``): the scaling base without repeated content."""
    import cv2

    from vismem.sim.scene import PhotoPlacement, SceneConfig

    folder.mkdir(parents=True, exist_ok=True)
    photos = []
    for r in range(n_side):
        for c in range(n_side):
            path = folder / f"tile_{r:03d}_{c:03d}.png"
            if not path.exists():
                cv2.imwrite(str(path), procedural_picture((r, c)))
            photos.append(PhotoPlacement(str(path), (0.15 * c, 0.15 * r), 0.14, 0.0))
    return SceneConfig(photos=tuple(photos), margin_m=0.05)


def scale_config(n: int, scene: str = "tiled", folder: Path | None = None):
    """The scene (``tiled``: bench_graph_index's eight photos cycled; ``distinct``: a
    different picture per tile, written to ``folder``) and base grid of ``n`` (a square
    number of) images."""
    from bench_graph_index import tiled_scene

    from vismem.config import load_config

    side = int(round(np.sqrt(n)))
    extent = 0.06 * (side - 1)
    cfg = load_config(PAPER)
    n_side = int(np.ceil((extent + 0.35) / 0.15)) + 1
    sc = tiled_scene(n_side) if scene == "tiled" else distinct_scene(n_side, folder)
    cfg = cfg.replace("scene", sc)
    return cfg.replace(
        "base",
        replace(cfg.base, x_range_m=(0.0, extent), y_range_m=(0.0, extent), spacing_m=0.06,
                heights_m=(0.30,)),
    )  # fmt: skip


def overlapping_pairs(base) -> list[tuple[int, int]]:
    """Pairs (i < j) whose footprints on the plane overlap (ground truth; scoring only)."""
    from vismem.sim.camera import clip_convex, plane_footprint

    F = [plane_footprint(base.K[m], base.ground_truth_w_T_c[m], *base.size(m)) for m in base.names]
    lo = np.array([f.min(axis=0) for f in F])
    hi = np.array([f.max(axis=0) for f in F])
    out = []
    for i in range(len(F)):
        cand = np.nonzero(np.all(lo[i + 1 :] < hi[i], axis=1) & np.all(hi[i + 1 :] > lo[i], axis=1))
        for j in cand[0] + i + 1:
            if len(clip_convex(F[i], F[int(j)])) >= 3:
                out.append((i, int(j)))
    return out


def strong_reference(ws: Path, cfg, jobs: int) -> tuple[set, int]:
    """Edges with ≥ STRONG inliers among the overlapping pairs, verified as build-graph does
    (same matcher, same per-pair seeds, one thread per process)."""
    from vismem.base import read_base
    from vismem.executors import LocalExecutor
    from vismem.stages.build_graph import _match_task, pair_seed

    base = read_base(ws / "base.h5", images=False)
    pairs = overlapping_pairs(base)
    tasks = [(str(ws / "features.h5"), i, j, cfg.matching, pair_seed(cfg.graph.seed, i, j))
             for i, j in pairs]  # fmt: skip
    strong = set()
    with LocalExecutor(jobs, chunksize=16) as ex:
        for res in ex.map(_match_task, tasks, single_thread=True):
            if res[5] and len(res[3]) >= STRONG:
                strong.add((res[0], res[1]))
    return strong, len(pairs)


def edge_truth_counts(ws: Path, graph: Path) -> tuple[int, int]:
    """(true, false) edges of ``graph``: true when the edge's homography moves its inliers
    within 5 px (median) of the true plane homography (bench_repeated's measure)."""
    from vismem.base import read_base
    from vismem.features import FeatureReader
    from vismem.sim.repeated import edge_truth
    from vismem.stages.build_graph import read_graph

    base = read_base(ws / "base.h5", images=False)
    g = read_graph(graph)
    n_true = 0
    with FeatureReader(ws / "features.h5") as feats:
        for e in range(len(g.edge_i)):
            a, b = g.names[g.edge_i[e]], g.names[g.edge_j[e]]
            ok, _ = edge_truth(
                g.i_G_j[e], base.K[a], base.ground_truth_w_T_c[a], base.K[b],
                base.ground_truth_w_T_c[b], feats[b].keypoints_uv[g.matches(e)[:, 1]],
            )  # fmt: skip
            n_true += ok
    return n_true, len(g.edge_i) - n_true


def graph_timing(path: Path, prefix: str = "graph") -> dict:
    """Where build-graph's time went, from the graph's own ``timing/``: the loop check and the
    parent's share of the conflicting-observation check (seconds), and the pairs' matching
    summed over the workers (CPU seconds)."""
    import h5py

    with h5py.File(path, "r") as f:
        t = f["timing"]
        return {
            f"{prefix}_loops_s": float(t.attrs.get("seconds_loops", np.nan)),
            f"{prefix}_conflicting_s": float(t.attrs.get("seconds_conflicting", np.nan)),
            f"{prefix}_match_cpu_s": float(t["pair_seconds"][:].sum()),
        }


def tested_pairs(path: Path) -> set:
    from vismem.stages.build_graph import read_graph

    g = read_graph(path)
    return set(zip(g.pairs["i"].tolist(), g.pairs["j"].tolist(), strict=True))


def graph_edges(path: Path, min_inliers: int = 0) -> set:
    from vismem.stages.build_graph import read_graph

    g = read_graph(path)
    keep = g.inliers >= min_inliers
    return set(zip(g.edge_i[keep].tolist(), g.edge_j[keep].tolist(), strict=True))


def fit_exponent(ns, ys) -> float | None:
    pts = [(n, y) for n, y in zip(ns, ys, strict=True) if y]
    if len(pts) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


#: a run up to this many images is the issue's grid; a smaller one (``make bench``'s bounded
#: run) has its own section and page, so that it never replaces the full grid's figures
FULL_GRID = 1600


def section_of(scene: str, sizes: list[int], big: bool) -> tuple[str, str]:
    """The results.json section and the docs page (stem) of a run of these sizes: the full
    grid's ``scaling[_distinct]`` / ``BENCHMARKS-scale[-distinct]``, or with ``_upto{N}``
    for a run whose largest base is N < 1600 (an exponent is fitted within one run only)."""
    top = 6400 if big else max(sizes, default=FULL_GRID)
    section = "scaling" if scene == "tiled" else f"scaling_{scene}"
    stem = "BENCHMARKS-scale" + ("" if scene == "tiled" else f"-{scene}")
    if top < FULL_GRID:
        section, stem = f"{section}_upto{top}", f"{stem}-upto{top}"
    return section, stem


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="100,400,1600")
    ap.add_argument("--big", action="store_true", help="add 6400 images (retrieval only)")
    ap.add_argument("--check-up-to", type=int, default=1600, help="edge check up to this size")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument(
        "--expand",
        action="store_true",
        help="main graph with graph.expand on (default: off, the default config)",
    )
    ap.add_argument("--variant-up-to", type=int, default=100,
                    help="also build the other selection (expand on/off) up to this "
                    "size")  # fmt: skip
    ap.add_argument("--exhaustive-up-to", type=int, default=100,
                    help="build the true exhaustive graph at the smallest size if it has at "
                    "most this many images (n²/2 pairs)")  # fmt: skip
    ap.add_argument("--timeout", type=float, default=3600, help="per command, seconds")
    ap.add_argument(
        "--scene",
        choices=["tiled", "distinct"],
        default="tiled",
        help="tiled: eight photos cycled (repeated content; section `scaling`); "
        "distinct: a different procedural picture per tile (`scaling_distinct`)",
    )
    ap.add_argument("--out", type=Path, default=None)  # fmt: skip
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--append", action="store_true",
                    help="keep the rows of other sizes already in results.json (a run split in "
                    "parts; each row keeps its own load)")  # fmt: skip
    ap.add_argument("--report-only", action="store_true",
                    help="measure nothing: rewrite the targets and docs/BENCHMARKS-scale.md "
                    "from the rows in results.json (--sizes: the sizes the run meant to "
                    "measure)")  # fmt: skip
    a, _ = ap.parse_known_args()
    a.section, stem = section_of(a.scene, [int(x) for x in a.sizes.split(",") if x], a.big)
    if a.out is None:
        a.out = OUT_MD.with_name(f"{stem}.md")
    if a.report_only:
        section = json.loads(results.RESULTS.read_text())[a.section]
        rows = section["rows"]
        sizes = {int(x) for x in a.sizes.split(",") if x} | {r["images"] for r in rows}
        report(a, rows, sorted(sizes), command=section["command"], date=section["date"])
        return 0
    import logging

    from vismem import progress
    from vismem.stages import capture_base

    logging.getLogger("vismem").setLevel(logging.ERROR)
    progress.set_enabled(False)
    sizes = [int(s) for s in a.sizes.split(",") if s]
    if a.big:
        sizes.append(6400)
    rows = []
    if a.append and results.RESULTS.exists():
        previous = json.loads(results.RESULTS.read_text()).get(a.section, {}).get("rows", [])
        rows = [r for r in previous if r["images"] not in sizes]
        sizes = sorted({r["images"] for r in rows} | set(sizes))
    with tempfile.TemporaryDirectory(prefix="vismem-scale-") as d:
        tmp = Path(d)
        for n in sizes:
            if any(r["images"] == n for r in rows):
                continue
            row = {"images": n, "expand": a.expand, "load_before": results.load()}
            cfg = scale_config(n, a.scene, tmp / "pictures")
            ws = tmp / f"base{n}"
            t = time.perf_counter()
            capture_base.run_simulated(cfg, ws)
            row["capture_s"] = time.perf_counter() - t
            cfg_file = tmp / f"scale{n}.yaml"
            gcfg = cfg.replace("graph", replace(cfg.graph, pairs="retrieval", expand=a.expand))
            cfg_file.write_text(gcfg.to_yaml())
            cmd = VISMEM + ["build-graph", "-w", str(ws), "-c", str(cfg_file), "--jobs",
                            str(a.jobs), "--pairs", "retrieval", "--json", "-q"]  # fmt: skip
            try:
                wall, peak, out = run_measured(cmd, a.timeout)
            except subprocess.TimeoutExpired:
                row["not_measured"] = f"build-graph took more than {a.timeout:.0f} s"
                rows.append(row)
                print(f"{n} images: {row['not_measured']}", flush=True)
                break
            s = json.loads(out)
            row.update(graph_s=wall, graph_peak_mb=peak / 2**20, pairs=s["pairs_tested"],
                       edges=s["edges"], components=s["components"],
                       pairs_rounds=s.get("pairs_rounds"),
                       **graph_timing(ws / "graph.h5"))  # fmt: skip
            cmd = VISMEM + ["index", "-w", str(ws), "-c", str(cfg_file), "--json", "-q"]
            try:
                wall, peak, _ = run_measured(cmd, a.timeout)
                row.update(index_s=wall, index_peak_mb=peak / 2**20)
            except (subprocess.TimeoutExpired, RuntimeError) as e:
                row["index_not_measured"] = str(e).splitlines()[0][:200]
            if n <= a.check_up_to:
                t = time.perf_counter()
                strong, n_overlap = strong_reference(ws, gcfg, a.jobs)
                edges = graph_edges(ws / "graph.h5")
                kept = strong & edges
                n_true, n_false = edge_truth_counts(ws, ws / "graph.h5")
                row.update(overlapping_pairs=n_overlap, strong_edges=len(strong),
                           strong_tested=len(strong & tested_pairs(ws / "graph.h5")),
                           strong_kept=len(kept), strong_share=len(kept) / max(len(strong), 1),
                           edges_true=n_true, edges_false=n_false,
                           precision=n_true / max(n_true + n_false, 1),
                           check_s=time.perf_counter() - t)  # fmt: skip
                variants = []
                if n <= a.variant_up_to:
                    # the other selection: retrieval alone (graph.expand off) beside the
                    # expansion, or the expansion beside retrieval alone
                    tag = ALT[not a.expand]
                    alt_file = tmp / f"{tag}{n}.yaml"
                    alt_file.write_text(
                        gcfg.replace("graph", replace(gcfg.graph, expand=not a.expand)).to_yaml()
                    )
                    variants.append((tag, alt_file, "retrieval"))
                if n == min(sizes) and n <= a.exhaustive_up_to:
                    # the true exhaustive graph once: nothing strong outside overlapping pairs
                    variants.append(("exhaustive", cfg_file, "exhaustive"))
                variant_edges = {}
                if variants:
                    for tag, cfile, mode in variants:
                        other = tmp / f"{tag}{n}"
                        other.mkdir()
                        # the same base and features (reused, not extracted again)
                        (other / "base.h5").symlink_to(ws / "base.h5")
                        shutil.copy(ws / "features.h5", other / "features.h5")
                        ecmd = VISMEM + ["build-graph", "-w", str(other), "-c", str(cfile),
                                         "--jobs", str(a.jobs), "--pairs", mode, "--json",
                                         "-q"]  # fmt: skip
                        try:
                            wall, _, out = run_measured(ecmd, a.timeout)
                        except subprocess.TimeoutExpired:
                            row[f"{tag}_not_measured"] = f"more than {a.timeout:.0f} s"
                            continue
                        row.update(graph_timing(other / "graph.h5", tag))
                        o_edges = variant_edges[tag] = graph_edges(other / "graph.h5")
                        o_strong = graph_edges(other / "graph.h5", STRONG)
                        o_true, o_false = edge_truth_counts(other, other / "graph.h5")
                        row.update({
                            f"{tag}_s": wall, f"{tag}_pairs": json.loads(out)["pairs_tested"],
                            f"{tag}_edges": len(o_edges), f"{tag}_strong": len(o_strong),
                            f"{tag}_strong_kept": len(strong & o_edges),
                            f"{tag}_strong_tested": len(strong & tested_pairs(other / "graph.h5")),
                            f"{tag}_precision": o_true / max(o_true + o_false, 1),
                        })  # fmt: skip
                        if tag == "exhaustive":
                            row.update(
                                exhaustive_strong_outside_overlap=len(o_strong - strong),
                                overlap_strong_not_exhaustive=len(strong - o_strong),
                                # the issue's own measure: the exhaustive graph's ≥ 50-inlier
                                # edges that the retrieval graph has too
                                exhaustive_strong_in_retrieval=len(o_strong & edges),
                            )
                            for vt, ve in variant_edges.items():
                                if vt != tag:
                                    row[f"exhaustive_strong_in_{vt}"] = len(o_strong & ve)
            row["load_after"] = results.load()
            rows.append(row)
            rows.sort(key=lambda r: r["images"])
            print(json.dumps(row), flush=True)
            for p in ws.glob("*.h5"):  # keep the disk use bounded
                p.unlink()
            # recorded after every size: a run stopped later keeps what it measured
            report(a, rows, sizes)
    report(a, rows, sizes)
    return 0


def report(
    a, rows: list[dict], sizes: list[int], command: str | None = None, date: str | None = None
) -> None:
    done = {r["images"] for r in rows}
    measured = [r for r in rows if "graph_s" in r]
    ns = [r["images"] for r in measured]
    exps = {
        "graph_time": fit_exponent(ns, [r["graph_s"] for r in measured]),
        "graph_memory": fit_exponent(ns, [r["graph_peak_mb"] for r in measured]),
        "index_time": fit_exponent(ns, [r.get("index_s") for r in measured]),
        "index_memory": fit_exponent(ns, [r.get("index_peak_mb") for r in measured]),
    }
    checked = [r for r in measured if "strong_share" in r]
    worst = min((r["strong_share"] for r in checked), default=None)
    loads = [x for r in rows for x in (r["load_before"][0], r.get("load_after", [0])[0])]
    not_measured = [
        f"{r['images']} images: {r['not_measured']}" for r in rows if "not_measured" in r
    ]
    not_measured += [f"{n} images: not reached (run stopped or still running)"
                     for n in sizes if n not in done]  # fmt: skip
    if 6400 not in sizes:
        not_measured.append("6400 images: not run by default (`--big`; retrieval only)")
    e = exps["graph_time"]
    main_sel = "; ".join(sorted({SELECTION[r.get("expand", True)] for r in measured})) or "—"
    targets = [
        results.target(
            f"build-graph --pairs retrieval ({main_sel}), {'→'.join(map(str, ns))} images: "
            "time exponent, while keeping ≥ 95 % of the ≥ 50-inlier edges",
            "≤ 1.1", (f"{e:.2f} (load {min(loads):.1f}–{max(loads):.1f})" if e else "—")
            + ("" if worst is None else f"; edges kept: at worst {100 * worst:.1f} %"),
            None if e is None else e <= 1.1 and worst is not None and worst >= 0.95,
            "; ".join(not_measured),
        ),
        results.target(
            f"retrieval graph ({main_sel}) keeps the ≥ {STRONG}-inlier edges (checked up to "
            f"{max((r['images'] for r in checked), default=0)} images)", "≥ 95 %",
            ", ".join(f"{r['images']}: {100 * r['strong_share']:.1f} % of {r['strong_edges']}"
                      + (f" ({100 * r['strong_tested'] / r['strong_edges']:.1f} % tested)"
                         if "strong_tested" in r else "")
                      + "".join(f"; {SELECTION[x]}: "
                                f"{100 * v['strong_kept'] / r['strong_edges']:.1f} %"
                                for x, v in selections(r).items()
                                if x != r.get("expand", True))
                      + (f"; the exhaustive graph keeps {r['exhaustive_strong_kept']}"
                         if "exhaustive_strong_kept" in r else "")
                      for r in checked) or "—",
            None if worst is None else worst >= 0.95,
            "kept = an edge of the graph after its checks (issue 14), which also reject true "
            "edges: the exhaustive graph's share bounds any selection's",
        ),
        *exhaustive_target(checked),
        precision_target(checked),
        *variant_exponent_target(checked),
    ]  # fmt: skip
    data = {"jobs": a.jobs, "rows": rows, "exponents": exps, "not_measured": not_measured}
    if not a.no_record:
        results.record(a.section, data, targets, command=command, date=date)
    write_md(a, rows, exps, not_measured, loads, command)


def exhaustive_target(checked: list[dict]) -> list[dict]:
    """The issue's own wording: the exhaustive graph's ≥ 50-inlier edges (false ones from
    the scene's repeated photos included) that the retrieval graph has, where the
    exhaustive graph was built (the smallest base)."""
    ex = [r for r in checked if "exhaustive_strong_in_retrieval" in r]
    if not ex:
        return []
    r = ex[0]
    share = r["exhaustive_strong_in_retrieval"] / max(r["exhaustive_strong"], 1)
    return [
        results.target(
            f"retrieval graph has the exhaustive graph's ≥ {STRONG}-inlier edges "
            f"({r['images']} images)",
            "≥ 95 %",
            f"{100 * share:.1f} % of {r['exhaustive_strong']} "
            f"({r['exhaustive_strong_outside_overlap']} of them join views that do not overlap)"
            + "".join(
                f"; {SELECTION[x]}: {100 * r[k] / max(r['exhaustive_strong'], 1):.1f} %"
                for x in (False, True)
                if (k := f"exhaustive_strong_in_{ALT[x]}") in r
            ),
            share >= 0.95,
            "exhaustive matching of the larger bases is not run (hours)",
        )
    ]


def variant_exponent_target(checked: list[dict]) -> list[dict]:
    """The other selection's time exponent and edges kept, where it was built on two sizes
    or more (the expansion beside the default, or the reverse)."""
    rows = [r for r in checked if len(selections(r)) == 2]
    if len(rows) < 2:
        return []
    x = not rows[0].get("expand", True)
    sel = [selections(r)[x] for r in rows]
    e = fit_exponent([r["images"] for r in rows], [v["graph_s"] for v in sel])
    worst = min(v["strong_kept"] / r["strong_edges"] for r, v in zip(rows, sel, strict=True))
    times = ", ".join(f"{v['graph_s']:.0f} s" for v in sel)
    pairs = ", ".join(str(v["pairs"]) for v in sel)
    return [
        results.target(
            f"build-graph --pairs retrieval ({SELECTION[x]}), "
            f"{'→'.join(str(r['images']) for r in rows)} images: time exponent, while keeping "
            "≥ 95 % of the ≥ 50-inlier edges",
            "≤ 1.1",
            f"{e:.2f} ({times}; pairs {pairs}); edges kept: at worst {100 * worst:.1f} %",
            e <= 1.1 and worst >= 0.95,
        )
    ]


def selections(r: dict) -> dict[bool, dict]:
    """The row's graphs by their graph.expand: the main one and, where built, the variant
    (rows recorded before the option existed were built with the expansion on)."""
    main = r.get("expand", True)
    out = {main: {k: r.get(k) for k in ("precision", "strong_kept", "strong_tested", "pairs",
                                        "edges", "graph_s")}}  # fmt: skip
    tag = ALT[not main]
    if f"{tag}_precision" in r:
        out[not main] = {"precision": r[f"{tag}_precision"],
                         "strong_kept": r[f"{tag}_strong_kept"],
                         "strong_tested": r.get(f"{tag}_strong_tested"),
                         "pairs": r[f"{tag}_pairs"], "edges": r[f"{tag}_edges"],
                         "graph_s": r[f"{tag}_s"]}  # fmt: skip
    return out


def precision_target(checked: list[dict]) -> dict:
    """The expansion must not cost the graph its precision: that of the pairs retrieval
    alone picks (graph.expand off), on the same base, is the reference."""
    both = [(r, selections(r)) for r in checked if len(selections(r)) == 2]
    measured = "; ".join(
        f"{r['images']}: expansion {sel[True]['precision']:.3f}, retrieval alone "
        f"{sel[False]['precision']:.3f}"
        + (f", exhaustive {r['exhaustive_precision']:.3f}" if "exhaustive_precision" in r else "")
        for r, sel in both
    )  # fmt: skip
    met = None if not both else all(sel[True]["precision"] >= sel[False]["precision"]
                                     for _, sel in both)  # fmt: skip
    return results.target(
        "the expansion's edge precision (homography within 5 px of the truth)",
        "≥ that of retrieval alone (graph.expand off)",
        measured or "—",
        met,
        "" if both else "the expansion and retrieval alone were not both built on one base",
    )


def _f(x, fmt="{:.1f}") -> str:
    return "—" if x is None else fmt.format(x)


def write_md(a, rows, exps, not_measured, loads, command: str | None = None) -> None:
    from vismem.config import load_config

    m = results.machine()
    lines = [
        "# Scaling of build-graph and index"
        + (" (scene: a different picture per tile)" if a.scene == "distinct" else ""),
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB; versions "
        f"{m['versions']}. Command: `{command or ' '.join(['.venv/bin/python', *sys.argv])}`"
        "; load average (1 min) "
        f"{min(loads):.2f}–{max(loads):.2f} during the run (the machine is shared).",
        "",
        "Graph of each row: "
        + ("; ".join(sorted({SELECTION[r.get("expand", True)] for r in rows})) or "—")
        + f", top_k {load_config(PAPER).graph.top_k}; the other selection where it was built "
        "is given below the table.",
        "",
        "| images | pairs tested (rounds) | edges | components | build-graph s | peak MB | "
        "index s | index peak MB | ≥ 50-inlier pairs tested | ≥ 50-inlier edges kept | "
        "edge precision |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "graph_s" not in r:
            lines.append(f"| {r['images']} | not measured: {r['not_measured']} |||||||||")
            continue
        kept = (f"{r['strong_kept']} / {r['strong_edges']} ({100 * r['strong_share']:.1f} %)"
                if "strong_share" in r else "not checked")  # fmt: skip
        tested = (f"{r['strong_tested']} ({100 * r['strong_tested'] / r['strong_edges']:.1f} %)"
                  if "strong_tested" in r else "—")  # fmt: skip
        rounds = "+".join(map(str, r.get("pairs_rounds") or []))
        lines.append(
            f"| {r['images']} | {r['pairs']}{f' ({rounds})' if rounds else ''} | {r['edges']} | "
            f"{r['components']} | {r['graph_s']:.1f} | {r['graph_peak_mb']:.0f} | "
            f"{_f(r.get('index_s'))} | {_f(r.get('index_peak_mb'), '{:.0f}')} | {tested} | "
            f"{kept} | {_f(r.get('precision'), '{:.3f}')} |"
        )
    lines += [
        "",
        "Growth exponents (slope of log y against log images): build-graph time "
        f"{_f(exps['graph_time'], '{:.2f}')}, memory {_f(exps['graph_memory'], '{:.2f}')}; "
        f"index time {_f(exps['index_time'], '{:.2f}')}, memory "
        f"{_f(exps['index_memory'], '{:.2f}')}.",
        "",
    ]
    lines += [
        "Pairs tested: retrieval's top_k per image, then each round of the expansion through "
        "verified neighbours (graph.expand). ≥ 50-inlier pairs: the overlapping pairs that "
        "build-graph's matcher accepts with ≥ 50 inliers (the reference); *tested* counts "
        "those the selection matched, *kept* those that are edges of the graph after its "
        "checks (issue 14). Edge precision: edges whose homography moves its inliers within "
        "5 px (median) of the true plane homography.",
        "",
    ]
    for r in rows:
        sel = selections(r) if "strong_edges" in r else {}
        if len(sel) == 2:
            v = sel[not r.get("expand", True)]
            lines += [
                f"{SELECTION[not r.get('expand', True)].capitalize()} at {r['images']} images, "
                f"on the same base and features: {v['pairs']} pairs, {v['edges']} edges, "
                f"{v['strong_tested']} / {r['strong_edges']} ≥ 50-inlier pairs tested, "
                f"{v['strong_kept']} kept, precision {v['precision']:.3f} "
                f"({v['graph_s']:.1f} s).",
                "",
            ]
    ex = [r for r in rows if "exhaustive_s" in r]
    for r in ex:
        if "exhaustive_strong_in_retrieval" in r:
            lines += [
                f"The exhaustive graph at {r['images']} images: {r['exhaustive_edges']} edges, "
                f"precision {r['exhaustive_precision']:.3f}; of its {r['exhaustive_strong']} "
                f"edges with ≥ {STRONG} inliers the retrieval graph has "
                f"{r['exhaustive_strong_in_retrieval']} "
                f"({100 * r['exhaustive_strong_in_retrieval'] / max(r['exhaustive_strong'], 1):.1f}"
                " %).",
                "",
            ]
        lines += [
            f"Reference check at {r['images']} images: the exhaustive build-graph "
            f"({r['exhaustive_pairs']} pairs, {r['exhaustive_s']:.1f} s) has "
            f"{r['exhaustive_strong']} edges with ≥ {STRONG} inliers, "
            f"{r['exhaustive_strong_outside_overlap']} of them outside the "
            f"{r['overlapping_pairs']} overlapping pairs, and the overlapping-pair reference "
            f"has {r['overlap_strong_not_exhaustive']} the exhaustive graph lacks.",
            "",
        ]
    if not_measured:
        lines += ["Not measured: " + "; ".join(not_measured) + ".", ""]
    a.out.write_text("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
