"""vismem.geometry against ground truth: finite differences, true depths, true poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vismem.geometry import (
    HomographyDecomposition,
    apply_homography,
    decompose_homography,
    estimate_homography,
    euclidean_from_pixel,
    homography_from_pose,
    interaction_matrix,
    interaction_matrix_scaled,
    interpolate_pose_scaled,
    normalise_H,
    normalised_to_pixel,
    pixel_from_euclidean,
    pixel_to_normalised,
    pose_inv,
    refine_homography,
    rho_ratios,
    rotation_from_theta_u,
    slerp_rotation,
    so3_exp,
    theta_u,
    transfer_error,
    twist_exp,
)

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
W, H_IMG = 640, 480
GRID_UV = np.stack(np.meshgrid(np.linspace(0, W, 9), np.linspace(0, H_IMG, 7)), -1).reshape(-1, 2)
GRID_XY = pixel_to_normalised(K, GRID_UV)


def look_down(pos, tilt, yaw, tilt_dir) -> np.ndarray:
    """w_T_c of a camera at ``pos`` looking down at z = 0, yawed, then tilted by ``tilt``."""
    down = np.diag([1.0, -1.0, -1.0])  # camera z = world −z
    R = (
        so3_exp(tilt * np.array([np.cos(tilt_dir), np.sin(tilt_dir), 0.0]))
        @ so3_exp(np.array([0.0, 0.0, yaw]))
        @ down
    )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, pos
    return T


def random_camera(rng, pos) -> np.ndarray:
    return look_down(
        pos, rng.uniform(0, np.radians(40)), rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)
    )


def random_pair(rng) -> tuple[np.ndarray, np.ndarray]:
    """(w_T_a, w_T_b): heights 0.2–0.6 m, tilts ≤ 40°, any yaw, ‖b − a‖ ≤ 0.3 m."""
    w_T_b = random_camera(rng, np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(0.2, 0.6)])
    while True:
        step = rng.normal(size=3)
        step *= rng.uniform(0, 0.3) / np.linalg.norm(step)
        pos_a = w_T_b[:3, 3] + step
        if 0.2 <= pos_a[2] <= 0.6:
            return random_camera(rng, pos_a), w_T_b


def plane_in_camera(w_T_c) -> tuple[np.ndarray, float]:
    """(n_c, d_c) of the plane z = 0, n pointing away from the camera."""
    return w_T_c[:3, :3].T @ np.array([0.0, 0.0, -1.0]), float(w_T_c[2, 3])


def truth(w_T_a, w_T_b):
    a_T_b = pose_inv(w_T_a) @ w_T_b
    n_b, d_b = plane_in_camera(w_T_b)
    return a_T_b, n_b, d_b


def to_camera(w_T_c, P_w):
    return (P_w - w_T_c[:3, 3]) @ w_T_c[:3, :3]


def project_uv(w_T_c, P_w):
    """Pixels of world points and whether they are in front and inside the image."""
    X = to_camera(w_T_c, P_w)
    uv = normalised_to_pixel(K, X[:, :2] / X[:, 2:3])
    inside = (X[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H_IMG)
    return uv, inside


def perturb(rng, n, deg) -> np.ndarray:
    """``n`` rotated by ``deg`` degrees about a random axis orthogonal to it."""
    axis = rng.normal(size=3)
    axis -= (axis @ n) * n
    return so3_exp(np.radians(deg) * axis / np.linalg.norm(axis)) @ n


def rot_err_deg(R1, R2) -> float:
    return float(np.degrees(np.linalg.norm(theta_u(R1.T @ R2))))


def angle_deg(a, b) -> float:
    return float(
        np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))
    )


# --------------------------------------------------------------------------- cameras, H


def test_pixel_normalised_round_trip_and_euclidean_homography():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 640, (50, 2))
    assert np.allclose(normalised_to_pixel(K, pixel_to_normalised(K, uv)), uv, atol=1e-9)
    xy = pixel_to_normalised(K, uv)
    assert np.allclose(xy[:, 0], (uv[:, 0] - 320) / 600)
    # a_G_b maps pixels of b into a; K_a⁻¹ G K_b must map their normalised coordinates
    K_b = np.array([[500.0, 0.0, 300.0], [0.0, 510.0, 250.0], [0.0, 0.0, 1.0]])
    w_T_a, w_T_b = random_pair(rng)
    a_T_b, n_b, d_b = truth(w_T_a, w_T_b)
    a_H_b = homography_from_pose(a_T_b, n_b, d_b)
    G = pixel_from_euclidean(a_H_b, K, K_b)
    uv_b = rng.uniform(0, 600, (20, 2))
    uv_a = apply_homography(G, uv_b)
    H_back = euclidean_from_pixel(G, K, K_b)
    assert np.allclose(
        apply_homography(H_back, pixel_to_normalised(K_b, uv_b)), pixel_to_normalised(K, uv_a)
    )
    assert np.allclose(normalise_H(H_back), a_H_b, atol=1e-12)


def test_homography_from_pose_transfers_plane_points():
    rng = np.random.default_rng(1)
    for _ in range(20):
        w_T_a, w_T_b = random_pair(rng)
        a_T_b, n_b, d_b = truth(w_T_a, w_T_b)
        P = np.c_[rng.uniform(-1, 1, (30, 2)), np.zeros(30)]
        Xa, Xb = to_camera(w_T_a, P), to_camera(w_T_b, P)
        xy_b, xy_a = Xb[:, :2] / Xb[:, 2:], Xa[:, :2] / Xa[:, 2:]
        assert np.allclose(Xb @ n_b, d_b)
        assert np.allclose(apply_homography(homography_from_pose(a_T_b, n_b, d_b), xy_b), xy_a)


def test_normalise_H_modes():
    rng = np.random.default_rng(2)
    w_T_a, w_T_b = random_pair(rng)
    a_H_b = homography_from_pose(*truth(w_T_a, w_T_b))
    stack = np.stack([a_H_b * -2.5, a_H_b * 0.01])
    assert np.allclose(normalise_H(stack), a_H_b, atol=1e-12)  # σ₂ = 1 and det > 0
    assert np.allclose(np.linalg.det(normalise_H(stack, "det")), 1.0)
    assert np.allclose(normalise_H(stack, "h33")[:, 2, 2], 1.0)


# --------------------------------------------------------------------------- 1. interaction matrix


def _project_after_twist(X_c, xi, dt):
    X = (X_c - twist_exp(dt * xi)[:3, 3]) @ twist_exp(dt * xi)[:3, :3]  # c'_T_c applied to X_c
    return X[:, :2] / X[:, 2:3]


def test_interaction_matrix_matches_finite_differences():
    rng = np.random.default_rng(3)
    X_c = np.c_[rng.uniform(-0.8, 0.8, (200, 2)), rng.uniform(0.3, 2.0, 200)]
    X_c[:, :2] *= X_c[:, 2:3]
    xy = X_c[:, :2] / X_c[:, 2:3]
    L = interaction_matrix(xy, X_c[:, 2])
    assert L.shape == (400, 6)
    dt = 1e-6
    for _ in range(10):
        xi = rng.normal(size=6)
        fd = (_project_after_twist(X_c, xi, dt) - _project_after_twist(X_c, xi, -dt)) / (2 * dt)
        assert np.allclose(L @ xi, fd.ravel(), atol=1e-6, rtol=1e-6)


def test_scaled_interaction_matrix_matches_finite_differences():
    rng = np.random.default_rng(4)
    d = 0.45
    X_c = np.c_[rng.uniform(-0.8, 0.8, (200, 2)), rng.uniform(0.3, 2.0, 200)]
    X_c[:, :2] *= X_c[:, 2:3]
    xy = X_c[:, :2] / X_c[:, 2:3]
    L = interaction_matrix_scaled(xy, X_c[:, 2] / d)
    dt = 1e-6
    for _ in range(10):
        v_over_d, w = rng.normal(size=3), rng.normal(size=3)
        xi = np.r_[d * v_over_d, w]
        fd = (_project_after_twist(X_c, xi, dt) - _project_after_twist(X_c, xi, -dt)) / (2 * dt)
        assert np.allclose(L @ np.r_[v_over_d, w], fd.ravel(), atol=1e-6, rtol=1e-6)


# --------------------------------------------------------------------------- 2. rho (eq. 1)


def test_rho_equals_true_depth_over_d():
    rng = np.random.default_rng(5)
    for _ in range(100):
        w_T_t, w_T_b = random_pair(rng)  # a = current image t, b = path image i*+1
        t_T_b, n_b, d_b = truth(w_T_t, w_T_b)
        P = np.c_[w_T_t[:2, 3] + rng.uniform(-0.3, 0.3, (40, 2)), np.zeros(40)]
        X_t = to_camera(w_T_t, P)
        keep = X_t[:, 2] > 0
        X_t = X_t[keep]
        xy_t = X_t[:, :2] / X_t[:, 2:3]
        H = homography_from_pose(t_T_b, n_b, d_b) * rng.uniform(0.2, 5)
        dec = decompose_homography(H, n_hint=n_b)
        assert np.allclose(rho_ratios(dec, xy_t), X_t[:, 2] / d_b, rtol=1e-8)
        assert np.allclose(rho_ratios(dec, normalised_to_pixel(K, xy_t), K), X_t[:, 2] / d_b)


def test_rho_as_printed_in_servo_section_is_wrong():
    """§III-B.5 prints nᵀ ᵗR_{i*+1} (no transpose); §III-A's eq. 1 has the transpose."""
    w_T_t = look_down(np.r_[0.05, -0.02, 0.45], np.radians(25), 0.7, 0.3)
    w_T_b = look_down(np.r_[0.2, 0.1, 0.5], np.radians(15), -0.4, 2.0)
    t_T_b, n_b, d_b = truth(w_T_t, w_T_b)
    R, t_over_d = t_T_b[:3, :3], t_T_b[:3, 3] / d_b
    P = np.c_[np.random.default_rng(6).uniform(-0.1, 0.2, (30, 2)), np.zeros(30)]
    X_t = to_camera(w_T_t, P)
    m_t = X_t / X_t[:, 2:3]
    rho_true = X_t[:, 2] / d_b
    rho_eq1 = (1 + n_b @ R.T @ t_over_d) / (m_t @ (R @ n_b))  # nᵀRᵀm = (Rn)ᵀm
    rho_servo_print = (1 + n_b @ R @ t_over_d) / (m_t @ (R.T @ n_b))  # nᵀRm
    assert np.allclose(rho_eq1, rho_true, rtol=1e-10)
    assert np.max(np.abs(rho_servo_print / rho_true - 1)) > 0.05


