"""Content-based image retrieval by k-NN voting (paper §II-B).

"Each request descriptor gives a vote to the k nearest descriptors from the
base (euclidean distance is used). The images having the most votes are the
nearest images." Taken literally: a query descriptor casts k votes, one for
each of its k nearest base descriptors, and each vote goes to that
descriptor's image; an image's score is the number of votes it received (so a
query descriptor whose k neighbours all lie in one image gives that image k
votes). ``one_vote_per_image: true`` counts each query descriptor at most once
per image instead. Ranking: most votes first, ties broken by image name.

Search is exact by default (FAISS ``IndexFlatL2``, or ``IndexBinaryFlat`` with
Hamming distance for binary descriptors); ``ivf`` and ``hnsw`` are the
approximate structures for large bases (10⁶ descriptors), whose recall against
exact search the benchmark reports. Those three keep every descriptor as it is
(512 bytes a SIFT descriptor: 5 GB at 10⁷). ``ivf_sq8`` is the compressed kind
for bases of 10⁷ descriptors: an inverted file whose lists hold each descriptor as
an 8-bit scalar-quantised code (one byte a component, FAISS's
``IndexIVFScalarQuantizer`` ``QT_8bit``), about 136 bytes a descriptor with its
id. A SIFT component is a byte before RootSIFT, so 256 levels a component lose
almost nothing, where product quantisation (FAISS ``IndexIVFPQ``, 16–64 bytes)
confuses the near-identical descriptors of overlapping views and loses the voted
image (bench_retrieval.py). It is built from a training sample and then fed the
descriptors chunk by chunk (:meth:`VoteIndex.build_streaming`), and keeps no
descriptor array.

``rerank`` (a k-factor, as FAISS's ``IndexRefine.k_factor``) re-ranks a compressed
kind's answer: the codes give k·rerank candidates a query descriptor, their exact
distances are computed from the float descriptors, and the k nearest vote. FAISS's
``IndexRefineFlat`` keeps those floats in memory (4.8 GiB at 10⁷, over the 2 GB
budget that is the reason for the codes); here they stay on disk, in features.h5's
own contiguous per-image arrays (:class:`DescriptorRows`), and only the candidates'
rows are read, their pages released after each query.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Literal

import faiss
import numpy as np

from vismem.descriptor_rows import DescriptorRows
from vismem.errors import BadInput
from vismem.options import option


@dataclass(frozen=True)
class IndexConfig:
    """The k-NN voting retrieval index over every base descriptor."""

    kind: Literal["exact", "ivf", "hnsw", "ivf_sq8"] = option(
        "exact",
        doc="nearest-neighbour search: exact (default); ivf or hnsw (approximate, keep every "
        "descriptor); ivf_sq8 (approximate and compressed: an ivf of 8-bit codes, ~136 bytes a "
        "descriptor, 1.4 GB for 10⁷ SIFT; float descriptors only)",
    )
    k_votes: int = option(5, doc="each query descriptor votes for its k nearest base descriptors",
                          min=1, max=1024)  # fmt: skip
    one_vote_per_image: bool = option(
        False, doc="count a query descriptor at most once per image (the paper counts k votes)"
    )
    ivf_nlist: int = option(
        0,
        doc="ivf, ivf_sq8: number of inverted lists; 0 = √(nprobe · descriptors), the cheapest "
        "search (2.8·√N at nprobe 8)",
        min=0,
    )
    ivf_nprobe: int = option(
        8,
        doc="ivf, ivf_sq8: lists visited per query (8: the voted image of exact search at 10⁵–10⁷ "
        "descriptors, bench_retrieval.py; 16 costs ~1.6× the time)",
        min=1,
    )
    ivf_train_points_per_list: int = option(
        32,
        doc="ivf, ivf_sq8: k-means training sample, per list (training cost grows with it)",
        min=4,
    )
    ivf_train_iters: int = option(10, doc="ivf, ivf_sq8: k-means iterations", min=1)
    hnsw_m: int = option(32, doc="hnsw: graph degree M", min=4, max=256)
    hnsw_ef_construction: int = option(80, doc="hnsw: efConstruction", min=8)
    hnsw_ef_search: int = option(
        64,
        doc="hnsw: efSearch (higher: better recall, slower; the time grows with it, hardly "
        "with the base: 64 keeps exact search's voted image at 10⁵–10⁶, in half 128's time)",
        min=1,
    )
    rerank: int = option(
        0,
        doc="ivf_sq8: re-rank k·rerank candidates of each query descriptor by their exact "
        "distance, read from features.h5's float descriptors on disk (never all in memory), "
        "then keep the k nearest; 0 = off (the codes' order). Needs the features.h5 it was "
        "made from beside index.h5; figures at 10⁷ in docs/BENCHMARKS-retrieval-1e7.md",
        min=0,
        max=64,
    )
    exact_on_disk: Literal["auto", "always", "never"] = option(
        "auto",
        doc="exact: search index.h5's descriptors a block at a time from the file instead of "
        "loading them (each query then reads the whole base, from the page cache when it fits "
        "there); auto = when they exceed half the memory available as the index is opened. "
        "The same votes either way",
    )
    threads: int = option(
        0, doc="FAISS threads for search; 0 = every core (hnsw builds on one, reproducibly)", min=0
    )
    seed: int = option(1234, doc="seed of the ivf k-means training (and ivf_sq8's sample)")


#: kinds whose FAISS structure stands for the descriptors: no descriptor array is kept
COMPRESSED_KINDS = ("ivf_sq8",)
#: below this many descriptors every kind searches exactly (an approximate structure would
#: have too few points to train on)
EXACT_BELOW = 1000


def set_threads(n: int) -> None:
    """Fix FAISS's OpenMP thread count (0: every core)."""
    faiss.omp_set_num_threads(n if n > 0 else max(1, os.cpu_count() or 1))


