"""KLT with forward–backward check and template refinement of entering points, on renders."""

from __future__ import annotations

import numpy as np
import pytest
from servo_fixtures import default_renderer, detect_corners, pose

from vismem.geometry import apply_homography, row_norms, twist_exp
from vismem.sim.camera import plane_homography
from vismem.tracking import (
    KLTTracker,
    TrackerConfig,
    homography_jacobians,
    lk_align,
    local_scale,
    refine_entering_points,
    warp_templates,
)


def _inside(uv, w=640, h=480, m=20):
    return (uv[:, 0] > m) & (uv[:, 0] < w - m) & (uv[:, 1] > m) & (uv[:, 1] < h - m)


def test_klt_tracks_rendered_motion_to_ground_truth():
    """Frame to frame, from the true positions, along a screwing motion (~2.6 mm, 0.25°/frame)."""
    R = default_renderer()
    K = R.K
    w_T_a = pose(-0.2, -0.1)
    img_a = R.render(w_T_a)
    uv0 = detect_corners(img_a, 300)
    tracker = KLTTracker(TrackerConfig())
    tracker.set_reference(img_a)
    xi = np.array([0.0023, -0.0011, 0.0007, 0.002, -0.0015, 0.004])
    w_T = w_T_a
    truth = uv0
    for _ in range(10):
        w_T = w_T @ twist_exp(xi)
        uv, ok = tracker.track(R.render(w_T), truth)
        truth = apply_homography(plane_homography(K, w_T, K, w_T_a), uv0)
        keep = ok & _inside(truth)
        assert keep.sum() > 100 and ok.mean() > 0.8
        err = np.linalg.norm(uv[keep] - truth[keep], axis=1)
        assert np.median(err) < 0.1
        assert np.percentile(err, 95) <= 0.3


def test_reanchoring_removes_klt_drift_under_rotation():
    """Translation-only KLT drifts under sustained rotation (per point, ∝ the angle turned);
    aligning each point's path-image template again cancels the drift."""
    R = default_renderer()
    K = R.K
    w_T_a = pose(-0.2, -0.1)
    img_a = R.render(w_T_a)
    uv0 = detect_corners(img_a, 300)
    tracker = KLTTracker(TrackerConfig())
    tracker.set_reference(img_a)
    uv, w_T = uv0.copy(), w_T_a
    alive = np.ones(len(uv0), bool)
    for _ in range(25):  # 0.46° per frame about the optical axis, 11.5° in all
        w_T = w_T @ twist_exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.008]))
        img = R.render(w_T)
        uv, ok = tracker.track(img, uv)
        alive &= ok
    t_G_a = plane_homography(K, w_T, K, w_T_a)
    truth = apply_homography(t_G_a, uv0)
    keep = alive & _inside(truth, m=30)
    drift = np.linalg.norm(uv[keep] - truth[keep], axis=1)
    assert np.median(drift) > 0.4  # the failure: a drift that would reach the final pose
    uv_r, ok_r, _ = refine_entering_points(img, uv[keep], img_a, uv0[keep], t_G_a, TrackerConfig())
    assert ok_r.mean() > 0.95
    err = np.linalg.norm(uv_r[ok_r] - truth[keep][ok_r], axis=1)
    assert np.median(err) < 0.05
    assert np.percentile(err, 95) < 0.2


def test_forward_backward_check_rejects_occluded_points():
    R = default_renderer()
    img0 = R.render(pose(-0.2, -0.1))
    uv0 = detect_corners(img0, 200)
    img1 = R.render(pose(-0.198, -0.1))
    img1[:, 320:] = 128  # the right half is covered by a flat occluder
    tracker = KLTTracker(TrackerConfig(fb_threshold_px=0.5))
    tracker.set_reference(img0)
    _, ok = tracker.track(img1, uv0)
    right = uv0[:, 0] > 340
    left = uv0[:, 0] < 300
    assert ok[left].mean() > 0.9
    assert ok[right].mean() < 0.1


