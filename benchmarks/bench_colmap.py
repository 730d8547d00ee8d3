"""build-graph side by side with COLMAP (pycolmap), issue 13.

Same folder (the 10 overlapping 1100×850 photo views of ``bench_graph_index.py``), same
feature budget (2000 SIFT points an image), same machine, same thread budget (``--jobs``,
default every core): ``vismem build-graph --images DIR --jobs J`` against pycolmap's
``extract_features`` + ``match_exhaustive`` (CPU, ``num_threads`` J), each a fresh Python
process (both pay their start-up), in alternating order (vismem first on even repeats).
Edge agreement: the pairs vismem accepts against the pairs COLMAP verifies with ≥ 15
inliers (its default ``min_num_inliers``; vismem's ``matching.min_inliers`` is also 15).

Run: ``.venv/bin/python benchmarks/bench_colmap.py [--repeats 5] [--jobs N]`` (needs the
``bench`` extra: ``pip install -e '.[bench]'``, which ``make bench`` installs). Writes the
``colmap`` section of benchmarks/results.json and docs/BENCHMARKS-colmap.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import results  # noqa: E402

ROOT = HERE.parent
OUT_MD = ROOT / "docs" / "BENCHMARKS-colmap.md"
BUDGET = 2000
MIN_INLIERS = 15

# the COLMAP side, run in its own process: only pycolmap is imported
COLMAP_RUN = """
import json, sys, time, pycolmap
images, db, jobs, budget = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
t0 = time.perf_counter()
ex = pycolmap.FeatureExtractionOptions()
ex.use_gpu = False
ex.num_threads = jobs
ex.sift.max_num_features = budget
pycolmap.extract_features(db, images, extraction_options=ex, device=pycolmap.Device.cpu)
t1 = time.perf_counter()
m = pycolmap.FeatureMatchingOptions()
m.use_gpu = False
m.num_threads = jobs
pycolmap.match_exhaustive(db, matching_options=m, device=pycolmap.Device.cpu)
print(json.dumps({"extract_s": t1 - t0, "match_s": time.perf_counter() - t1}))
"""


def colmap_edges(db: Path, min_inliers: int) -> tuple[set, int]:
    """Pairs of image names COLMAP verified with ≥ ``min_inliers`` inliers, and the number of
    pairs it verified at all."""
    import pycolmap

    database = pycolmap.Database.open(str(db))
    try:
        names = {im.image_id: im.name for im in database.read_all_images()}
        pair_ids, geoms = database.read_two_view_geometries()
        edges, verified = set(), 0
        for pid, g in zip(pair_ids, geoms, strict=True):
            i, j = pycolmap.pair_id_to_image_pair(pid)
            n = len(g.inlier_matches)
            verified += n > 0
            if n >= min_inliers:
                edges.add(tuple(sorted((Path(names[i]).stem, Path(names[j]).stem))))
        return edges, verified
    finally:
        database.close()


def vismem_edges(graph: Path) -> set:
    from vismem.stages.build_graph import read_graph

    g = read_graph(graph)
    return {
        tuple(sorted((g.names[i], g.names[j])))
        for i, j in zip(g.edge_i.tolist(), g.edge_j.tolist(), strict=True)
    }


def run_vismem(folder: Path, ws: Path, jobs: int) -> tuple[float, dict]:
    cmd = [sys.executable, "-m", "vismem", "build-graph", "-w", str(ws), "--images", str(folder),
           "--jobs", str(jobs), "--json", "-q"]  # fmt: skip
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t, json.loads(res.stdout)


def run_colmap(folder: Path, db: Path, jobs: int) -> tuple[float, dict]:
    cmd = [sys.executable, "-c", COLMAP_RUN, str(folder), str(db), str(jobs), str(BUDGET)]
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t, json.loads(res.stdout.strip().splitlines()[-1])


def vismem_phases(graph: Path) -> dict:
    """build-graph's own timings: the stage, and of it the graph checks (the rest is
    extraction, matching and the artefacts' writing)."""
    import h5py

    with h5py.File(graph, "r") as f:
        t = f["timing"].attrs
        return {k: float(t[k]) for k in ("seconds", "seconds_conflicting", "seconds_loops")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5, help="pairs of alternating runs")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=OUT_MD)
    ap.add_argument("--no-record", action="store_true", help="do not write results.json")
    a, _ = ap.parse_known_args()
    try:
        import pycolmap
    except ImportError:
        print("bench_colmap: pycolmap is not installed (pip install -e '.[bench]'); skipped",
              file=sys.stderr)  # fmt: skip
        return 0
    from bench_graph_index import photo_folder

    rows = []
    with tempfile.TemporaryDirectory(prefix="vismem-colmap-") as d:
        tmp = Path(d)
        folder = photo_folder(tmp)
        names = sorted(p.stem for p in folder.glob("*.png"))
        for r in range(a.repeats):
            ws, db = tmp / f"ws{r}", tmp / f"colmap{r}.db"
            load0 = results.load()
            order = ("vismem", "colmap") if r % 2 == 0 else ("colmap", "vismem")
            t = {}
            for side in order:
                if side == "vismem":
                    t["vismem"], summary = run_vismem(folder, ws, a.jobs)
                else:
                    t["colmap"], colmap_phases = run_colmap(folder, db, a.jobs)
            ev, (ec, verified) = vismem_edges(ws / "graph.h5"), colmap_edges(db, MIN_INLIERS)
            rows.append({
                "order": list(order), "vismem_s": t["vismem"], "colmap_s": t["colmap"],
                "ratio": t["colmap"] / t["vismem"], "vismem_stage_s": summary["seconds"],
                "vismem_phases_s": vismem_phases(ws / "graph.h5"), "colmap_phases_s": colmap_phases,
                "vismem_edges": len(ev), "colmap_edges": len(ec), "both": len(ev & ec),
                "only_vismem": sorted(map(list, ev - ec)),
                "only_colmap": sorted(map(list, ec - ev)), "colmap_verified_pairs": verified,
                "load_before": load0, "load_after": results.load(),
            })  # fmt: skip
            print(f"run {r}: vismem {t['vismem']:.2f} s, colmap {t['colmap']:.2f} s, ratio "
                  f"{rows[-1]['ratio']:.2f}; edges {len(ev)} / {len(ec)} (both {len(ev & ec)}); "
                  f"load {load0[0]:.2f}", flush=True)  # fmt: skip
    ratio = results.stats([x["ratio"] for x in rows])
    sv = results.stats([x["vismem_s"] for x in rows])
    sc = results.stats([x["colmap_s"] for x in rows])
    last = rows[-1]
    diff = last["vismem_edges"] - last["colmap_edges"]
    loads = [x["load_before"][0] for x in rows] + [x["load_after"][0] for x in rows]
    versions = results.machine()["versions"]
    data = {
        "folder": f"{len(names)} views 1100×850 of bundled photos (bench_graph_index.photo_folder)",
        "pairs": len(names) * (len(names) - 1) // 2, "jobs": a.jobs, "budget": BUDGET,
        "vismem_s": sv, "colmap_s": sc, "ratio_colmap_over_vismem": ratio, "runs": rows,
        "load_range": [min(loads), max(loads)],
    }  # fmt: skip
    fmt = "{min:.2f} / {median:.2f} / {max:.2f}"

    def med(side: str, key: str) -> float:
        return results.stats([x[side][key] for x in rows])["median"]

    targets = [
        results.target("build-graph vs pycolmap, 10 photos, wall time ratio", "≥ 5× faster",
                       f"{ratio['median']:.2f}× median ({fmt.format(**ratio)}), load "
                       f"{min(loads):.1f}–{max(loads):.1f}", ratio["median"] >= 5),
        results.target("edges vs pycolmap's pairs with ≥ 15 inliers", "within ±3",
                       f"{last['vismem_edges']} vs {last['colmap_edges']} ({last['both']} in both)",
                       abs(diff) <= 3),
    ]  # fmt: skip
    if not a.no_record:
        results.record("colmap", data, targets)
    lines = [
        "# build-graph against COLMAP (pycolmap)",
        "",
        f"Machine: {results.machine()['cpu']}, {os.cpu_count()} cores; vismem "
        f"{versions.get('vismem')}, OpenCV {versions.get('cv2')}, FAISS {versions.get('faiss')}, "
        f"pycolmap {pycolmap.__version__}. Command: `.venv/bin/python benchmarks/bench_colmap.py "
        f"--repeats {a.repeats} --jobs {a.jobs}`. Load average (1 min) {min(loads):.2f}–"
        f"{max(loads):.2f} over the runs.",
        "",
        f"{data['folder']}, all {data['pairs']} pairs; {BUDGET} SIFT points an image on both sides "
        f"(`features.max_features`, `sift.max_num_features`); {a.jobs} processes / threads on both "
        "sides; each side a fresh Python process (start-up included), alternating order.",
        "",
        "| | min / median / max |",
        "|---|---|",
        f"| vismem build-graph, s | {fmt.format(**sv)} |",
        f"| pycolmap extract + match_exhaustive, s | {fmt.format(**sc)} |",
        f"| ratio pycolmap / vismem (per pair of runs) | {fmt.format(**ratio)} |",
        "",
        f"Edges: vismem {last['vismem_edges']}, COLMAP {last['colmap_edges']} pairs with ≥ "
        f"{MIN_INLIERS} inliers ({last['colmap_verified_pairs']} verified at all), {last['both']} "
        f"in both; only vismem: {last['only_vismem']}; only COLMAP: {last['only_colmap']}.",
        "",
        "Where the time goes (medians over the runs): pycolmap "
        f"{med('colmap_phases_s', 'extract_s'):.2f} s extracting and "
        f"{med('colmap_phases_s', 'match_s'):.2f} s matching and verifying; vismem's stage "
        f"{med('vismem_phases_s', 'seconds'):.2f} s, of which the graph checks against repeated "
        f"content {med('vismem_phases_s', 'seconds_conflicting'):.2f} s (overlaps) + "
        f"{med('vismem_phases_s', 'seconds_loops'):.2f} s (loops), which COLMAP does not do; "
        "the rest is extraction, matching and writing, and the process start-up the wall "
        "time adds.",
        "",
        "| run | order | vismem s | pycolmap s | ratio | load before |",
        "|---|---|---|---|---|---|",
    ]
    for k, x in enumerate(rows):
        lines.append(
            f"| {k} | {' then '.join(x['order'])} | {x['vismem_s']:.2f} | {x['colmap_s']:.2f} | "
            f"{x['ratio']:.2f} | {x['load_before'][0]:.2f} |"
        )
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
