"""k-NN voting retrieval: votes against brute force, ranking, storage, approximate recall."""

from __future__ import annotations

import numpy as np
import pytest

from vismem.errors import BadInput
from vismem.retrieval import IndexConfig, VoteIndex


def _base(rng, n_images=6, per_image=80, dim=32):
    return [rng.normal(size=(per_image, dim)).astype(np.float32) for _ in range(n_images)]


def _brute_votes(descs, Q, k, once=False):
    X = np.concatenate(descs)
    ids = np.concatenate([np.full(len(d), i) for i, d in enumerate(descs)])
    D = ((Q[:, None, :] - X[None]) ** 2).sum(-1)
    nn = np.argsort(D, axis=1, kind="stable")[:, :k]
    votes = np.zeros(len(descs), int)
    for row in ids[nn]:
        for i in set(row.tolist()) if once else row.tolist():
            votes[i] += 1
    return votes


@pytest.mark.parametrize("once", [False, True])
def test_votes_equal_brute_force(rng, once):
    descs = _base(rng)
    names = [f"im{i}" for i in range(6)]
    index = VoteIndex.build(descs, names, IndexConfig(k_votes=5, one_vote_per_image=once))
    Q = rng.normal(size=(40, 32)).astype(np.float32)
    np.testing.assert_array_equal(index.votes(Q), _brute_votes(descs, Q, 5, once))


def test_query_ranks_the_source_image_first(rng):
    descs = _base(rng)
    names = ["f", "e", "d", "c", "b", "a"]
    index = VoteIndex.build(descs, names, IndexConfig(k_votes=3))
    Q = descs[2][:50] + 0.01 * rng.normal(size=(50, 32)).astype(np.float32)
    res = index.query(Q)
    assert res[0][0] == 2 and res[0][1] >= 50  # every descriptor votes for its own image
    assert [v for _, v in res] == sorted((v for _, v in res), reverse=True)
    assert sum(v for _, v in res) == 50 * 3


def test_ties_are_broken_by_name():
    # two images holding the same descriptors receive equal votes
    d = np.eye(4, dtype=np.float32)
    index = VoteIndex.build([d, d, d + 5.0], ["zeta", "alpha", "mid"], IndexConfig(k_votes=2))
    res = index.query(d)
    assert res == [(1, 4), (0, 4)]
    assert index.query(d, top=1) == [(1, 4)]


def test_binary_descriptors_vote_by_hamming(rng):
    descs = [rng.integers(0, 256, size=(60, 32), dtype=np.uint8) for _ in range(4)]
    index = VoteIndex.build(descs, list("abcd"), IndexConfig(k_votes=1))
    Q = descs[3][:20].copy()
    Q[:, 5] ^= 0x10
    assert index.query(Q) == [(3, 20)]


def test_empty_images_and_empty_queries(rng):
    descs = [rng.normal(size=(30, 8)).astype(np.float32), np.zeros((0, 8), np.float32)]
    index = VoteIndex.build(descs, ["a", "blank"], IndexConfig(k_votes=4))
    assert index.query(np.zeros((0, 8), np.float32)) == []
    assert index.query(descs[0][:5]) == [(0, 20)]
    with pytest.raises(BadInput, match="same features config"):
        index.query(np.zeros((3, 16), np.float32))


@pytest.mark.parametrize("kind", ["exact", "ivf", "hnsw"])
def test_arrays_round_trip_gives_identical_answers(rng, kind):
    centres = rng.normal(size=(20, 32)).astype(np.float32) * 4
    descs = [
        (centres[i] + rng.normal(size=(150, 32))).astype(np.float32) for i in range(20)
    ]  # 3000 descriptors: above the exact fall-back size
    names = [f"im{i:02d}" for i in range(20)]
    cfg = IndexConfig(kind=kind, k_votes=5)
    index = VoteIndex.build(descs, names, cfg)
    arrays = index.to_arrays()
    assert ("faiss_index" in arrays) is (kind != "exact")
    again = VoteIndex.from_arrays(arrays, names, cfg)
    Q = (centres[7] + rng.normal(size=(100, 32))).astype(np.float32)
    assert again.query(Q) == index.query(Q)
    assert index.query(Q)[0][0] == 7