def test_homography_jacobian_and_local_scale():
    G = np.array([[1.2, 0.1, 5.0], [-0.05, 0.9, -3.0], [1e-4, -2e-4, 1.0]])
    uv = np.array([[10.0, 20.0], [300.0, 200.0], [600.0, 450.0]])
    out, J, w = homography_jacobians(G, uv)
    np.testing.assert_allclose(out, apply_homography(G, uv))
    h = 1e-5
    for a in range(2):
        d = np.zeros(2)
        d[a] = h
        fd = (apply_homography(G, uv + d) - apply_homography(G, uv - d)) / (2 * h)
        np.testing.assert_allclose(J[:, :, a], fd, rtol=1e-6)
    s, aniso = local_scale(J)
    sv = np.linalg.svd(J, compute_uv=False)
    np.testing.assert_allclose(s, np.sqrt(sv[:, 0] * sv[:, 1]))
    np.testing.assert_allclose(aniso, sv[:, 1] / sv[:, 0])
    assert np.all(w > 0)
    # rotation about the optical axis: scale 1, isotropic
    c, sn = np.cos(2.0), np.sin(2.0)
    _, Jr, _ = homography_jacobians(np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]]), uv)
    s, aniso = local_scale(Jr)
    np.testing.assert_allclose(s, 1.0)
    np.testing.assert_allclose(aniso, 1.0)


@pytest.mark.parametrize("yaw", [0.0, 35.0])
def test_template_refinement_corrects_a_3px_prediction_error(yaw):
    R = default_renderer()
    K = R.K
    w_T_i = pose(-0.22, -0.07)  # the path image
    w_T_t = pose(-0.2, -0.09, 0.31, yaw_deg=yaw)  # the current view
    img_i, img_t = R.render(w_T_i), R.render(w_T_t)
    uv_i = detect_corners(img_i, 200)
    t_G_i = plane_homography(K, w_T_t, K, w_T_i)
    truth = apply_homography(t_G_i, uv_i)
    sel = _inside(truth, m=30)
    uv_i, truth = uv_i[sel], truth[sel]
    ang = np.random.default_rng(3).uniform(0, 2 * np.pi, len(truth))
    pred = truth + 3.0 * np.c_[np.cos(ang), np.sin(ang)]
    uv, ok, score = refine_entering_points(img_t, pred, img_i, uv_i, t_G_i, TrackerConfig())
    assert ok.mean() > 0.8
    err = np.linalg.norm(uv[ok] - truth[ok], axis=1)
    assert np.median(err) < 0.15
    assert np.percentile(err, 90) < 0.3
    assert np.all(score[ok] >= 0.8)


def test_template_refinement_rejects_wrong_place():
    R = default_renderer()
    K = R.K
    w_T_i = pose(-0.22, -0.07)
    img_i = R.render(w_T_i)
    img_t = np.full_like(img_i, 128)  # the point is occluded by a flat surface
    uv_i = detect_corners(img_i, 50)
    t_G_i = plane_homography(K, w_T_i, K, w_T_i)
    _, ok, _ = refine_entering_points(img_t, uv_i, img_i, uv_i, t_G_i, TrackerConfig())
    assert not ok.any()


def test_predicted_start_and_shallow_pyramid_track_as_the_full_one():
    """With the start predicted from each point's last displacement, KLT needs no pyramid
    (adaptive levels pick 0) and finds the ground truth as well as the full pyramid; when the
    motion stops at once, the points lost at level 0 are tracked again with every level."""
    R = default_renderer()
    K = R.K
    w_T_a = pose(-0.2, -0.1)
    img_a = R.render(w_T_a)
    uv0 = detect_corners(img_a, 200)
    cfg = TrackerConfig(predict_motion=True, adaptive_levels=True)
    fast, full = KLTTracker(cfg), KLTTracker(TrackerConfig())
    fast.set_reference(img_a)
    full.set_reference(img_a)
    xi = np.array([0.004, -0.002, 0.0, 0.0, 0.0, 0.004])  # ~4.5 px a frame
    w_T, uv_fast, uv_full, vel = w_T_a, uv0.copy(), uv0.copy(), np.zeros_like(uv0)
    levels = []
    for k in range(12):
        if k < 8:
            w_T = w_T @ twist_exp(xi)
        # from frame 8 on the camera stands still: the prediction is ~4.5 px off once
        img = R.render(w_T)
        levels.append(fast.levels_needed())
        new_fast, ok_fast = fast.track(img, uv_fast, uv_fast + vel)
        vel = new_fast - uv_fast
        uv_fast = new_fast
        uv_full, ok_full = full.track(img, uv_full)
        truth = apply_homography(plane_homography(K, w_T, K, w_T_a), uv0)
        err = []
        for uv, ok in ((uv_fast, ok_fast), (uv_full, ok_full)):
            keep = ok & _inside(truth)
            assert keep.sum() > 100
            err.append(np.median(np.linalg.norm(uv[keep] - truth[keep], axis=1)))
        # frame-to-frame KLT drifts under rotation whatever its start: as much, no more
        assert err[0] <= 1.1 * err[1] + 0.01 and err[1] < 0.2
        assert ok_fast.sum() >= 0.95 * ok_full.sum()
        uv_fast = np.where(ok_fast[:, None], uv_fast, truth)  # lost points re-enter at truth
        uv_full = np.where(ok_full[:, None], uv_full, truth)
        vel[~ok_fast] = np.median(vel[ok_fast], axis=0)  # as Perception's entries
    assert levels[0] == TrackerConfig().levels  # no motion known yet: the full pyramid
    assert max(levels[2:8]) == 0  # constant motion: predicted, no pyramid needed
    assert levels[9] > 0  # after the stop's surprise, deeper again