# --------------------------------------------------------------------------- 3. decomposition


def _dec_err(dec: HomographyDecomposition, a_T_b, n_b, d_b) -> float:
    return max(
        np.abs(dec.R - a_T_b[:3, :3]).max(),
        np.abs(dec.t_over_d - a_T_b[:3, 3] / d_b).max(),
        np.abs(dec.n - n_b).max(),
    )


def test_decomposition_noise_free_random_pairs():
    rng = np.random.default_rng(7)
    n_pairs = 400
    errs, errs_hint3, default_ok = [], [], 0
    for _ in range(n_pairs):
        w_T_a, w_T_b = random_pair(rng)
        a_T_b, n_b, d_b = truth(w_T_a, w_T_b)
        H = homography_from_pose(a_T_b, n_b, d_b) * rng.choice([-1, 1]) * rng.uniform(0.1, 10)
        # noise-free, the previous estimate of n_b (camera b is fixed) is n_b itself
        dec = decompose_homography(H, GRID_XY, n_b, xy_visible_a=GRID_XY)
        errs.append(_dec_err(dec, a_T_b, n_b, d_b))
        assert dec.feasible[dec.index] and sum(dec.feasible) <= 2
        # a hint 3° off: wrong only when the two feasible normals are within 6° of each other
        hint = perturb(rng, n_b, 3.0)
        dec3 = decompose_homography(H, GRID_XY, hint, xy_visible_a=GRID_XY)
        errs_hint3.append(_dec_err(dec3, a_T_b, n_b, d_b))
        if errs_hint3[-1] > 1e-6:
            assert angle_deg(dec3.n, n_b) < 6.0 and errs_hint3[-1] < 0.1
        default_ok += _dec_err(decompose_homography(H), a_T_b, n_b, d_b) < 1e-6
    assert max(errs) < 1e-6
    assert np.mean(np.array(errs_hint3) < 1e-6) >= 0.99
    # the default hint (0,0,1) and the principal ray alone are right for most views, not all
    assert 0.85 < default_ok / n_pairs < 1.0


