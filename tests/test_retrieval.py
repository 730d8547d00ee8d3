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