def test_photometric_alignment_removes_the_bias_of_an_illumination_change():
    """Live image = 0.6 × render + 30 (issue 12's illumination fault): plain KLT alignment of
    the path image's templates is pulled off the points; matching each template's mean and
    contrast to the live tile first brings them back near the same-light accuracy."""
    R = default_renderer()
    K = R.K
    w_T_a, w_T_b = pose(-0.2, -0.1), pose(-0.19, -0.105, 0.305, yaw_deg=4.0)
    img_a, img_b = R.render(w_T_a), R.render(w_T_b)
    dim = np.clip(0.6 * img_b.astype(float) + 30.0, 0, 255).astype(np.uint8)
    uv_a = detect_corners(img_a, 200)
    b_G_a = plane_homography(K, w_T_b, K, w_T_a)
    truth = apply_homography(b_G_a, uv_a)
    keep = _inside(truth, m=40)
    uv_a, truth = uv_a[keep], truth[keep]
    start = truth + np.random.default_rng(0).uniform(-1.0, 1.0, truth.shape)
    errs = {}
    for name, live, photometric in (
        ("same light", img_b, False),
        ("dimmed", dim, False),
        ("dimmed, photometric", dim, True),
    ):
        cfg = TrackerConfig(photometric=photometric)
        uv, ok, _ = refine_entering_points(live, start, img_a, uv_a, b_G_a, cfg, search=False)
        errs[name] = np.linalg.norm(uv - truth, axis=1)
        errs[name][~ok] = np.inf  # a point the alignment refuses counts as lost
    assert np.isfinite(errs["same light"]).mean() > 0.9
    assert np.isfinite(errs["dimmed, photometric"]).mean() > 0.9
    plain, fixed = np.median(errs["dimmed"]), np.median(errs["dimmed, photometric"])
    # measured: 0.02 px in the same light, 0.84 dimmed (a quarter of the points lost), 0.05
    # dimmed with the photometric match (what is left: 0.6 × the grey levels, re-quantised)
    assert np.median(errs["same light"]) < 0.05
    assert plain > 0.3  # the bias the fault batch measured
    assert fixed < 0.1 and fixed < plain / 5


def test_mosaic_alignment_gives_each_point_its_alignment_alone():
    # lk_align lays the templates out as one mosaic (7 tiles: a 3×3 layout with empty
    # cells): each point must come out as when it is aligned on its own (up to the float32
    # rounding of its mosaic coordinates), i.e. no tile reads its neighbours and the layout
    # puts every template and image tile in place
    R = default_renderer()
    K = R.K
    w_T_i, w_T_t = pose(-0.22, -0.07), pose(-0.2, -0.09, 0.31, yaw_deg=4.0)
    img_i, img_t = R.render(w_T_i), R.render(w_T_t)
    uv_i = detect_corners(img_i, 60)
    t_G_i = plane_homography(K, w_T_t, K, w_T_i)
    truth = apply_homography(t_G_i, uv_i)
    sel = np.flatnonzero(_inside(truth, m=40))[:7]
    uv_i, truth = uv_i[sel], truth[sel]
    S = 13 + 2 * 5
    _, J, _ = homography_jacobians(t_G_i, uv_i)
    tiles = warp_templates(img_i, uv_i, J, S)
    p0 = truth + np.random.default_rng(5).uniform(-1.2, 1.2, truth.shape)
    p, ok = lk_align(img_t, tiles, p0, 13, 10, 2.0)
    assert ok.all() and np.median(np.linalg.norm(p - truth, axis=1)) < 0.2
    for k in range(len(p0)):
        pk, okk = lk_align(img_t, tiles[k : k + 1], p0[k : k + 1], 13, 10, 2.0)
        assert okk[0] == ok[k] and np.abs(pk[0] - p[k]).max() < 1e-4
    assert np.array_equal(row_norms(p - p0), np.linalg.norm(p - p0, axis=1))