@pytest.mark.parametrize("kind", ["ivf", "hnsw"])
def test_approximate_search_recall_against_exact(rng, kind):
    X = rng.normal(size=(20000, 64)).astype(np.float32)
    descs = [X[i * 1000 : (i + 1) * 1000] for i in range(20)]
    names = [str(i) for i in range(20)]
    exact = VoteIndex.build(descs, names, IndexConfig())
    approx = VoteIndex.build(descs, names, IndexConfig(kind=kind, ivf_nprobe=32))
    Q = X[rng.choice(20000, 300, replace=False)] + 0.3 * rng.normal(size=(300, 64)).astype(
        np.float32
    )
    _, Ie = exact.search(Q, 1)
    _, Ia = approx.search(Q, 1)
    assert np.mean(Ie[:, 0] == Ia[:, 0]) >= 0.9


def _views(rng, n_images=30, per_image=400, dim=128, shared=0.5):
    """SIFT-like descriptors (non-negative, unit norm) of overlapping views: image i shares
    half its scene points with image i+1, seen with a small perturbation, so neighbouring
    images compete for a query's votes as overlapping photos do."""
    n_points = n_images * per_image
    points = np.abs(rng.normal(size=(n_points, dim))) ** 2
    descs = []
    for i in range(n_images):
        own = np.arange(i * per_image, (i + 1) * per_image)
        nxt = own[: int(shared * per_image)] + per_image
        pts = np.concatenate([own, nxt % n_points])
        d = points[pts] + 0.05 * np.abs(rng.normal(size=(len(pts), dim)))
        descs.append((d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32))
    return descs


def _voted(index, queries):
    return [index.query(q, top=1)[0][0] for q in queries]


def test_compressed_kind_keeps_the_voted_image_of_exact_search(rng):
    descs = _views(rng)
    names = [f"im{i:02d}" for i in range(len(descs))]
    exact = VoteIndex.build(descs, names, IndexConfig())
    sq8 = VoteIndex.build(descs, names, IndexConfig(kind="ivf_sq8", ivf_nprobe=16))
    # a query: 300 of an image's descriptors, re-observed with noise
    queries = []
    for i in range(len(descs)):
        q = descs[i][rng.choice(len(descs[i]), 300, replace=False)]
        q = q + 0.03 * np.abs(rng.normal(size=q.shape)).astype(np.float32)
        queries.append((q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32))
    want = _voted(exact, queries)
    got = _voted(sq8, queries)
    assert np.mean(np.array(got) == np.array(want)) >= 0.95
    # the descriptors themselves are not kept: the codes are a quarter of their size
    assert sq8.descriptors.shape == (0, 128) and len(sq8) == len(exact)
    blob = sq8.to_arrays()["faiss_index"]
    assert blob.nbytes < 0.35 * exact.descriptors.nbytes
    # the codes alone (every list scanned): the nearest base descriptor is exact search's for
    # ≥ 90 % of the query descriptors (0.93 here; FAISS's 64-byte IVF-PQ gives 0.78, and the
    # near-copies of a point in overlapping views are what it confuses)
    Q = np.concatenate(queries[:5])
    codes = VoteIndex.build(descs, names, IndexConfig(kind="ivf_sq8", ivf_nlist=16,
                                                      ivf_nprobe=16))  # fmt: skip
    assert np.mean(codes.search(Q, 1)[1][:, 0] == exact.search(Q, 1)[1][:, 0]) >= 0.9


