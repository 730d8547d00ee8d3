"""Retrieval at 10⁵, 10⁶ and 10⁷ base descriptors (issue 13): query latency of a
1000-descriptor query, recall@1 of the voted image against exact search, build time and
resident memory, for exact, IVF, HNSW (vismem's ``VoteIndex``) and IVF-PQ.

Descriptors: real RootSIFT descriptors of a rendered base (the tiled photo scene of
``bench_graph_index.py``, ``--images`` views, or the features.h5 given by ``--features``),
less 5 held-out images whose 1000 strongest descriptors are the queries. 10⁵ and 10⁶ are the
first images' descriptors. 10⁷ is more than this machine can render and describe in the
time of a benchmark run, so it is made of the 10⁶ real ones and 9 perturbed copies of them
(each copy a separate set of images; a copy is the descriptor plus Gaussian noise of σ =
``--copy-sigma`` per component, clipped at 0 and L2-normalised as RootSIFT is), written to a
memory-mapped file; its exact answers are computed chunk by chunk. Recall@1 of the voted
image: the share of the queries whose top image is the exact search's top image.

IVF-PQ is FAISS's ``IndexIVFPQ`` (16 sub-quantisers of 8 bits: 16 bytes a descriptor) with the
same vote; vismem's own index has no IVF-PQ kind (the ``index`` stage keeps every descriptor
in memory), so this measures what such an index would give. At 10⁷ only exact (chunked) and
IVF-PQ are measured: IVF-flat and HNSW would need ≥ 5 GB resident (HNSW also hours of build
on 2 cores).

Run: ``.venv/bin/python benchmarks/bench_retrieval.py [--sizes 1e5,1e6,1e7]``. Writes the
``retrieval`` section of benchmarks/results.json and docs/BENCHMARKS-retrieval.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import results  # noqa: E402

ROOT = HERE.parent
OUT_MD = ROOT / "docs" / "BENCHMARKS-retrieval.md"
TARGET_MS = {100_000: 50, 1_000_000: 200, 10_000_000: 500}
K = 5


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def real_descriptors(args, tmp: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(base descriptors per image, query descriptors per held-out image)."""
    from vismem.features import FeatureReader

    path = args.features
    if path is None:
        from bench_scale import scale_config

        from vismem.stages import build_graph, capture_base

        n = args.images
        cfg = scale_config(n)
        ws = tmp / "retrieval_base"
        capture_base.run_simulated(cfg, ws)
        # features only: a graph of one sequential pair per image is the cheapest run
        from dataclasses import replace

        cfg = cfg.replace("graph", replace(cfg.graph, pairs="sequential", window=1,
                                           jobs=os.cpu_count() or 1))  # fmt: skip
        build_graph.run(cfg, ws)
        path = ws / "features.h5"
    with FeatureReader(path) as r:
        per_image = [r.descriptors(nm) for nm in r.names]
    rng = np.random.default_rng(1)
    held = set(rng.choice(len(per_image), 5, replace=False).tolist())
    base = [d for k, d in enumerate(per_image) if k not in held]
    queries = [per_image[k][:1000] for k in sorted(held)]
    return base, queries


def exact_top(X, ids, Q, k: int, chunk: int = 1_000_000):
    """Exact k nearest (distances, global indices) over X (possibly a memmap), by chunks."""
    import faiss

    D = np.full((len(Q), k), np.inf, np.float32)
    I = np.full((len(Q), k), -1, np.int64)
    for s in range(0, X.shape[0], chunk):
        Xc = np.ascontiguousarray(X[s : s + chunk], np.float32)
        d, i = faiss.knn(Q, Xc, k)
        i = i + s
        Dall, Iall = np.concatenate([D, d], 1), np.concatenate([I, i], 1)
        o = np.argsort(Dall, axis=1, kind="stable")[:, :k]
        D, I = np.take_along_axis(Dall, o, 1), np.take_along_axis(Iall, o, 1)
    return D, I


def top_image(I: np.ndarray, ids: np.ndarray, n_images: int) -> int:
    """The voted image of one query's neighbours (most votes, ties by lowest id)."""
    img = ids[I[I >= 0]]
    return int(np.argmax(np.bincount(img, minlength=n_images)))


def ivfpq(X, d: int, n: int, nprobe: int, seed: int = 1234):
    import faiss

    nlist = int(min(65536, max(64, round(np.sqrt(16 * n) / 4) * 4)))
    nlist = min(nlist, 4096) if n > 2_000_000 else nlist
    q = faiss.IndexFlatL2(d)
    index = faiss.IndexIVFPQ(q, d, nlist, 16, 8)
    rng = np.random.default_rng(seed)
    sample = np.sort(rng.choice(n, min(n, max(64 * nlist, 100_000)), replace=False))
    index.cp.seed = seed
    index.cp.niter = 10
    index.train(np.ascontiguousarray(X[sample], np.float32))
    for s in range(0, n, 500_000):
        index.add(np.ascontiguousarray(X[s : s + 500_000], np.float32))
    index.nprobe = nprobe
    return index


