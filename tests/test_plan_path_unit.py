"""plan-path's path assembly and experiment-B rotations, on exact synthetic views."""

from __future__ import annotations

import numpy as np
import pytest

from vismem.geometry import apply_homography
from vismem.sim.camera import look_down_pose, plane_homography
from vismem.stages.plan_path import apply_rotations, assemble_path

K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])


def _views():
    return [look_down_pose((x, 0.0, 0.3), yaw_deg=yaw) for x, yaw in ((-0.1, 0), (0, 20), (0.1, 5))]


def _synthetic(rng):
    """Three views of plane points; keypoints are exact projections, shuffled per image."""
    poses = _views()
    X = np.column_stack([rng.uniform(-0.3, 0.3, 400), rng.uniform(-0.2, 0.2, 400), np.zeros(400)])
    kps, order, visible = [], [], []
    for w_T_c in poses:
        c_T_w = np.linalg.inv(w_T_c)
        Xc = X @ c_T_w[:3, :3].T + c_T_w[:3, 3]
        uv = (Xc @ K.T)[:, :2] / Xc[:, 2:3]
        vis = np.flatnonzero((uv[:, 0] > 0) & (uv[:, 0] < 639) & (uv[:, 1] > 0) & (uv[:, 1] < 479))
        perm = rng.permutation(len(vis))
        kps.append(uv[vis[perm]])
        order.append(vis[perm])  # keypoint k of this image is world point order[k]
        visible.append(set(vis.tolist()))
    matches = []
    for a in range(2):
        common = sorted(visible[a] & visible[a + 1])
        inv_a = {int(w): k for k, w in enumerate(order[a])}
        inv_b = {int(w): k for k, w in enumerate(order[a + 1])}
        matches.append(np.array([[inv_a[w], inv_b[w]] for w in common]))
    return poses, kps, order, matches


def test_point_identities_follow_match_chains(rng):
    poses, kps, order, matches = _synthetic(rng)
    images = [np.zeros((480, 640), np.uint8)] * 3
    path, used = assemble_path(["initial", "b", "desired"], images, [K] * 3, kps, matches)
    # the same id in two images must be the same world point
    world = [order[i][used[i]] for i in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            common = np.intersect1d(path.images[i].point_ids, path.images[j].point_ids)
            wi = {pid: w for pid, w in zip(path.images[i].point_ids, world[i], strict=True)}
            wj = {pid: w for pid, w in zip(path.images[j].point_ids, world[j], strict=True)}
            assert all(wi[p] == wj[p] for p in common)
    # M_i links equal ids, and the estimated homographies are exact
    for i, pair in enumerate(path.pairs):
        assert np.array_equal(
            path.images[i].point_ids[pair.idx_i], path.images[i + 1].point_ids[pair.idx_ip1]
        )
        assert pair.reprojection_error_px < 1e-4
        true_G = plane_homography(K, poses[i], K, poses[i + 1])
        uv = path.images[i + 1].points_uv
        assert (
            np.abs(apply_homography(pair.i_G_ip1, uv) - apply_homography(true_G, uv)).max() < 1e-6
        )
    # composition (paper eq. 2) predicts ψ2's points in ψ0
    true_02 = plane_homography(K, poses[0], K, poses[2])
    uv2 = path.images[2].points_uv
    err = apply_homography(path.i_G_k(0, 2), uv2) - apply_homography(true_02, uv2)
    assert np.abs(err).max() < 1e-5


@pytest.mark.parametrize("angle", [180.0, 90.0, 37.0])
def test_rotating_a_path_image_is_the_camera_turning_about_its_axis(rng, angle):
    poses, kps, order, matches = _synthetic(rng)
    images = [np.zeros((480, 640), np.uint8)] * 3
    path, used = assemble_path(["initial", "b", "desired"], images, [K] * 3, kps, matches)
    gt = np.stack(poses)
    before = path.i_G_k(0, 2).copy()
    apply_rotations(path, used, {1: angle}, gt)
    # the rotated image's homographies agree with the rotated camera's true ones
    for i in (0, 1):
        true_G = plane_homography(K, gt[i], K, gt[i + 1])
        uv = path.images[i + 1].points_uv
        pred = apply_homography(path.pairs[i].i_G_ip1, uv)
        assert np.abs(pred - apply_homography(true_G, uv)).max() < 1e-5
        assert np.array_equal(
            path.images[i].point_ids[path.pairs[i].idx_i],
            path.images[i + 1].point_ids[path.pairs[i].idx_ip1],
        )
    # and the composition ψ2 → ψ0 is unchanged: the rotation cancels through the path
    assert np.allclose(path.i_G_k(0, 2), before, atol=1e-9)
    # the camera turned by -angle about its optical axis, nothing else
    a = np.radians(-angle)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    assert np.allclose(poses[1][:3, :3].T @ gt[1][:3, :3], Rz, atol=1e-12)
    assert np.allclose(gt[1][:3, 3], poses[1][:3, 3])


def test_rotating_the_initial_image_is_refused(rng):
    from vismem.errors import BadInput

    _, kps, _, matches = _synthetic(rng)
    images = [np.zeros((480, 640), np.uint8)] * 3
    path, used = assemble_path(["initial", "b", "desired"], images, [K] * 3, kps, matches)
    with pytest.raises(BadInput, match="only intermediate images"):
        apply_rotations(path, used, {0: 180.0}, None)