def test_compressed_kind_round_trips_and_streams(rng):
    descs = _views(rng, n_images=8, per_image=300)
    names = [f"im{i}" for i in range(8)]
    cfg = IndexConfig(kind="ivf_sq8", k_votes=5)
    index = VoteIndex.build(descs, names, cfg)
    arrays = index.to_arrays()
    assert arrays["descriptors"].shape[0] == 0 and "faiss_index" in arrays
    again = VoteIndex.from_arrays(arrays, names, cfg)
    ids = np.concatenate([np.full(len(d), i, np.int32) for i, d in enumerate(descs)])
    # fed in blocks that cut across images, the index is the same one
    X = np.concatenate(descs)
    streamed = VoteIndex.build_streaming(
        lambda: (X[s : s + 777] for s in range(0, len(X), 777)), ids, names, cfg, 128
    )
    for i in (0, 3, 7):
        q = descs[i][:200]
        assert again.query(q) == index.query(q) == streamed.query(q)
        assert index.query(q)[0][0] in (i, i - 1)  # its own image, or the one sharing it
    # a blob of another base is refused, not misread
    with pytest.raises(BadInput, match="does not match"):
        VoteIndex.from_arrays({**arrays, "image_ids": ids[:-5]}, names, cfg)


def test_compressed_kind_refuses_binary_descriptors(rng):
    descs = [rng.integers(0, 256, size=(600, 32), dtype=np.uint8) for _ in range(3)]
    with pytest.raises(BadInput, match="ivf_sq8 quantises float descriptors"):
        VoteIndex.build(descs, list("abc"), IndexConfig(kind="ivf_sq8"))


def test_exact_index_copies_nothing_into_faiss_until_searched(rng):
    """The index stage writes an exact index's descriptors alone: the FAISS flat copy (and
    its growing buffer, up to twice more) is made on the first search, not on building."""
    descs = _base(rng, n_images=4, per_image=400)
    vi = VoteIndex.build(descs, [f"im{i}" for i in range(4)], IndexConfig(kind="exact"))
    assert vi.exact and vi._index is None
    arrays = vi.to_arrays()
    assert set(arrays) == {"descriptors", "image_ids"} and vi._index is None
    Q = descs[2][:50] + 0.01
    again = VoteIndex.from_arrays(arrays, vi.names, vi.cfg)
    assert np.array_equal(again.votes(Q, 3), _brute_votes(descs, Q, 3))


# -- re-ranking a compressed kind's candidates from the floats on disk ---------------------


def _on_disk(path, descs):
    """``descs`` as features.h5 stores them (one contiguous float32 array an image), after a
    few odd bytes so that no row starts aligned."""
    import h5py

    from vismem.retrieval import DescriptorRows

    with h5py.File(path, "w") as f:
        f.create_dataset("pad", data=np.zeros(3, np.uint8))
        for i, d in enumerate(descs):
            f.create_dataset(f"images/im{i:02d}/descriptors", data=d)
    return DescriptorRows.from_hdf5(path, [f"images/im{i:02d}/descriptors" for i in
                                           range(len(descs))])  # fmt: skip


def _mapped_rss_kb(path) -> int:
    """Resident kB of this process's mappings of ``path`` (/proc/self/smaps)."""
    total, inside = 0, False
    with open("/proc/self/smaps") as f:
        lines = f.readlines()
    for line in lines:
        head = line.split()
        if head and "-" in head[0] and len(head) >= 5:  # a mapping's header line
            inside = line.rstrip().endswith(str(path))
        elif inside and line.startswith("Rss:"):
            total += int(line.split()[1])
    return total


def _noisy_queries(rng, descs, m=150, sigma=0.03):
    out = []
    for d in descs:
        q = d[rng.choice(len(d), m, replace=False)]
        q = q + sigma * np.abs(rng.normal(size=q.shape)).astype(np.float32)
        out.append((q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32))
    return out