def test_decomposition_candidates_match_opencv():
    """Same four solutions as cv2.decomposeHomographyMat (normals in the source frame b)."""
    rng = np.random.default_rng(8)
    for _ in range(50):
        w_T_a, w_T_b = random_pair(rng)
        a_T_b, n_b, d_b = truth(w_T_a, w_T_b)
        if np.linalg.norm(a_T_b[:3, 3] / d_b) < 0.01:  # OpenCV calls that a pure rotation
            continue
        H = homography_from_pose(a_T_b, n_b, d_b)
        _, Rs, ts, ns = cv2.decomposeHomographyMat(H, np.eye(3))
        ours = decompose_homography(H).candidates
        assert len(Rs) == len(ours) == 4
        for R, t, n in zip(Rs, ts, ns, strict=True):
            assert any(
                np.allclose(R, R2, atol=1e-8)
                and np.allclose(t.ravel(), t2, atol=1e-8)
                and np.allclose(n.ravel(), n2, atol=1e-8)
                for R2, t2, n2 in ours
            )


def test_decomposition_pure_rotation_and_motion_along_normal():
    R = so3_exp(np.array([0.2, -0.5, 0.9]))
    dec = decompose_homography(3.0 * R, n_hint=(0.1, 0.0, 1.0))
    assert dec.pure_rotation
    assert np.allclose(dec.R, R, atol=1e-12) and np.allclose(dec.t_over_d, 0)
    assert np.allclose(dec.n, np.array([0.1, 0.0, 1.0]) / np.linalg.norm([0.1, 0.0, 1.0]))
    # fronto-parallel plane, camera moving along its optical axis: σ₂ = σ₃, a degenerate SVD
    for tz in (0.1, -0.2):
        a_T_b = np.eye(4)
        a_T_b[:3, :3] = so3_exp(np.array([0.0, 0.0, 0.4]))
        a_T_b[2, 3] = tz
        H = homography_from_pose(a_T_b, np.array([0.0, 0.0, 1.0]), 0.5)
        dec = decompose_homography(H, GRID_XY)
        assert _dec_err(dec, a_T_b, np.array([0.0, 0.0, 1.0]), 0.5) < 1e-9