def bench_size(n: int, X, ids, n_images: int, queries, args) -> list[dict]:
    import faiss

    from vismem.retrieval import IndexConfig, VoteIndex, set_threads

    d = X.shape[1]
    Q = np.concatenate(queries)
    bounds = np.cumsum([0] + [len(q) for q in queries])
    t = time.perf_counter()
    _, Ie = exact_top(X, ids, Q, K)
    exact_all_s = time.perf_counter() - t
    exact_top_images = [top_image(Ie[bounds[q] : bounds[q + 1]], ids, n_images)
                        for q in range(len(queries))]  # fmt: skip
    big = n > 2_000_000
    rows = [{"size": n, "index": "exact", "build_s": 0.0,
             "query_ms": 1e3 * exact_all_s / len(queries), "recall1_image": 1.0,
             "recall1_descriptor": 1.0, "resident_mb": None if big else X.nbytes / 2**20,
             "note": "chunked over a memory-mapped file" if big else ""}]  # fmt: skip
    kinds = ["ivfpq"] if big else ["ivf", "hnsw", "ivfpq"]
    for kind in kinds:
        if kind == "hnsw" and n > args.hnsw_max:
            rows.append({"size": n, "index": kind, "note": f"not measured: above --hnsw-max "
                         f"{args.hnsw_max:.0e}"})  # fmt: skip
            continue
        before = rss_mb()
        t = time.perf_counter()
        if kind == "ivfpq":
            set_threads(0)
            index = ivfpq(X, d, n, args.pq_nprobe)
            set_threads(args.threads)
            search = index.search
        else:
            cfg = IndexConfig(kind=kind, threads=args.threads)
            names = [str(i) for i in range(n_images)]
            vi = VoteIndex.from_arrays({"descriptors": X, "image_ids": ids}, names, cfg)
            index = vi._index
            search = vi.search
        build_s = time.perf_counter() - t
        size_mb = faiss.serialize_index(index).nbytes / 2**20
        lat, Ia_all = [], []
        for q in queries:  # one query = one image's 1000 descriptors, timed alone
            tq = time.perf_counter()
            _, Ia = search(np.ascontiguousarray(q, np.float32), K)
            lat.append((time.perf_counter() - tq) * 1e3)
            Ia_all.append(Ia)
        tops = [top_image(Ia, ids, n_images) for Ia in Ia_all]
        Ia = np.concatenate(Ia_all)
        rows.append({
            "size": n, "index": kind, "build_s": build_s, "query_ms": float(np.median(lat)),
            "query_ms_all": lat,
            "recall1_image": float(np.mean(np.array(tops) == np.array(exact_top_images))),
            "recall1_descriptor": float(np.mean(Ia[:, 0] == Ie[:, 0])),
            "resident_mb": size_mb if kind == "ivfpq" else size_mb + X.nbytes / 2**20,
            "process_rss_growth_mb": rss_mb() - before,
            "note": "vismem VoteIndex (keeps the descriptors too)" if kind != "ivfpq"
            else f"FAISS IndexIVFPQ, nlist {index.nlist}, 16×8 bits, nprobe {index.nprobe}",
        })  # fmt: skip
        print(rows[-1]["size"], kind, f"{rows[-1]['query_ms']:.1f} ms",
              f"recall@1 image {rows[-1]['recall1_image']:.2f}", flush=True)
        del index
        if kind != "ivfpq":
            del vi
    return rows