@dataclass
class VoteIndex:
    """Every base descriptor with its image id, and the search structure over them."""

    #: (N, D) float32, or (N, bytes) uint8 for binary descriptors; (0, D) for a compressed
    #: kind, whose FAISS structure holds the descriptors' codes instead
    descriptors: np.ndarray
    #: (N,) int32 image id of each descriptor (index into ``names``)
    image_ids: np.ndarray
    #: image names, by id
    names: list[str]
    cfg: IndexConfig
    _index: object = None
    #: the float descriptors on disk, for ``cfg.rerank`` of a compressed kind
    floats: DescriptorRows | None = None
    #: an exact index's descriptors left on disk (``cfg.exact_on_disk``), searched a block at
    #: a time; ``descriptors`` is then (0, D)
    on_disk: DescriptorRows | None = None

    #: rows an on-disk exact search reads and searches at once (32 MB of SIFT)
    scan_rows = 1 << 16

    @property
    def is_binary(self) -> bool:
        return self.descriptors.dtype == np.uint8

    @property
    def dim(self) -> int:
        return int(self.descriptors.shape[1])

    @property
    def compressed(self) -> bool:
        """Whether the FAISS structure stands for the descriptors (none kept)."""
        return self.cfg.kind in COMPRESSED_KINDS and len(self) >= EXACT_BELOW

    def __len__(self) -> int:
        return int(self.image_ids.shape[0])

    # -- construction ----------------------------------------------------------------------

    @classmethod
    def build(
        cls, descriptors: list[np.ndarray], names: list[str], cfg: IndexConfig | None = None
    ) -> VoteIndex:
        """An index over ``descriptors[i]`` (the descriptors of image ``names[i]``)."""
        cfg = cfg or IndexConfig()
        if len(descriptors) != len(names):
            raise ValueError("one descriptor array per image name")
        dims = {d.shape[1] for d in descriptors if d.ndim == 2 and d.shape[0]}
        dtypes = {np.asarray(d).dtype for d in descriptors if d.shape[0]}
        if len(dims) > 1 or len(dtypes) > 1:
            raise BadInput("the base's images have descriptors of different kinds or sizes.")
        dim = dims.pop() if dims else (descriptors[0].shape[1] if descriptors else 128)
        dtype = dtypes.pop() if dtypes else np.dtype(np.float32)
        dtype = np.uint8 if dtype == np.uint8 else np.float32
        X = (
            np.concatenate([np.asarray(d, dtype).reshape(-1, dim) for d in descriptors])
            if descriptors
            else np.zeros((0, dim), dtype)
        )
        ids = np.concatenate(
            [np.full(d.shape[0], i, np.int32) for i, d in enumerate(descriptors)]
            or [np.zeros(0, np.int32)]
        )
        return cls.from_arrays({"descriptors": X, "image_ids": ids}, list(names), cfg)

    @classmethod
    def build_streaming(
        cls,
        chunks: Callable[[], Iterable[np.ndarray]],
        image_ids: np.ndarray,
        names: list[str],
        cfg: IndexConfig,
        dim: int,
    ) -> VoteIndex:
        """A compressed index over descriptors that need not fit in memory as floats.

        ``chunks()`` yields the base's float descriptors in order, in blocks of any size (the
        ``image_ids``-th rows); it is called twice: once for a seeded training sample (the
        k-means of the lists and the quantiser's ranges), once to add every block.
        """
        ids = np.ascontiguousarray(image_ids, np.int32)
        out = cls(np.zeros((0, dim), np.float32), ids, list(names), cfg)
        if not out.compressed:
            X = np.concatenate([np.asarray(c, np.float32).reshape(-1, dim) for c in chunks()]
                               or [np.zeros((0, dim), np.float32)])  # fmt: skip
            return cls.from_arrays({"descriptors": X, "image_ids": ids}, list(names), cfg)
        n = len(out)
        nlist = out._nlist()
        rng = np.random.default_rng(cfg.seed)
        take = np.sort(rng.choice(n, min(n, nlist * cfg.ivf_train_points_per_list), False))
        sample, at = [], 0
        for c in chunks():
            c = np.asarray(c, np.float32).reshape(-1, dim)
            lo, hi = np.searchsorted(take, [at, at + len(c)])
            sample.append(c[take[lo:hi] - at])
            at += len(c)
        if at != n:
            raise BadInput(f"the base has {at} descriptors but {n} image ids.")
        index = faiss.IndexIVFScalarQuantizer(
            faiss.IndexFlatL2(dim), dim, nlist, faiss.ScalarQuantizer.QT_8bit
        )
        out._train(index, np.concatenate(sample))
        del sample
        index.nprobe = cfg.ivf_nprobe
        for c in chunks():
            out._add(index, np.ascontiguousarray(c, np.float32).reshape(-1, dim))
        out._index = index
        return out

    def _nlist(self) -> int:
        n = len(self)
        auto = int(round(np.sqrt(self.cfg.ivf_nprobe * n)))
        nlist = self.cfg.ivf_nlist or min(65536, auto)
        return max(1, min(nlist, n // 8))

    def _train(self, index, X: np.ndarray) -> None:
        """k-means on a seeded subsample: the cost grows as the number of lists squared
        times the sample per list, so keep the sample small."""
        cp = index.cp
        cp.seed = self.cfg.seed
        cp.niter = self.cfg.ivf_train_iters
        cp.max_points_per_centroid = self.cfg.ivf_train_points_per_list
        cp.min_points_per_centroid = 1  # no warning for a small sample: it is deliberate
        set_threads(self.cfg.threads)
        index.train(X)

    def _make_index(self):
        X, cfg = self.descriptors, self.cfg
        d = X.shape[1]
        if self.is_binary:
            bits = d * 8
            if self.exact:
                index = faiss.IndexBinaryFlat(bits)
            elif cfg.kind == "ivf":
                index = faiss.IndexBinaryIVF(faiss.IndexBinaryFlat(bits), bits, self._nlist())
                self._train(index, X)
                index.nprobe = cfg.ivf_nprobe
            else:
                index = faiss.IndexBinaryHNSW(bits, cfg.hnsw_m)
                index.hnsw.efConstruction = cfg.hnsw_ef_construction
                index.hnsw.efSearch = cfg.hnsw_ef_search
            self._add(index, X)
            return index
        if self.exact:
            index = faiss.IndexFlatL2(d)
        elif cfg.kind == "ivf":
            index = faiss.IndexIVFFlat(faiss.IndexFlatL2(d), d, self._nlist())
            self._train(index, X)
            index.nprobe = cfg.ivf_nprobe
        else:
            index = faiss.IndexHNSWFlat(d, cfg.hnsw_m)
            index.hnsw.efConstruction = cfg.hnsw_ef_construction
            index.hnsw.efSearch = cfg.hnsw_ef_search
        self._add(index, X)
        return index

    def _add(self, index, X: np.ndarray) -> None:
        # HNSW's graph depends on the insertion interleaving of threads: build on one
        if self.cfg.kind == "hnsw":
            set_threads(1)
        else:
            set_threads(self.cfg.threads)
        try:
            if X.shape[0]:
                index.add(X)
        finally:
            set_threads(self.cfg.threads)

    # -- queries ---------------------------------------------------------------------------

    def search(self, descriptors: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """k nearest base descriptors of each query: (distances, base indices; −1 = none)."""
        Q = np.ascontiguousarray(descriptors, np.uint8 if self.is_binary else np.float32)
        if Q.ndim != 2 or Q.shape[1] != self.dim:
            raise BadInput(
                f"query descriptors of shape {Q.shape} do not fit an index of "
                f"{self.dim}-wide descriptors: extract them with the same "
                "features config as the base."
            )
        if Q.shape[0] == 0 or len(self) == 0:
            return np.zeros((Q.shape[0], k), np.float32), np.full((Q.shape[0], k), -1, np.int64)
        if self.on_disk is not None:
            return self._search_on_disk(Q, k)
        if self._index is None:
            self._index = self._make_index()
        set_threads(self.cfg.threads)
        if not self.reranks:
            return self._index.search(Q, k)
        _, I = self._index.search(Q, k * self.cfg.rerank)
        return self._rerank(Q, I, k)

    def _search_on_disk(self, Q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`search` of an exact index over its descriptors on disk: FAISS's flat search
        on each block, the k nearest kept across blocks. FAISS keeps the lowest index among
        equal distances, so does the merge (stable, earlier blocks first): the answer is the
        one the index would give with every descriptor in memory."""
        rows = self.on_disk
        if len(rows) != len(self) or rows.dim != self.dim:
            raise BadInput(f"{rows.path}: its descriptors do not match the index's image ids.")
        binary = faiss.IndexBinaryFlat(self.dim * 8) if self.is_binary else None
        D = np.full((Q.shape[0], k), np.inf)
        I = np.full((Q.shape[0], k), -1, np.int64)
        set_threads(self.cfg.threads)
        for start, X in rows.blocks(self.scan_rows):
            if binary is None:
                # IndexFlatL2.search's own routine, on the block in place (no copy into FAISS)
                Db, Ib = faiss.knn(Q, X, k)
            else:
                binary.reset()
                binary.add(X)
                Db, Ib = binary.search(Q, k)
            found = Ib >= 0
            D2 = np.concatenate([D, np.where(found, Db, np.inf)], axis=1)
            I2 = np.concatenate([I, np.where(found, Ib + start, -1)], axis=1)
            order = np.argsort(D2, axis=1, kind="stable")[:, :k]
            D, I = np.take_along_axis(D2, order, 1), np.take_along_axis(I2, order, 1)
        # FAISS's own "none" distance where fewer than k descriptors exist
        if self.is_binary:
            return np.where(I >= 0, D, np.iinfo(np.int32).max).astype(np.int32), I
        return np.where(I >= 0, D, np.finfo(np.float32).max).astype(np.float32), I

    @property
    def reranks(self) -> bool:
        """Whether a compressed kind's candidates are re-ranked by exact distance."""
        return self.cfg.rerank > 0 and self.compressed

    def _rerank(self, Q: np.ndarray, I: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest of each query's candidates ``I`` by exact squared L2 distance."""
        if self.floats is None:
            raise BadInput(
                "index.rerank re-ranks with the base's float descriptors, which this index "
                "was not given: open it with its workspace's features.h5 beside it "
                "(vismem index), or set index.rerank to 0."
            )
        if len(self.floats) != len(self) or self.floats.dim != Q.shape[1]:
            raise BadInput("the float descriptors for index.rerank do not match the index.")
        ok = I >= 0
        D = np.full(I.shape, np.inf, np.float32)
        X = self.floats.take(I[ok])
        D[ok] = ((X - Q[np.nonzero(ok)[0]]) ** 2).sum(axis=1)
        order = np.argsort(D, axis=1, kind="stable")[:, :k]
        D, I = np.take_along_axis(D, order, 1), np.take_along_axis(I, order, 1)
        return D, np.where(np.isfinite(D), I, -1)

    def votes(self, descriptors: np.ndarray, k: int | None = None) -> np.ndarray:
        """(n_images,) int64 votes of the query descriptors."""
        k = k or self.cfg.k_votes
        _, I = self.search(descriptors, k)
        valid = I >= 0
        img = np.where(valid, self.image_ids[np.clip(I, 0, max(len(self) - 1, 0))], -1)
        if self.cfg.one_vote_per_image and img.size:
            s = np.sort(img, axis=1)
            keep = np.ones_like(s, bool)
            keep[:, 1:] = s[:, 1:] != s[:, :-1]
            img = np.where(keep, s, -1)
        img = img[img >= 0]
        return np.bincount(img, minlength=len(self.names)).astype(np.int64)

    def query(
        self, descriptors: np.ndarray, k: int | None = None, top: int | None = None
    ) -> list[tuple[int, int]]:
        """Images ranked by votes: [(image id, votes), ...], most votes first, ties by name.

        Images with no vote are left out; ``top`` keeps the first ``top``.
        """
        v = self.votes(descriptors, k)
        ids = np.nonzero(v > 0)[0]
        names = np.array(self.names, dtype=object)
        order = sorted(ids.tolist(), key=lambda i: (-int(v[i]), names[i]))
        if top is not None:
            order = order[:top]
        return [(int(i), int(v[i])) for i in order]

    # -- storage ---------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for HDF5: descriptors (none for a compressed kind), image ids, and the
        serialised FAISS structure for approximate indexes (exact ones are rebuilt on load,
        which is as fast as reading)."""
        out = {"descriptors": self.descriptors, "image_ids": self.image_ids}
        if not self.exact:
            ser = faiss.serialize_index_binary if self.is_binary else faiss.serialize_index
            out["faiss_index"] = np.asarray(ser(self._index), np.uint8)
        return out

    @classmethod
    def from_arrays(
        cls, arrays: dict[str, np.ndarray], names: list[str], cfg: IndexConfig
    ) -> VoteIndex:
        """Rebuild an index from :meth:`to_arrays`' output, or build one from the full
        descriptors and their image ids (no ``faiss_index``)."""
        X = np.ascontiguousarray(arrays["descriptors"])
        ids = np.asarray(arrays["image_ids"], np.int32)
        out = cls._checked(X, ids, names, cfg)
        blob = arrays.get("faiss_index")
        if blob is not None and np.asarray(blob).size:
            de = faiss.deserialize_index_binary if out.is_binary else faiss.deserialize_index
            out._index = de(np.asarray(blob, np.uint8))
            if out._index.ntotal != len(ids) or out._index.d != (
                X.shape[1] * 8 if out.is_binary else X.shape[1]
            ):
                raise BadInput("the index's FAISS structure does not match its image ids.")
            if cfg.kind in ("ivf", *COMPRESSED_KINDS):
                out._index.nprobe = cfg.ivf_nprobe
            elif cfg.kind == "hnsw":
                out._index.hnsw.efSearch = cfg.hnsw_ef_search
            return out
        if ids.shape[0] != X.shape[0]:
            raise BadInput("the index's image ids do not match its descriptors.")
        if out.compressed:
            return cls.build_streaming(lambda: [X], ids, names, cfg, X.shape[1])
        if not out.exact:
            out._index = out._make_index()
        # an exact index's flat structure is made on the first search: the index stage
        # writes the descriptors alone, and copying them into FAISS (whose growing buffer
        # holds them up to twice more) tripled its peak memory for nothing
        return out

    @classmethod
    def read_exact(
        cls, descriptors, image_ids: np.ndarray, names: list[str], cfg: IndexConfig
    ) -> VoteIndex:
        """An exact index whose ``descriptors`` (index.h5's dataset) are read straight into
        FAISS's flat storage, which ``descriptors`` then views: they are in memory once
        (read into an array and added to FAISS on the first search, they were twice, and
        thrice while FAISS's buffer grew)."""
        ids = np.asarray(image_ids, np.int32)
        n, d = descriptors.shape
        if ids.shape[0] != n:
            raise BadInput("the index's image ids do not match its descriptors.")
        if descriptors.dtype == np.uint8:
            index = faiss.IndexBinaryFlat(d * 8)
            index.xb.resize(n * d)
            storage = index.xb.data()
        else:
            index = faiss.IndexFlatL2(d)
            index.codes.resize(n * d * 4)
            storage = index.get_xb()
        index.ntotal = n
        if n:
            X = faiss.rev_swig_ptr(storage, n * d).reshape(n, d)
            descriptors.read_direct(X)
        else:
            X = np.zeros((0, d), np.uint8 if descriptors.dtype == np.uint8 else np.float32)
        out = cls._checked(X, ids, names, cfg)
        out._index = index  # holds the memory X views
        return out

    @classmethod
    def searched_on_disk(
        cls, rows: DescriptorRows, image_ids: np.ndarray, names: list[str], cfg: IndexConfig
    ) -> VoteIndex:
        """An exact index whose descriptors stay on disk (``rows``; nothing read yet), searched
        a block at a time: a base larger than memory."""
        ids = np.asarray(image_ids, np.int32)
        if ids.shape[0] != len(rows):
            raise BadInput("the index's image ids do not match its descriptors.")
        out = cls._checked(np.zeros((0, rows.dim), rows.dtype), ids, names, cfg)
        out.on_disk = rows
        return out

    @classmethod
    def _checked(cls, X: np.ndarray, ids: np.ndarray, names: list[str], cfg) -> VoteIndex:
        out = cls(X, ids, list(names), cfg)
        if out.is_binary and cfg.kind in COMPRESSED_KINDS:
            raise BadInput(
                f"index.kind {cfg.kind} quantises float descriptors (sift, paper); these are "
                "binary (orb): use exact, ivf or hnsw, which search them by Hamming distance."
            )
        if ids.size and int(ids.max()) >= len(names):
            raise BadInput("the index's image ids do not match its image names.")
        return out

    @property
    def exact(self) -> bool:
        """Whether queries search every descriptor (kind exact, or too few to approximate)."""
        return self.searches_exactly(self.cfg, len(self))

    @staticmethod
    def searches_exactly(cfg: IndexConfig, n: int) -> bool:
        """Whether an index of ``n`` descriptors searches every one: it then stores the
        descriptors and their image ids alone (:meth:`to_arrays`), no FAISS structure."""
        return cfg.kind == "exact" or n < EXACT_BELOW
