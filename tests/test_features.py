"""Interest points and descriptors: known answers, invariances, edge cases."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vismem.features import (
    JET_ORDERS,
    FeatureConfig,
    descriptor_shape,
    extract,
    jet_invariants,
    local_jet,
)
from vismem.sim.photos import load_photo


@pytest.fixture(scope="module")
def photo() -> np.ndarray:
    return cv2.resize(load_photo("astronaut"), (640, 480), interpolation=cv2.INTER_AREA)


@pytest.mark.parametrize("sigma", [1.0, 2.5])
def test_local_jet_known_derivatives_of_monomials(sigma):
    """Each jet component is exactly 1 on the monomial x^a y^b / (a! b!) it measures, and 0 on
    every other monomial of the same order (so the third-order part is exact)."""
    h, w = 64, 80
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = (x - 40) / 10.0, (y - 32) / 10.0  # keep values small for float32
    c = (32, 40)
    fact = [1, 1, 2, 6]
    for ox, oy in JET_ORDERS[1:]:
        n = ox + oy
        for mx in range(n + 1):
            my = n - mx
            img = (x**mx * y**my / (fact[mx] * fact[my])).astype(np.float32)
            J = local_jet(img, sigma, normalise=False)
            comp = JET_ORDERS.index((ox, oy))
            expected = (1.0 if (mx, my) == (ox, oy) else 0.0) / 10.0**n  # pixel units
            assert J[comp][c] == pytest.approx(expected, abs=2e-3 / 10.0**n)


def test_jet_invariants_are_rotation_invariant():
    """A 90° grid rotation is exact on the pixel grid; 30° through interpolation is close."""
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.random((121, 121)).astype(np.float32), (0, 0), 3.0)
    J = local_jet(img, 2.0)
    rot = np.ascontiguousarray(np.rot90(img))
    Jr = local_jet(rot, 2.0)
    # pixel (v, u) of img lands at (w-1-u, v) in np.rot90 (counter-clockwise)
    v, u = 50, 70
    a = jet_invariants(J[:, v, u])
    b = jet_invariants(Jr[:, 120 - u, v])
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-9)
    # a non-invariant quantity (Lx) does change under the rotation
    assert abs(J[1, v, u] - Jr[1, 120 - u, v]) > 1e-3 * abs(J[1, v, u])

    M = cv2.getRotationMatrix2D((60.0, 60.0), 30.0, 1.0)
    rot30 = cv2.warpAffine(img, M, (121, 121), flags=cv2.INTER_CUBIC)
    J30 = local_jet(rot30, 3.0)
    Jc = local_jet(img, 3.0)
    a, b = jet_invariants(Jc[:, 60, 60]), jet_invariants(J30[:, 60, 60])
    np.testing.assert_allclose(a, b, rtol=0.05, atol=1e-3 * np.abs(a).max())


@pytest.mark.parametrize("kind", ["sift", "orb", "paper"])
def test_blank_image_gives_no_features(kind):
    cfg = FeatureConfig(kind=kind)
    f = extract(np.full((120, 160), 128, np.uint8), cfg)
    d, dtype = descriptor_shape(cfg)
    assert len(f) == 0 and f.descriptors.shape == (0, d) and f.descriptors.dtype == dtype
    assert f.image_size == (160, 120)


@pytest.mark.parametrize("kind", ["sift", "orb", "paper"])
def test_extract_is_deterministic_and_bounded(photo, kind):
    cfg = FeatureConfig(kind=kind, max_features=500)
    a, b = extract(photo, cfg), extract(photo, cfg)
    assert 100 <= len(a) <= 500
    np.testing.assert_array_equal(a.keypoints_uv, b.keypoints_uv)
    np.testing.assert_array_equal(a.descriptors, b.descriptors)
    assert a.descriptors.shape[1] == descriptor_shape(cfg)[0]
    for arr in (a.scales, a.orientations, a.responses):
        assert arr.shape == (len(a),) and np.all(np.isfinite(arr))
    # points inside the image, strongest first
    assert np.all((a.keypoints_uv >= 0) & (a.keypoints_uv < [640, 480]))
    assert np.all(np.diff(a.responses) <= 0)


def test_colour_and_16_bit_inputs_equal_grey(photo):
    cfg = FeatureConfig(max_features=300)
    grey = extract(photo, cfg)
    bgr = extract(cv2.cvtColor(photo, cv2.COLOR_GRAY2BGR), cfg)
    u16 = extract(photo.astype(np.uint16) * 257, cfg)
    for f in (bgr, u16):
        np.testing.assert_array_equal(f.keypoints_uv, grey.keypoints_uv)
        np.testing.assert_array_equal(f.descriptors, grey.descriptors)


def test_sift_budget_keeps_the_points_and_descriptors_of_describing_everything(photo, monkeypatch):
    """SIFT is told the budget (nfeatures) so that it describes only what is kept: the
    result must be the strongest points of describing every point, bit for bit."""
    import vismem.features as features

    cfg = FeatureConfig(max_features=300)
    budgeted = extract(photo, cfg)
    real = cv2.SIFT_create

    def describe_all(**kw):
        return real(**{**kw, "nfeatures": 0})

    monkeypatch.setattr(features.cv2, "SIFT_create", describe_all)
    everything = extract(photo, cfg)
    assert len(budgeted) == 300
    for k in ("keypoints_uv", "descriptors", "scales", "orientations", "responses"):
        np.testing.assert_array_equal(getattr(budgeted, k), getattr(everything, k), err_msg=k)


def test_root_sift_descriptors_are_unit_and_positive(photo):
    f = extract(photo, FeatureConfig(max_features=200))
    assert np.all(f.descriptors >= 0)
    np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, atol=1e-4)


def test_paper_descriptor_invariant_to_affine_grey_levels(photo):
    """Harris points and local-jet descriptors survive I → a·I + b (the paper's illumination
    invariance): the same points, the same descriptors up to the uint8 rounding."""
    cfg = FeatureConfig(kind="paper", max_features=400)
    a = extract(photo, cfg)
    dim = np.round(0.6 * photo.astype(np.float32) + 50).astype(np.uint8)
    b = extract(dim, cfg)
    # the same points, to a few outliers at the quality threshold and rounding
    d = np.linalg.norm(a.keypoints_uv[:, None] - b.keypoints_uv[None], axis=2)
    near = d.min(axis=1) < 0.5
    assert near.mean() > 0.9
    j = d.argmin(axis=1)[near]
    dist = np.linalg.norm(a.descriptors[near] - b.descriptors[j], axis=1)
    # versus the typical distance between two different points
    rng = np.random.default_rng(0)
    p, q = rng.integers(0, len(a), (2, 500))
    other = np.linalg.norm(a.descriptors[p] - a.descriptors[q], axis=1)
    assert np.median(dist) < 0.1 * np.median(other)


def test_paper_descriptor_matches_across_rotation_and_scale(photo):
    """The paper's points of a rotated and scaled view have nearest-neighbour descriptors at
    the true position for most repeated points."""
    cfg = FeatureConfig(kind="paper")
    a = extract(photo, cfg)
    M = cv2.getRotationMatrix2D((320, 240), 40.0, 1.25)
    b = extract(cv2.warpAffine(photo, M, (640, 480), flags=cv2.INTER_AREA), cfg)
    proj = a.keypoints_uv @ M[:, :2].T + M[:, 2]
    d = np.linalg.norm(proj[:, None] - b.keypoints_uv[None], axis=2)
    rep = d.min(axis=1) < 2.0  # points of a repeated in b
    assert rep.sum() > 100
    dd = np.linalg.norm(a.descriptors[rep][:, None] - b.descriptors[None], axis=2)
    # the nearest descriptor's point lies at the true position (points repeat across scales)
    correct = d[rep][np.arange(rep.sum()), dd.argmin(axis=1)] < 2.0
    assert correct.mean() > 0.75
