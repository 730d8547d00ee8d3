"""Robust pairwise matching: known homographies, the edge rule, determinism."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vismem.features import FeatureConfig, Features, extract
from vismem.matching import MatchConfig, check_homography, match_descriptors, match_pair
from vismem.sim.photos import load_photo

SIZE = (640, 480)


def _photo(name: str) -> np.ndarray:
    return cv2.resize(load_photo(name), SIZE, interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def views():
    """A photo, a view of it through a known homography, and an unrelated photo."""
    a = _photo("astronaut")
    ang = np.deg2rad(20.0)
    b_G_a = np.array(
        [
            [1.15 * np.cos(ang), -1.15 * np.sin(ang), 60.0],
            [1.15 * np.sin(ang), 1.15 * np.cos(ang), -110.0],
            [1.5e-4, -1e-4, 1.0],
        ]
    )
    b = cv2.warpPerspective(a, b_G_a, SIZE, flags=cv2.INTER_LINEAR)
    return a, b, np.linalg.inv(b_G_a), _photo("coffee")


def _feats(descriptors: np.ndarray, uv: np.ndarray | None = None, kind="sift") -> Features:
    n = descriptors.shape[0]
    uv = np.zeros((n, 2), np.float32) if uv is None else uv.astype(np.float32)
    z = np.zeros(n, np.float32)
    return Features(uv, descriptors, z, z, z, kind, SIZE)


def _corner_error(G: np.ndarray, G_true: np.ndarray) -> float:
    c = np.array([[0, 0, 1], [640, 0, 1], [640, 480, 1], [0, 480, 1]], float).T
    p, q = G @ c, G_true @ c
    return float(np.abs(p[:2] / p[2] - q[:2] / q[2]).max())


@pytest.mark.parametrize("kind", ["sift", "orb", "paper"])
def test_match_pair_recovers_known_homography(views, kind):
    a, b, a_G_b, _ = views
    cfg = FeatureConfig(kind=kind)
    fa, fb = extract(a, cfg), extract(b, cfg)
    pm = match_pair(fa, fb, SIZE, SIZE, MatchConfig(), seed=0)
    assert pm.accepted, pm.reason
    assert pm.inliers >= 100 and pm.tentative >= pm.inliers
    assert _corner_error(pm.a_G_b, a_G_b) < 1.5
    # inliers really are correspondences of the true homography
    ua, ub = fa.keypoints_uv[pm.inliers_idx[:, 0]], fb.keypoints_uv[pm.inliers_idx[:, 1]]
    p = np.c_[ub, np.ones(len(ub))] @ a_G_b.T
    err = np.linalg.norm(p[:, :2] / p[:, 2:] - ua, axis=1)
    assert np.median(err) < 1.0 and np.mean(err < 3.5) > 0.95


def test_unrelated_photos_have_no_edge_under_the_default_rule(views):
    """Any 4 correspondences fit a homography: the paper's "≥ 4 points" accepts some pairs
    that share nothing; the default rule (15 inliers + sanity check) must not."""
    a, _, _, other = views
    extra = [_photo(n) for n in ("chelsea", "rocket", "camera")]
    images = [a, other, *extra]
    feats = [extract(im) for im in images]
    paper_rule = MatchConfig(min_inliers=4, sanity_check=False)
    paper_accepts = 0
    for i in range(len(images)):
        for j in range(i + 1, len(images)):
            pm = match_pair(feats[i], feats[j], SIZE, SIZE, MatchConfig(), seed=0)
            assert not pm.accepted, (i, j, pm.inliers, pm.reason)
            paper_accepts += match_pair(feats[i], feats[j], SIZE, SIZE, paper_rule).accepted
    assert paper_accepts >= 1


def test_match_pair_is_deterministic_given_the_seed(views):
    a, b, _, _ = views
    fa, fb = extract(a), extract(b)
    p1 = match_pair(fa, fb, SIZE, SIZE, seed=3)
    p2 = match_pair(fa, fb, SIZE, SIZE, seed=3)
    np.testing.assert_array_equal(p1.inliers_idx, p2.inliers_idx)
    np.testing.assert_array_equal(p1.a_G_b, p2.a_G_b)


def test_match_descriptors_finds_permutation_and_applies_ratio_test(rng):
    A = rng.normal(size=(200, 128)).astype(np.float32)
    perm = rng.permutation(300)[:200]
    B = rng.normal(size=(300, 128)).astype(np.float32)
    B[perm] = A + 0.05 * rng.normal(size=A.shape).astype(np.float32)
    # point 0 of a becomes ambiguous: a near-duplicate of its match elsewhere in b
    spare = np.setdiff1d(np.arange(300), perm)[0]
    B[spare] = B[perm[0]] + 0.01
    m = match_descriptors(_feats(A), _feats(B), MatchConfig(ratio=0.8, mutual=False))
    got = dict(m.tolist())
    assert 0 not in got  # rejected by the ratio test
    assert all(got[i] == perm[i] for i in got) and len(got) == 199


def test_mutual_check_removes_many_to_one(rng):
    A = rng.normal(size=(50, 16)).astype(np.float32)
    B = A[:10].copy()  # every b has one true mate; other a's may pick some b too
    loose = match_descriptors(_feats(A), _feats(B), MatchConfig(ratio=1.0, mutual=False))
    strict = match_descriptors(_feats(A), _feats(B), MatchConfig(ratio=1.0, mutual=True))
    assert len(loose) == 50
    np.testing.assert_array_equal(strict, np.c_[np.arange(10), np.arange(10)])


def test_binary_descriptors_match_by_hamming(rng):
    A = rng.integers(0, 256, size=(100, 32), dtype=np.uint8)
    B = A[::-1].copy()
    B[:, 0] ^= 1  # one flipped bit: still the nearest in Hamming distance
    m = match_descriptors(_feats(A, kind="orb"), _feats(B, kind="orb"), MatchConfig())
    np.testing.assert_array_equal(m, np.c_[np.arange(100), np.arange(99, -1, -1)])


def test_empty_or_tiny_feature_sets_are_rejected_not_crashing(views):
    a, _, _, _ = views
    fa = extract(a)
    empty = extract(np.zeros((480, 640), np.uint8))
    for x, y in ((fa, empty), (empty, fa), (empty, empty)):
        pm = match_pair(x, y, SIZE, SIZE)
        assert not pm.accepted and pm.a_G_b is None and pm.inliers == 0
        assert "tentative" in pm.reason


@pytest.mark.parametrize(
    ("G", "ok"),
    [
        (np.eye(3), True),
        (np.array([[0.9, -0.2, 30], [0.2, 0.9, -20], [1e-4, 0, 1]]), True),
        (np.diag([-1.0, 1.0, 1.0]) @ np.array([[1, 0, -640], [0, 1, 0], [0, 0, 1.0]]), False),
        (np.array([[1.0, 0, 0], [0, 0.02, 0], [0, 0, 1]]), False),  # near-singular
        (np.diag([8.0, 8.0, 1.0]), False),  # area × 64
        (np.array([[1.0, 0, 0], [0, 1, 0], [-3e-3, 0, 1]]), False),  # corners behind
    ],
)
def test_check_homography(G, ok):
    assert (check_homography(G, SIZE, SIZE, MatchConfig()) == "") is ok