def test_decomposition_from_noisy_estimated_homographies():
    rng = np.random.default_rng(9)
    g = np.linspace(-1.5, 1.5, 121)
    P = np.c_[np.stack(np.meshgrid(g, g), -1).reshape(-1, 2), np.zeros(g.size**2)]
    ok, n_trials = 0, 300
    for _ in range(n_trials):
        while True:  # a pair that shares at least 30 points
            w_T_a, w_T_b = random_pair(rng)
            uv_a, in_a = project_uv(w_T_a, P)
            uv_b, in_b = project_uv(w_T_b, P)
            both = np.flatnonzero(in_a & in_b)
            if len(both) >= 30:
                break
        idx = rng.choice(both, min(100, len(both)), replace=False)
        uv_a = uv_a[idx] + rng.normal(0, 0.5, (len(idx), 2))
        uv_b = uv_b[idx] + rng.normal(0, 0.5, (len(idx), 2))
        G, _ = estimate_homography(uv_a, uv_b, threshold_px=2.0)
        a_T_b, n_b, d_b = truth(w_T_a, w_T_b)
        dec = decompose_homography(
            euclidean_from_pixel(G, K, K),
            pixel_to_normalised(K, uv_b),
            perturb(rng, n_b, 5.0),
            xy_visible_a=pixel_to_normalised(K, uv_a),
        )
        t_over_d = a_T_b[:3, 3] / d_b
        ok += (
            rot_err_deg(dec.R, a_T_b[:3, :3]) < 5.0
            and np.linalg.norm(dec.t_over_d - t_over_d) < 0.1
            # the normal is observable only with enough translation
            and (np.linalg.norm(t_over_d) < 0.1 or angle_deg(dec.n, n_b) < 15.0)
        )
    assert ok / n_trials >= 0.99