def report(a, sizes, rows, notes, load0) -> None:
    load1 = results.load()
    targets = []
    for n in sizes:
        goal = TARGET_MS.get(n)
        sub = [r for r in rows if r["size"] == n and "query_ms" in r and r["index"] != "exact"]
        ok = [r for r in sub if r["recall1_image"] >= 0.95 and (goal is None or
              r["query_ms"] <= goal) and (n < 10_000_000 or r["resident_mb"] <= 2048)]  # fmt: skip
        best = min(ok or sub, key=lambda r: r["query_ms"], default=None)
        measured = "—" if best is None else (
            f"{best['index']}: {best['query_ms']:.1f} ms, recall@1 {best['recall1_image']:.2f}, "
            f"{best['resident_mb']:.0f} MB")  # fmt: skip
        targets.append(results.target(
            f"vote of a 1000-descriptor query against {n:.0e} descriptors",
            f"≤ {goal} ms, recall@1 ≥ 0.95" + (", ≤ 2 GB" if n >= 10_000_000 else ""),
            measured + f" (load {load0[0]:.1f}–{load1[0]:.1f})", bool(ok) if sub else None,
            "" if sub else "not reached in this run (stopped, or still running)",
        ))  # fmt: skip
    data = {"rows": rows, "notes": notes, "load": [load0, load1]}
    if not a.no_record:
        results.record("retrieval", data, targets)
    m = results.machine()
    lines = [
        "# Retrieval at 10⁵–10⁷ descriptors", "",
        f"Machine: {m['cpu']}, {m['cores']} cores; versions {m['versions']}. Command: "
        f"`.venv/bin/python benchmarks/bench_retrieval.py --sizes {a.sizes} --threads "
        f"{a.threads}`; load average "
        f"{load0[0]:.2f} at the start, {load1[0]:.2f} at the end. " + "; ".join(notes) + ".",
        "",
        "Query = the 1000 strongest descriptors of a held-out image, k = 5 votes each, FAISS "
        f"on {a.threads or 'every'} thread(s) (builds on every core); latency = median over "
        "the 5 queries; recall@1 = same top image as exact search (image) and same nearest "
        "descriptor (descriptor); resident = the index's serialised size (plus the descriptors "
        "the VoteIndex keeps).",
        "",
        "| descriptors | index | build s | query ms | recall@1 image | recall@1 descriptor | "
        "resident MB | note |", "|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        if "query_ms" not in r:
            lines.append(f"| {r['size']:.0e} | {r['index']} | | | | | | {r['note']} |")
            continue
        res = "—" if r.get("resident_mb") is None else f"{r['resident_mb']:.0f}"
        lines.append(f"| {r['size']:.0e} | {r['index']} | {r['build_s']:.1f} | "
                     f"{r['query_ms']:.1f} | {r['recall1_image']:.2f} | "
                     f"{r['recall1_descriptor']:.3f} | {res} | {r['note']} |")  # fmt: skip
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="1e5,1e6,1e7")
    ap.add_argument("--features", type=Path, help="features.h5 to take real descriptors from")
    ap.add_argument("--images", type=int, default=625, help="rendered base (no --features)")
    ap.add_argument("--copy-sigma", type=float, default=0.02)
    ap.add_argument("--pq-nprobe", type=int, default=32)
    ap.add_argument("--hnsw-max", type=float, default=1.1e6)
    ap.add_argument("--threads", type=int, default=1,
                    help="FAISS threads of the timed queries (0: every core; on a shared "
                    "machine 2 OpenMP threads wait for a busy core: 1 is the default)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=OUT_MD)
    ap.add_argument("--no-record", action="store_true")
    a, _ = ap.parse_known_args()
    import logging

    from vismem import progress

    logging.getLogger("vismem").setLevel(logging.ERROR)
    progress.set_enabled(False)
    sizes = [int(float(s)) for s in a.sizes.split(",") if s]
    rows, notes = [], []
    load0 = results.load()
    with tempfile.TemporaryDirectory(prefix="vismem-retrieval-") as d:
        tmp = Path(d)
        base, queries = real_descriptors(a, tmp)
        real = np.concatenate(base)
        real_ids = np.concatenate([np.full(len(b), i, np.int32) for i, b in enumerate(base)])
        n_real_images = len(base)
        notes.append(f"{len(real)} real descriptors of {n_real_images} images")
        for n in sizes:
            if n <= len(real):
                # whole images: the first ones up to n descriptors
                X, ids = real[:n], real_ids[:n]
                rows += bench_size(n, X, ids, int(ids.max()) + 1, queries, a)
                report(a, sizes, rows, notes, load0)
                continue
            copies = int(np.ceil(n / len(real)))
            path = tmp / f"x{n}.f32"
            X = np.lib.format.open_memmap(path, "w+", np.float32, (copies * len(real), 128))
            rng = np.random.default_rng(7)
            ids = np.empty(copies * len(real), np.int32)
            for c in range(copies):
                for s in range(0, len(real), 200_000):
                    blk = real[s : s + 200_000]
                    if c:
                        blk = np.maximum(blk + rng.normal(0, a.copy_sigma, blk.shape), 0)
                        blk /= np.linalg.norm(blk, axis=1, keepdims=True)
                    X[c * len(real) + s : c * len(real) + s + len(blk)] = blk
                ids[c * len(real) : (c + 1) * len(real)] = real_ids + c * n_real_images
            X.flush()
            X, ids = X[:n], ids[:n]
            notes.append(f"{n:.0e}: the real descriptors and {copies - 1} copies, σ "
                         f"{a.copy_sigma} per component")  # fmt: skip
            rows += bench_size(n, X, ids, int(ids.max()) + 1, queries, a)
            del X
            report(a, sizes, rows, notes, load0)
    report(a, sizes, rows, notes, load0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
