"""Retrieval at 10⁵, 10⁶ and 10⁷ base descriptors (issue 13): query latency of a
1000-descriptor query, recall@1 of the voted image against exact search, build time and
resident memory, for exact, IVF, HNSW and IVF-SQ8 (vismem's ``VoteIndex`` kinds ``ivf``,
``hnsw``, ``ivf_sq8``) and FAISS's IVF-PQ; and, under 10⁷, the exact index searched from its
file a block at a time (``exact_disk``: ``index.exact_on_disk``, for a base larger than
memory) against the loaded one, query by query in alternation.

Descriptors: real RootSIFT descriptors of a rendered base (the tiled photo scene of
``bench_graph_index.py``, ``--images`` views, or the features.h5 given by ``--features``),
less ``--queries`` held-out images whose 1000 strongest descriptors are the queries (latency:
the median over the first 5; recall: over all of them). 10⁵ and 10⁶ are the first images'
descriptors. 10⁷ is more than this machine can render and describe in the time of a
benchmark run, so it is made of the 10⁶ real ones and 9 perturbed copies of them (each copy a
separate set of images; a copy is the descriptor plus Gaussian noise of σ = ``--copy-sigma``
per component, clipped at 0 and L2-normalised as RootSIFT is). The copies are generated
chunk by chunk from a seed, never all in memory: the exact answers are computed chunk by
chunk, and ``ivf_sq8`` is trained on a sample and fed the chunks
(``VoteIndex.build_streaming``). Recall@1 of the voted image: the share of the queries whose
top image is the exact search's top image.

IVF-PQ is FAISS's ``IndexIVFPQ`` (16 sub-quantisers of 8 bits: 16 bytes a descriptor) with the
same vote, trained on a sample and fed chunk by chunk like ``ivf_sq8``. At 10⁷ exact
(chunked), ``ivf_sq8`` and IVF-PQ are measured: IVF-flat and HNSW keep the float descriptors,
4.8 GiB at 10⁷, over the 2 GB target (HNSW also hours of build on 2 cores), and are listed as
not measured with that reason. ``--kinds`` runs some kinds only; with ``--keep-rows`` the rows
of the other kinds already recorded for the same sizes are kept (each row says its run).
``ivf_sq8``'s resident memory is measured, not computed: the built index is written to a
file and freed, and the growth of the process's resident set when it is read back (as
``vismem index`` loads it) is reported, with the peak growth while building.

Indexes are built on every core and queried on ``--threads`` (1 by default, as the
build-graph workers run).

Run: ``.venv/bin/python benchmarks/bench_retrieval.py [--sizes 1e5,1e6,1e7]``. Writes the
``retrieval`` section of benchmarks/results.json and docs/BENCHMARKS-retrieval.md.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import results  # noqa: E402

ROOT = HERE.parent
OUT_MD = ROOT / "docs" / "BENCHMARKS-retrieval.md"
#: a run of 10⁷ alone (``--sizes 1e7``) has its own section and table, so that it does not
#: replace the 10⁵–10⁶ figures of ``make bench``
OUT_MD_BIG = ROOT / "docs" / "BENCHMARKS-retrieval-1e7.md"
TARGET_MS = {100_000: 50, 1_000_000: 200, 10_000_000: 500}
K = 5


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def trim() -> None:
    """Give freed heap back to the system, so that resident-set growth measures what is held."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


class PeakRSS:
    """The peak resident set while the ``with`` block runs (sampled every 50 ms)."""

    def __enter__(self):
        self.start = self.peak = rss_mb()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._poll, daemon=True)
        self._t.start()
        return self

    def _poll(self):
        while not self._stop.wait(0.05):
            self.peak = max(self.peak, rss_mb())

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, rss_mb())


@dataclass
class Base:
    """n base descriptors with their image ids; ``chunks()`` yields them in order."""

    n: int
    ids: np.ndarray
    n_images: int
    chunks: Callable[[], Iterator[np.ndarray]]
    X: np.ndarray | None = None  # the whole array, when it fits in memory


def real_base(X: np.ndarray, ids: np.ndarray) -> Base:
    return Base(len(X), ids, int(ids.max()) + 1,
                lambda: (X[s : s + 500_000] for s in range(0, len(X), 500_000)), X)  # fmt: skip