def test_normal_hint_resolves_what_visibility_cannot():
    """Camera moving back along the optical axis of a view tilted 30° from the plane normal.

    Both cameras see the plane over their whole image, yet two solutions keep
    every point in front; the wrong one's normal (≈ (0, 0.05, 1)) is nearer to
    the default hint (0, 0, 1) than the true one (0, 0.5, 0.866).
    """
    w_T_b = look_down(np.r_[0.0, 0.0, 0.5], np.radians(30), 0.0, 0.0)
    w_T_a = w_T_b.copy()
    w_T_a[:3, 3] -= 0.1 * w_T_b[:3, 2]
    a_T_b, n_b, d_b = truth(w_T_a, w_T_b)
    H = homography_from_pose(a_T_b, n_b, d_b)
    naive = decompose_homography(H, GRID_XY, xy_visible_a=GRID_XY)
    assert sum(naive.feasible) == 2
    first_feasible = naive.candidates[naive.feasible.index(True)]
    assert not np.allclose(first_feasible[2], n_b, atol=1e-3)
    assert _dec_err(naive, a_T_b, n_b, d_b) > 0.1
    hinted = decompose_homography(
        H, GRID_XY, perturb(np.random.default_rng(10), n_b, 10.0), xy_visible_a=GRID_XY
    )
    assert _dec_err(hinted, a_T_b, n_b, d_b) < 1e-9


# --------------------------------------------------------------------------- 4. estimation


def _scene_with_outliers(rng, n=200, outlier_frac=0.3, noise_px=0.3):
    w_T_a, w_T_b = (
        look_down(np.r_[0.02, 0.01, 0.45], 0.3, 0.5, 1.0),
        look_down(np.r_[0.0, 0.0, 0.5], 0.1, 0.0, 0.0),
    )
    G_true = pixel_from_euclidean(homography_from_pose(*truth(w_T_a, w_T_b)), K, K)
    G_true /= G_true[2, 2]
    uv_b = rng.uniform([0, 0], [W, H_IMG], (n, 2))
    uv_a = apply_homography(G_true, uv_b) + rng.normal(0, noise_px, (n, 2))
    outlier = rng.permutation(n) < int(outlier_frac * n)
    uv_a[outlier] = rng.uniform([0, 0], [W, H_IMG], (outlier.sum(), 2))
    return G_true, uv_a, uv_b, outlier


@pytest.mark.parametrize("method", ["usac_magsac", "usac_default", "ransac", "lmeds"])
def test_estimate_homography_with_outliers(method):
    rng = np.random.default_rng(11)
    G_true, uv_a, uv_b, outlier = _scene_with_outliers(rng)
    G, mask = estimate_homography(uv_a, uv_b, method=method, threshold_px=2.0, seed=3)
    assert G is not None
    inl = ~outlier
    # transfer of the true inlier positions through the estimate vs through the truth
    err = np.linalg.norm(
        apply_homography(G, uv_b[inl]) - apply_homography(G_true, uv_b[inl]), axis=1
    )
    assert np.sqrt(np.mean(err**2)) < 0.1 and err.max() < 0.25  # 140 inliers, 0.3 px noise
    assert np.mean(mask == inl) > 0.97
    G2, mask2 = estimate_homography(uv_a, uv_b, method=method, threshold_px=2.0, seed=3)
    assert np.array_equal(mask, mask2) and np.array_equal(G, G2)


def test_estimate_homography_degenerate_inputs():
    rng = np.random.default_rng(12)
    uv = rng.uniform(0, 600, (3, 2))
    G, mask = estimate_homography(uv, uv)
    assert G is None and mask.shape == (3,) and not mask.any()
    line = np.c_[np.linspace(0, 600, 20), np.linspace(0, 400, 20)]
    for method in ("usac_magsac", "ransac", "dlt"):
        assert estimate_homography(line + 1.0, line, method=method)[0] is None