def test_rerank_gives_exact_votes_when_the_candidates_hold_the_neighbours(rng, tmp_path):
    from dataclasses import replace

    descs = _views(rng, n_images=12, per_image=300)
    names = [f"im{i:02d}" for i in range(len(descs))]
    exact = VoteIndex.build(descs, names, IndexConfig(k_votes=5))
    cfg = IndexConfig(kind="ivf_sq8", k_votes=5, ivf_nlist=8, ivf_nprobe=8, rerank=8)
    sq8 = VoteIndex.build(descs, names, cfg)
    sq8.floats = _on_disk(tmp_path / "f.h5", descs)
    queries = _noisy_queries(rng, descs)
    Q = np.concatenate(queries)
    # ground truth: exact search's 5 nearest are among the codes' 40 candidates (20 miss
    # 0.06 % of them here, 10 miss 8 %)
    _, Ie = exact.search(Q, 5)
    _, Ic = sq8._index.search(Q, 40)
    assert all(set(e) <= set(c) for e, c in zip(Ie.tolist(), Ic.tolist(), strict=True))
    _, Ir = sq8.search(Q, 5)
    np.testing.assert_array_equal(np.sort(Ir, 1), np.sort(Ie, 1))
    for q in queries:
        np.testing.assert_array_equal(sq8.votes(q), exact.votes(q))
    # the codes' own order loses some of those neighbours (what re-ranking is for)
    sq8.cfg = replace(cfg, rerank=0)
    _, I0 = sq8.search(Q, 5)
    assert np.mean(np.sort(I0, 1) == np.sort(Ie, 1)) < 0.99


def test_rerank_reads_only_the_candidates_rows_and_keeps_none(rng, tmp_path):
    descs = _views(rng, n_images=12, per_image=300)
    names = [f"im{i:02d}" for i in range(len(descs))]
    sq8 = VoteIndex.build(descs, names, IndexConfig(kind="ivf_sq8", k_votes=5, rerank=4))
    rows = sq8.floats = _on_disk(tmp_path / "f.h5", descs)
    q = _noisy_queries(rng, descs[3:4], m=40)[0]
    top = sq8.query(q, top=1)[0][0]
    assert top in (2, 3)  # its own image, or the one sharing half its points
    assert 0 < rows.rows_read <= 40 * 20 < len(rows) / 5  # the candidates, not the base
    assert np.array_equal(rows.take([5, 0, 3600, 5]), np.concatenate(descs)[[5, 0, 3600, 5]])
    # the mapped file holds no resident page after a read: the floats are never in memory
    assert rows._map is not None and _mapped_rss_kb(rows.path) == 0
    rows.close()


def test_rerank_without_its_floats_is_refused(rng):
    descs = _views(rng, n_images=4, per_image=300)
    sq8 = VoteIndex.build(descs, list("abcd"), IndexConfig(kind="ivf_sq8", rerank=2))
    with pytest.raises(BadInput, match="index.rerank"):
        sq8.query(descs[0][:10])


def test_tie_aware_recall_counts_an_exact_tie_as_found():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_retrieval import score, ties, wilson

    votes = [
        np.array([3, 465, 465, 0]),  # exact tie of images 1 and 2 (strict: lowest id, 1)
        np.array([0, 99, 2, 97]),  # near-tie
        np.array([50, 10, 0, 0]),  # clear
        np.array([40, 41, 0, 0]),
    ]  # near-tie
    got = score(votes, [2, 3, 0, 1])
    assert got["recall1_image"] == 0.5  # query 0 (the tie) and query 1 missed
    assert got["recall1_image_tie_aware"] == 0.75  # the tie is found, the near-tie is not
    assert [(m["query"], m["tie"], m["exact_votes"]) for m in got["misses"]] == [
        (0, True, [465, 465]), (1, False, [99, 97])]  # fmt: skip
    assert ties(votes) == {"exact_ties": 1, "near_ties": 2}
    lo, hi = wilson(9, 10)
    assert abs(lo - 0.596) < 1e-3 and abs(hi - 0.982) < 1e-3