def copies_base(n: int, real: np.ndarray, real_ids: np.ndarray, sigma: float) -> Base:
    """The real descriptors and perturbed copies of them up to n, generated chunk by chunk
    from a seed (the same chunks at every call)."""
    copies = int(np.ceil(n / len(real)))
    n_img = int(real_ids.max()) + 1
    ids = np.concatenate([real_ids + c * n_img for c in range(copies)])[:n]
    step = 250_000

    def chunks():
        at = 0
        for c in range(copies):
            for s in range(0, len(real), step):
                blk = real[s : s + step][: n - at]
                if not len(blk):
                    return
                if c:
                    rng = np.random.default_rng([7, c, s])
                    blk = blk + rng.standard_normal(blk.shape, np.float32) * np.float32(sigma)
                    np.maximum(blk, 0, out=blk)
                    blk /= np.linalg.norm(blk, axis=1, keepdims=True)
                at += len(blk)
                yield np.ascontiguousarray(blk, np.float32)

    return Base(n, ids, int(ids.max()) + 1, chunks)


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
    held = rng.choice(len(per_image), args.queries, replace=False).tolist()
    base = [d for k, d in enumerate(per_image) if k not in set(held)]
    queries = [per_image[k][:1000] for k in held]
    return base, queries


def exact_top(base: Base, Q, k: int):
    """Exact k nearest (distances, global indices) over the base, chunk by chunk."""
    import faiss

    D = np.full((len(Q), k), np.inf, np.float32)
    I = np.full((len(Q), k), -1, np.int64)
    s = 0
    for Xc in base.chunks():
        d, i = faiss.knn(Q, np.ascontiguousarray(Xc, np.float32), k)
        i = i + s
        s += len(Xc)
        Dall, Iall = np.concatenate([D, d], 1), np.concatenate([I, i], 1)
        o = np.argsort(Dall, axis=1, kind="stable")[:, :k]
        D, I = np.take_along_axis(Dall, o, 1), np.take_along_axis(Iall, o, 1)
    return D, I


def image_votes(I: np.ndarray, ids: np.ndarray, n_images: int) -> np.ndarray:
    """(n_images,) votes of one query's neighbours ``I`` (−1: none)."""
    return np.bincount(ids[I[I >= 0]], minlength=n_images)


def top_image(I: np.ndarray, ids: np.ndarray, n_images: int) -> int:
    """The voted image of one query's neighbours (most votes, ties by lowest id)."""
    return int(np.argmax(image_votes(I, ids, n_images)))


#: a near-tie: exact search's runner-up has at least this share of its top image's votes
NEAR_TIE = 0.95