def test_refine_homography_reaches_least_squares_optimum():
    rng = np.random.default_rng(13)
    G_true, uv_a, uv_b, outlier = _scene_with_outliers(rng, noise_px=0.5)
    inl = ~outlier
    G0 = G_true @ np.array([[1.0, 0.01, 2.0], [-0.01, 1.0, -3.0], [1e-5, 0.0, 1.0]])
    G = refine_homography(uv_a, uv_b, G0, mask=inl)
    G_cv, _ = cv2.findHomography(uv_b[inl], uv_a[inl], 0)  # OpenCV's DLT + LM on the same points
    cost = np.sum(transfer_error(G, uv_a[inl], uv_b[inl]) ** 2)
    cost_cv = np.sum(transfer_error(G_cv, uv_a[inl], uv_b[inl]) ** 2)
    assert cost <= cost_cv * (1 + 1e-6)
    assert cost < 0.5 * np.sum(transfer_error(G0, uv_a[inl], uv_b[inl]) ** 2)
    rms = np.sqrt(cost / inl.sum())
    assert 0.3 < rms < 0.7  # the 0.5 px noise, not less (no over-fit) and not more


# --------------------------------------------------------------------------- 5. rotations


def test_theta_u_round_trip_including_near_pi():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(14)
    angles = [0.0, 1e-12, 1e-6, 0.3, 2.0, 2.7, np.pi - 1e-2, np.pi - 1e-5, np.pi - 1e-9, np.pi]
    angles += list(rng.uniform(0, np.pi, 50))
    for angle in angles:
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        R = rotation_from_theta_u(angle * u)
        tu = theta_u(R)
        assert np.allclose(rotation_from_theta_u(tu), R, atol=1e-9)
        assert abs(np.linalg.norm(tu) - angle) < 1e-8
        if angle < np.pi - 1e-6:  # at π, u and −u are the same rotation
            assert np.allclose(tu, angle * u, atol=1e-8)
            assert np.allclose(tu, Rotation.from_matrix(R).as_rotvec(), atol=1e-8)


def test_slerp_and_pose_interpolation():
    rng = np.random.default_rng(15)
    for _ in range(20):
        R0 = so3_exp(rng.normal(size=3))
        R1 = so3_exp(rng.normal(size=3))
        dist = rot_err_deg(R0, R1)
        assert np.allclose(slerp_rotation(R0, R1, 0.0), R0)
        assert np.allclose(slerp_rotation(R0, R1, 1.0), R1)
        mid = slerp_rotation(R0, R1, 0.5)
        assert abs(rot_err_deg(R0, mid) - dist / 2) < 1e-8
        assert abs(rot_err_deg(mid, R1) - dist / 2) < 1e-8
        path = slerp_rotation(R0, R1, np.linspace(0, 1, 5))
        assert path.shape == (5, 3, 3) and np.allclose(path[2], mid)
    R, t = so3_exp(np.array([0.1, 0.4, -0.2])), np.array([0.2, -0.1, 0.3])
    R_s, t_s = interpolate_pose_scaled(theta_u(R), t, 0.25)
    assert np.allclose(t_s, 0.25 * t)
    assert np.allclose(theta_u(R_s), 0.25 * theta_u(R))
    assert np.allclose(interpolate_pose_scaled(theta_u(R), t, 1.0)[0], R)
    assert np.allclose(interpolate_pose_scaled(theta_u(R), t, 0.0)[0], np.eye(3))
    # a half turn the other way round ends at the same rotation, through the other side
    tu = np.array([0.0, 0.0, np.pi])
    R_a = interpolate_pose_scaled(tu, t, 0.5)[0]
    R_b = interpolate_pose_scaled(-tu, t, 0.5)[0]
    assert np.allclose(interpolate_pose_scaled(-tu, t, 1)[0], interpolate_pose_scaled(tu, t, 1)[0])
    assert np.allclose(R_a.T @ R_b, np.diag([-1.0, -1.0, 1.0]))