# -- exact search over descriptors left on disk (a base larger than memory) ----------------


def _index_file(path, X):
    """``X`` as index.h5 stores it: one contiguous dataset, after odd bytes (no row aligned)."""
    import h5py

    from vismem.descriptor_rows import DescriptorRows

    with h5py.File(path, "w") as f:
        f.create_dataset("pad", data=np.zeros(5, np.uint8))
        f.create_dataset("descriptors", data=X)
    return DescriptorRows.from_hdf5(path, ["descriptors"], purpose="test")


@pytest.mark.parametrize("binary", [False, True])
def test_exact_search_on_disk_answers_as_in_memory(rng, tmp_path, binary):
    """Block by block from the file (blocks of 37 rows, duplicates of one descriptor across
    blocks, so that the k nearest tie) the distances, indices and votes are those of the
    index with every descriptor in memory: FAISS's small-query and BLAS paths (5 and 60
    queries), k above the base's size, a search again on the same file."""
    if binary:
        descs = [rng.integers(0, 256, (50, 32), dtype=np.uint8) for _ in range(7)]
    else:
        descs = _views(rng, n_images=7, per_image=50)
    descs[4][:6] = descs[1][0]  # six copies of one descriptor, in another image and block
    names = [f"im{i}" for i in range(len(descs))]
    # one FAISS thread: two spin on every small block's search when a core is busy (25 ms)
    cfg = IndexConfig(k_votes=5, threads=1)
    memory = VoteIndex.build(descs, names, cfg)
    X = np.concatenate(descs)
    ids = np.repeat(np.arange(len(descs), dtype=np.int32), [len(d) for d in descs])
    disk = VoteIndex.searched_on_disk(_index_file(tmp_path / "i.h5", X), ids, names, cfg)
    disk.scan_rows = 37
    assert disk.descriptors.shape == (0, X.shape[1]) and len(disk) == len(X)
    for nq in (5, 60):
        Q = X[rng.choice(len(X), nq, replace=False)].copy()
        Q[0] = descs[1][0]
        for k in (5, 9):
            Dm, Im = memory.search(Q, k)
            Dd, Id = disk.search(Q, k)
            np.testing.assert_array_equal(Id, Im)
            np.testing.assert_array_equal(Dd, Dm)
            assert Dd.dtype == Dm.dtype
        np.testing.assert_array_equal(disk.votes(Q), memory.votes(Q))
    small = VoteIndex.searched_on_disk(_index_file(tmp_path / "s.h5", X[:3]), ids[:3], names, cfg)
    Dm, Im = VoteIndex.build([X[:3]], ["im0"], cfg).search(X[:2], 5)
    Dd, Id = small.search(X[:2], 5)
    np.testing.assert_array_equal(Id, Im)  # −1 past the base's three descriptors
    np.testing.assert_array_equal(Dd, Dm)
    assert disk.on_disk.rows_read == 2 * 2 * len(X) + 2 * len(X)  # every search, every row


def test_exact_search_on_disk_holds_a_block_not_the_base(rng, tmp_path):
    """The numpy memory a search allocates (tracemalloc sees numpy's buffers) stays near one
    block and the query's answers, far below the base's 3.8 MB of floats."""
    import tracemalloc

    descs = _views(rng, n_images=40, per_image=125)
    X = np.concatenate(descs)
    ids = np.repeat(np.arange(40, dtype=np.int32), [len(d) for d in descs])
    names = [f"im{i:02d}" for i in range(40)]
    disk = VoteIndex.searched_on_disk(_index_file(tmp_path / "i.h5", X), ids, names,
                                      IndexConfig(threads=1))  # fmt: skip
    disk.scan_rows = 256  # 128 kB blocks
    q = descs[17][:100]
    tracemalloc.start()
    ranked = disk.query(q, top=1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert ranked[0][0] in (16, 17)
    assert peak < X.nbytes / 8, (peak, X.nbytes)