def wilson(hits: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson interval of a proportion of ``hits`` in ``n``."""
    if n == 0:
        return (0.0, 1.0)
    p = hits / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (float(max(0.0, c - h)), float(min(1.0, c + h)))


def ties(exact_votes: list[np.ndarray]) -> dict:
    """How many queries exact search itself barely decides: an exact tie (two images share
    the top vote) or a near-tie (the runner-up has ≥ NEAR_TIE of the top's votes)."""
    exact = near = 0
    for v in exact_votes:
        top2 = np.sort(v)[-2:] if len(v) > 1 else np.array([0, v.max(initial=0)])
        exact += int(top2[1] > 0 and top2[0] == top2[1])
        near += int(top2[0] != top2[1] and top2[0] >= NEAR_TIE * top2[1])
    return {"exact_ties": exact, "near_ties": near}


def score(exact_votes: list[np.ndarray], tops: list[int]) -> dict:
    """Recall@1 of the voted image against exact search, over the queries.

    Strict (the issue's figure, the one targets are scored on): the approximate top image is
    exact search's top image, an exact tie broken by lowest id. Tie-aware: it is one of exact
    search's top images (it has the same exact vote as the top), so that an exact tie, which
    no search can break "right", is not a miss. Each miss is listed with the exact votes of
    both images.
    """
    strict, aware, misses = 0, 0, []
    for q, (v, a) in enumerate(zip(exact_votes, tops, strict=True)):
        e = int(np.argmax(v))
        strict += a == e
        aware += int(v[a] == v[e])
        if a != e:
            misses.append({"query": q, "exact_top": e, "approx_top": a, "tie": bool(v[a] == v[e]),
                           "exact_votes": [int(v[e]), int(v[a])]})  # fmt: skip
    n = len(tops)
    return {"recall1_image": strict / n, "recall1_image_tie_aware": aware / n,
            "recall1_image_ci95": wilson(strict, n), "misses": misses}  # fmt: skip


def ivfpq(base: Base, d: int, nprobe: int, seed: int = 1234):
    """FAISS IVF-PQ (16 × 8 bits) trained on a sample of the base and fed its chunks: the
    float descriptors are never all in memory."""
    import faiss

    n = base.n
    nlist = int(min(65536, max(64, round(np.sqrt(16 * n) / 4) * 4)))
    nlist = min(nlist, 4096) if n > 2_000_000 else nlist
    q = faiss.IndexFlatL2(d)
    index = faiss.IndexIVFPQ(q, d, nlist, 16, 8)
    rng = np.random.default_rng(seed)
    sample = np.sort(rng.choice(n, min(n, max(64 * nlist, 100_000)), replace=False))
    picked, at = [], 0
    for Xc in base.chunks():
        sel = sample[(sample >= at) & (sample < at + len(Xc))] - at
        picked.append(np.asarray(Xc[sel], np.float32))
        at += len(Xc)
    index.cp.seed = seed
    index.cp.niter = 10
    index.train(np.ascontiguousarray(np.concatenate(picked)))
    del picked
    for Xc in base.chunks():
        index.add(np.ascontiguousarray(Xc, np.float32))
    index.nprobe = nprobe
    return index


def loaded_resident(vi, tmp: Path) -> tuple[float, float]:
    """(resident MB of the index read back from its file, file MB): the built index is
    written out and freed first, so the growth is what a loaded index holds."""
    import faiss

    path = tmp / "index.faiss"
    faiss.write_index(vi._index, str(path))
    vi._index = None
    gc.collect()
    trim()
    before = rss_mb()
    vi._index = faiss.read_index(str(path))
    vi._index.nprobe = vi.cfg.ivf_nprobe
    grown = rss_mb() - before + vi.image_ids.nbytes / 2**20
    size = path.stat().st_size / 2**20
    path.unlink()
    return grown, size


def write_floats(base: Base, path: Path) -> None:
    """The base's float descriptors as one contiguous HDF5 array, chunk by chunk, as
    features.h5 stores an image's: what ``index.rerank`` reads its candidates' rows from."""
    import h5py

    with h5py.File(path, "w") as f:
        ds = None
        at = 0
        for Xc in base.chunks():
            if ds is None:
                ds = f.create_dataset("descriptors", (base.n, Xc.shape[1]), "<f4")
            ds[at : at + len(Xc)] = Xc
            at += len(Xc)


def measured_rows(path: Path):
    """DescriptorRows that also record the resident set at its largest in a query: after the
    candidates' pages are read and before they are released."""
    from vismem.retrieval import DescriptorRows

    class MeasuredRows(DescriptorRows):
        peak_mb = 0.0

        def _release(self):
            self.peak_mb = max(self.peak_mb, rss_mb())
            super()._release()

    r = DescriptorRows.from_hdf5(path, ["descriptors"])
    return MeasuredRows(r.path, r.offsets, np.diff(r.starts), r.dim)


def evict(path: Path) -> None:
    """Drop this one file's pages from the OS page cache (a cold read; nothing else evicted)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)


def exact_answers(base: Base, Q: np.ndarray, args) -> tuple[np.ndarray, float]:
    """Exact search's k nearest of every query descriptor, and its time; read from
    ``--exact-cache`` when it holds the answers of this very base and queries."""
    import hashlib

    key = hashlib.sha256(Q.tobytes() + np.asarray(base.ids).tobytes()
                         + repr((base.n, args.copy_sigma, K)).encode()).hexdigest()  # fmt: skip
    cache = args.exact_cache and Path(f"{args.exact_cache}.{base.n:.0e}.npz")
    if cache and cache.exists():
        z = np.load(cache)
        if str(z["key"]) == key:
            print(f"exact answers from {cache}", flush=True)
            return z["I"], float(z["seconds"])
    t = time.perf_counter()
    _, Ie = exact_top(base, Q, K)
    s = time.perf_counter() - t
    if cache:
        np.savez(cache, I=Ie, seconds=s, key=key)
    return Ie, s


def exact_on_disk(base: Base, queries, exact_votes, tie_counts, args, tmp: Path) -> dict:
    """The exact index searched from its file a block at a time (``index.exact_on_disk``)
    against the same index in memory, query by query in alternation (warm page cache), then
    with the file evicted before each query (cold); resident = the largest growth of the
    resident set during a query; the answers must be those of the index in memory."""
    from vismem.descriptor_rows import DescriptorRows
    from vismem.retrieval import IndexConfig, VoteIndex

    path = tmp / "index_descriptors.h5"
    t = time.perf_counter()
    write_floats(base, path)
    write_s = time.perf_counter() - t
    names = [str(i) for i in range(base.n_images)]
    cfg = IndexConfig(threads=args.threads)
    rows = DescriptorRows.from_hdf5(path, ["descriptors"])
    disk = VoteIndex.searched_on_disk(rows, base.ids, names, cfg)
    memory = VoteIndex.from_arrays({"descriptors": base.X, "image_ids": base.ids}, names, cfg)
    timed = queries[:5]
    lat_disk, lat_mem, tops, same, grown = [], [], [], True, 0.0
    for q in timed:
        q = np.ascontiguousarray(q, np.float32)
        t = time.perf_counter()
        _, Im = memory.search(q, K)
        lat_mem.append((time.perf_counter() - t) * 1e3)
        gc.collect()
        trim()
        with PeakRSS() as peak:
            t = time.perf_counter()
            _, Id = disk.search(q, K)
            lat_disk.append((time.perf_counter() - t) * 1e3)
        grown = max(grown, peak.peak - peak.start)
        same = same and np.array_equal(Id, Im)
        tops.append(top_image(Id, base.ids, base.n_images))
    cold = []
    for q in timed[:3]:
        evict(path)
        t = time.perf_counter()
        disk.search(np.ascontiguousarray(q, np.float32), K)
        cold.append((time.perf_counter() - t) * 1e3)
    path.unlink()
    ratio = np.asarray(lat_disk) / np.asarray(lat_mem)
    print(base.n, f"exact on disk {np.median(lat_disk):.1f} ms ({np.median(ratio):.2f}× in "
          f"memory), cold {np.median(cold):.0f} ms, identical {same}", flush=True)  # fmt: skip
    return {
        "size": base.n, "index": "exact_disk", "build_s": write_s,
        "query_ms": float(np.median(lat_disk)), "query_ms_all": lat_disk,
        "in_memory_query_ms_all": lat_mem,
        "over_in_memory": {"min": float(ratio.min()), "median": float(np.median(ratio)),
                           "max": float(ratio.max())},
        "query_ms_cold": float(np.median(cold)), "query_ms_cold_all": cold,
        "identical_to_in_memory": bool(same), **score(exact_votes[: len(timed)], tops),
        **tie_counts, "recall1_descriptor": 1.0 if same else float("nan"),
        "queries": len(timed), "resident_mb": grown,
        "note": f"vismem VoteIndex, index.exact_on_disk (blocks of {disk.scan_rows} rows, "
        f"{rows.nbytes / 2**20:.0f} MB read a query): {np.median(ratio):.2f}× (min "
        f"{ratio.min():.2f}, max {ratio.max():.2f}) the loaded exact index's "
        f"{np.median(lat_mem):.0f} ms in alternation on {args.threads or 'every'} thread(s), "
        + ("the same answers" if same else "**answers differ from the loaded index**")
        + f"; over the first {len(timed)} queries; build s = writing the file; resident = the "
        "largest growth during a query",
    }  # fmt: skip


def bench_size(base: Base, queries, args, tmp: Path) -> list[dict]:
    import faiss

    from vismem.retrieval import IndexConfig, VoteIndex, set_threads

    n, ids, n_images = base.n, base.ids, base.n_images
    d = queries[0].shape[1]
    Q = np.concatenate(queries)
    bounds = np.cumsum([0] + [len(q) for q in queries])
    set_threads(0)
    Ie, exact_all_s = exact_answers(base, Q, args)
    exact_votes = [image_votes(Ie[bounds[q] : bounds[q + 1]], ids, n_images)
                   for q in range(len(queries))]  # fmt: skip
    tie_counts = ties(exact_votes)
    rerank = [int(f) for f in args.rerank.split(",") if f]
    big = base.X is None
    rows = [{"size": n, "index": "exact", "build_s": 0.0,
             "query_ms": 1e3 * exact_all_s / len(queries), "recall1_image": 1.0,
             "recall1_image_tie_aware": 1.0, "queries": len(queries), **tie_counts,
             "recall1_descriptor": 1.0, "resident_mb": None if big else base.X.nbytes / 2**20,
             "note": ("chunked over generated copies, every core" if big else "every core") +
             f"; time of all {len(queries)} queries / {len(queries)}"}]  # fmt: skip
    print(n, "exact ties / near-ties", tie_counts, flush=True)
    print(n, "exact", f"{rows[-1]['query_ms']:.1f} ms", flush=True)
    kinds = ["ivf_sq8", "ivfpq"] if big else ["ivf", "hnsw", "ivf_sq8", "ivfpq", "exact_disk"]
    if big:
        for kind in ("ivf", "hnsw"):
            gib = n * d * 4 / 2**30
            rows.append({"size": n, "index": kind, "note": "not measured: it keeps the float "
                         f"descriptors, {gib:.1f} GiB, over the 2 GB target"})  # fmt: skip
    for kind in kinds:
        if args.kinds and kind not in args.kinds.split(","):
            continue
        if kind == "hnsw" and n > args.hnsw_max:
            rows.append({"size": n, "index": kind, "note": f"not measured: above --hnsw-max "
                         f"{args.hnsw_max:.0e}"})  # fmt: skip
            continue
        if kind == "exact_disk":
            rows.append(exact_on_disk(base, queries, exact_votes, tie_counts, args, tmp))
            continue
        gc.collect()
        trim()
        set_threads(0)
        t = time.perf_counter()
        with PeakRSS() as peak:
            if kind == "ivfpq":
                index = ivfpq(base, d, args.pq_nprobe)
                search = index.search
            else:
                cfg = IndexConfig(kind=kind, threads=0)
                names = [str(i) for i in range(n_images)]
                if kind == "ivf_sq8":
                    vi = VoteIndex.build_streaming(base.chunks, ids, names, cfg, d)
                else:
                    vi = VoteIndex.from_arrays({"descriptors": base.X, "image_ids": ids},
                                               names, cfg)  # fmt: skip
                vi.cfg = replace(cfg, threads=args.threads)  # queried on --threads
                index = vi._index
                search = vi.search
        build_s = time.perf_counter() - t
        set_threads(args.threads)
        extra = {"build_peak_rss_growth_mb": peak.peak - peak.start}
        if kind == "ivf_sq8":
            del index
            resident, size_mb = loaded_resident(vi, tmp)
            index = vi._index
            extra["index_file_mb"] = size_mb
        else:
            size_mb = faiss.serialize_index(index).nbytes / 2**20
            resident = size_mb if kind == "ivfpq" else size_mb + base.X.nbytes / 2**20
        note = {
            "ivf": "vismem VoteIndex (keeps the descriptors too)",
            "hnsw": "vismem VoteIndex (keeps the descriptors too)",
            "ivf_sq8": "vismem VoteIndex, nlist {}: resident measured on loading".format(
                getattr(index, "nlist", "")),
            "ivfpq": "FAISS IndexIVFPQ, nlist {}, 16×8 bits, nprobe {}".format(
                getattr(index, "nlist", ""), getattr(index, "nprobe", "")),
        }[kind]  # fmt: skip
        # the default search, then the same index searching twice as wide (a query-time
        # setting: what recall the default leaves, for the price of its latency), then
        # ivf_sq8's codes re-ranked by exact distance from the floats on disk (k-factors
        # --rerank, also query-time)
        variants = [(1, 0), (2, 0)] if kind != "ivfpq" else [(1, 0)]
        floats = None
        if kind == "ivf_sq8" and rerank:
            variants += [(1, f) for f in rerank]
            floats_path = tmp / "floats.h5"
            t = time.perf_counter()
            write_floats(base, floats_path)
            extra["floats_on_disk_mb"] = floats_path.stat().st_size / 2**20
            print(n, f"floats written in {time.perf_counter() - t:.1f} s", flush=True)
            floats = vi.floats = measured_rows(floats_path)
        for mult, factor in variants:
            label = kind
            if kind in ("ivf", "ivf_sq8"):
                index.nprobe = vi.cfg.ivf_nprobe * mult
                vi.cfg = replace(vi.cfg, rerank=factor)
                label += f" nprobe {index.nprobe}" + (" (wider)" if mult > 1 else "")
                label += f" rerank {factor}" if factor else ""
            elif kind == "hnsw":
                index.hnsw.efSearch = vi.cfg.hnsw_ef_search * mult
                label += f" efSearch {index.hnsw.efSearch}" + (" (wider)" if mult > 1 else "")
            lat, Ia_all, grown = [], [], 0.0
            for q in queries:  # one query = one image's 1000 descriptors, timed alone
                if factor:
                    floats.peak_mb = before = rss_mb()
                tq = time.perf_counter()
                _, Ia = search(np.ascontiguousarray(q, np.float32), K)
                lat.append((time.perf_counter() - tq) * 1e3)
                Ia_all.append(Ia)
                if factor:
                    grown = max(grown, floats.peak_mb - before)
            row_extra = dict(extra)
            if factor:
                row_extra.update(query_peak_rss_growth_mb=grown, index_resident_mb=resident)
            tops = [top_image(Ia, ids, n_images) for Ia in Ia_all]
            Ia = np.concatenate(Ia_all)
            rows.append({
                "size": n, "index": label, "build_s": build_s,
                "query_ms": float(np.median(lat[:5])), "query_ms_all": lat[:5],
                **score(exact_votes, tops), **tie_counts,
                "recall1_descriptor": float(np.mean(Ia[:, 0] == Ie[:, 0])),
                "queries": len(queries), "resident_mb": resident + grown, **row_extra,
                "note": note + (f"; rerank {factor}: k·{factor} candidates re-ranked from the "
                                "floats on disk" if factor else ""),
            })  # fmt: skip
            r = rows[-1]
            print(n, label, f"build {build_s:.1f} s", f"{r['query_ms']:.1f} ms",
                  f"recall@1 image {r['recall1_image']:.2f}"
                  f" (tie-aware {r['recall1_image_tie_aware']:.2f})",
                  f"descr {r['recall1_descriptor']:.3f}", f"resident {r['resident_mb']:.0f} MB",
                  f"misses {r['misses']}", flush=True)  # fmt: skip
        # the floats' file read cold (its pages evicted from the OS cache before each query):
        # the latency when the 4.8 GB are not in the page cache; after every warm pass, since
        # an eviction would leave the next factor's "warm" pass cold
        for r in (r for r in rows if r.get("index_resident_mb") is not None
                  and "query_ms_cold" not in r):  # fmt: skip
            vi.cfg = replace(vi.cfg, rerank=int(r["index"].split("rerank ")[1]))
            index.nprobe = vi.cfg.ivf_nprobe
            cold = []
            for q in queries[:5]:
                evict(floats.path)
                tq = time.perf_counter()
                search(np.ascontiguousarray(q, np.float32), K)
                cold.append((time.perf_counter() - tq) * 1e3)
            r.update(query_ms_cold=float(np.median(cold)), query_ms_cold_all=cold)
            print(n, r["index"], f"cold {r['query_ms_cold']:.0f} ms", flush=True)
        if floats is not None:
            floats.close()
            vi.floats = None
            floats_path.unlink()
        del index, search
        if kind != "ivfpq":
            del vi
    return rows


def report(a, sizes, rows, notes, load0) -> None:
    load1 = results.load()
    targets = []
    for n in sizes:
        goal = TARGET_MS.get(n)
        # exact search (in memory or on disk) is the reference, not a candidate
        sub = [r for r in rows if r["size"] == n and "query_ms" in r
               and not r["index"].startswith("exact")]  # fmt: skip
        ok = [r for r in sub if r["recall1_image"] >= 0.95 and (goal is None or
              r["query_ms"] <= goal) and (n < 10_000_000 or r["resident_mb"] <= 2048)]  # fmt: skip
        # met: the fastest row that meets it; missed: the row nearest to it (best recall,
        # then fastest), not a fast index that loses the voted image
        nearest = min(sub, key=lambda r: (-r["recall1_image"], r["query_ms"]), default=None)
        best = min(ok, key=lambda r: r["query_ms"]) if ok else nearest
        measured = "—" if best is None else (
            f"{best['index']}: {best['query_ms']:.1f} ms, recall@1 {best['recall1_image']:.2f}"
            + (f" (tie-aware {best['recall1_image_tie_aware']:.2f}, over {best['queries']})"
               if "recall1_image_tie_aware" in best else "")
            + f", {best['resident_mb']:.0f} MB")  # fmt: skip
        load = (f"run of {best['run']}" if best is not None and "run" in best
                else f"load {load0[0]:.1f}–{load1[0]:.1f}")  # fmt: skip
        targets.append(results.target(
            f"vote of a 1000-descriptor query against {n:.0e} descriptors",
            f"≤ {goal} ms, recall@1 ≥ 0.95" + (", ≤ 2 GB" if n >= 10_000_000 else ""),
            measured + f" ({load})", bool(ok) if sub else None,
            "" if sub else "not reached in this run (stopped, or still running)",
        ))  # fmt: skip
    data = {"rows": rows, "notes": notes, "load": [load0, load1]}
    if not a.no_record:
        big_only = min(sizes) >= 10_000_000
        results.record("retrieval_1e7" if big_only else "retrieval", data, targets)

    m = results.machine()
    lines = [
        "# Retrieval at 10⁵–10⁷ descriptors", "",
        f"Machine: {m['cpu']}, {m['cores']} cores; versions {m['versions']}. Command: "
        f"`.venv/bin/python benchmarks/bench_retrieval.py {' '.join(sys.argv[1:])}` (threads "
        f"{a.threads}); load average "
        f"{load0[0]:.2f} at the start, {load1[0]:.2f} at the end. " + "; ".join(notes) + ".",
        "",
        "Query = the 1000 strongest descriptors of a held-out image, k = 5 votes each, FAISS "
        f"on {a.threads or 'every'} thread(s) (builds on every core); latency = median over "
        f"the first 5 queries; recall@1 over all {a.queries} = same top image as exact search "
        "(image, strict: an exact tie broken by lowest id; the targets are scored on it, with "
        "its 95 % Wilson interval) and same nearest descriptor (descriptor); tie-aware = the "
        "top image has the same exact vote as exact search's top (an exact tie is not a miss)"
        f"; exact search's own ties / near-ties (runner-up ≥ {NEAR_TIE:.0%} of the top's "
        "votes) among the queries are counted; resident = the index's serialised "
        "size (plus the descriptors the VoteIndex keeps), except for ivf_sq8: the measured "
        "growth of the resident set on reading the index back from its file (plus its image "
        "ids), and for rerank rows plus the largest growth during a query (the candidates' "
        "mapped pages of the floats file, measured before they are released); cold = the "
        "latency with the floats file evicted from the page cache before each query; build "
        "peak = the resident set's peak growth while building.",
        "",
        "| descriptors | index | build s | query ms | cold ms | recall@1 image (95 % CI) | "
        "tie-aware | ties / near | recall@1 descriptor | resident MB | build peak MB | note |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        if "query_ms" not in r:
            lines.append(f"| {r['size']:.0e} | {r['index']} |" + " |" * 9 + f" {r['note']} |")
            continue

        def fmt(key, spec, r=r):
            return "—" if r.get(key) is None else format(r[key], spec)

        ci = r.get("recall1_image_ci95")
        ci = f" ({ci[0]:.2f}–{ci[1]:.2f})" if ci else ""
        tn = "—" if "exact_ties" not in r else f"{r['exact_ties']} / {r['near_ties']}"
        lines.append(f"| {r['size']:.0e} | {r['index']} | {r['build_s']:.1f} | "
                     f"{r['query_ms']:.1f} | {fmt('query_ms_cold', '.0f')} | "
                     f"{r['recall1_image']:.2f}{ci} | {fmt('recall1_image_tie_aware', '.2f')} | "
                     f"{tn} | {r['recall1_descriptor']:.3f} | {fmt('resident_mb', '.0f')} | "
                     f"{fmt('build_peak_rss_growth_mb', '.0f')} | {r['note']}"
                     + (f" (run of {r['run']})" if "run" in r else "") + " |")  # fmt: skip
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")


def kept_rows(a, sizes: list[int]) -> list[dict]:
    """With ``--keep-rows``: the recorded rows, of these sizes, of the kinds this run does
    not measure (each marked with its run's date)."""
    if not (a.keep_rows and a.kinds and results.RESULTS.exists()):
        return []
    import json

    section = "retrieval_1e7" if min(sizes) >= 10_000_000 else "retrieval"
    old = json.loads(results.RESULTS.read_text()).get(section, {})
    run = a.kinds.split(",") + ["exact"]
    return [{**r, "run": r.get("run", old.get("date", "?"))} for r in old.get("rows", [])
            if r["size"] in sizes and r["index"].split()[0] not in run]  # fmt: skip


def unmeasured(kept: list[dict], rows: list[dict]) -> list[dict]:
    """The kept rows this run has no row of the same label for (its "not measured" notes
    included)."""
    done = {(r["size"], r["index"]) for r in rows}
    return [r for r in kept if (r["size"], r["index"]) not in done]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="1e5,1e6,1e7")
    ap.add_argument("--features", type=Path, help="features.h5 to take real descriptors from")
    ap.add_argument("--images", type=int, default=625, help="rendered base (no --features)")
    ap.add_argument("--copy-sigma", type=float, default=0.02)
    ap.add_argument("--queries", type=int, default=10,
                    help="held-out query images (recall: all; latency: the first 5)")  # fmt: skip
    ap.add_argument("--pq-nprobe", type=int, default=32)
    ap.add_argument("--rerank", default="2,4,8",
                    help="ivf_sq8's re-rank k-factors to measure (empty: none); the floats "
                    "are written to a file for them and read row by row")  # fmt: skip
    ap.add_argument("--exact-cache", default="",
                    help="file prefix: keep exact search's answers (a 10⁷ run's longest "
                    "step), reused when the base and queries are the same")  # fmt: skip
    ap.add_argument(
        "--kinds",
        default="",
        help="comma-separated kinds to measure (ivf, hnsw, ivf_sq8, ivfpq, exact_disk; exact "
        "always runs, as the recall's reference); default: all of the size's",
    )
    ap.add_argument("--keep-rows", action="store_true",
                    help="with --kinds: keep the recorded rows of the other kinds")  # fmt: skip
    ap.add_argument("--hnsw-max", type=float, default=1.1e6)
    ap.add_argument("--threads", type=int, default=1,
                    help="FAISS threads of the timed queries (0: every core; on a shared "
                    "machine 2 OpenMP threads wait for a busy core: 1 is the default)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None,
                    help=f"table ({OUT_MD.name}; {OUT_MD_BIG.name} for 1e7 alone)")  # fmt: skip
    ap.add_argument("--no-record", action="store_true")
    a, _ = ap.parse_known_args()
    import logging

    from vismem import progress

    logging.getLogger("vismem").setLevel(logging.ERROR)
    progress.set_enabled(False)
    sizes = [int(float(s)) for s in a.sizes.split(",") if s]
    if a.out is None:
        a.out = OUT_MD_BIG if min(sizes) >= 10_000_000 else OUT_MD
    rows, notes = [], []
    load0 = results.load()
    kept = kept_rows(a, sizes)
    with tempfile.TemporaryDirectory(prefix="vismem-retrieval-") as d:
        tmp = Path(d)
        per_image, queries = real_descriptors(a, tmp)
        real = np.concatenate(per_image)
        real_ids = np.concatenate([np.full(len(b), i, np.int32) for i, b in enumerate(per_image)])
        n_real_images = len(per_image)
        del per_image
        notes.append(f"{len(real)} real descriptors of {n_real_images} images")
        for n in sizes:
            if n <= len(real):
                # whole images: the first ones up to n descriptors
                base = real_base(real[:n], real_ids[:n])
            else:
                base = copies_base(n, real, real_ids, a.copy_sigma)
                notes.append(f"{n:.0e}: the real descriptors and {int(np.ceil(n / len(real))) - 1}"
                             f" copies, σ {a.copy_sigma} per component")  # fmt: skip
            rows += bench_size(base, queries, a, tmp)
            del base
            report(a, sizes, rows + unmeasured(kept, rows), notes, load0)
    report(a, sizes, rows + unmeasured(kept, rows), notes, load0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
