"""Control laws: potential and gradient, damped inverse, 2.5D law sign, IBVS."""

from __future__ import annotations

import numpy as np
import pytest

from vismem.control import (
    damped_pinv,
    dg,
    final_law,
    g,
    grad_uv_to_xy,
    ibvs_twist,
    pose_error_25d,
    potential_force,
    saturate,
    visibility_potential,
)
from vismem.geometry import (
    decompose_homography,
    homography_from_pose,
    interaction_matrix_scaled,
    pixel_to_normalised,
    pose_inv,
    so3_exp,
    theta_u,
    twist_exp,
)

K = np.array([[600.0, 0.0, 319.5], [0.0, 610.0, 239.5], [0.0, 0.0, 1.0]])
C_FREE = (40.0, 600.0, 40.0, 440.0)


def test_g_shape_and_derivative():
    k, t = 0.05, 0.5
    x = np.linspace(-300, 300, 601)
    h = 1e-4
    fd = (g(x + h, k, t) - g(x - h, k, t)) / (2 * h)
    np.testing.assert_allclose(dg(x, k, t), fd, atol=1e-7)
    # a ramp: slope ≈ 1 far outside, ≈ 0 far inside
    assert dg(300.0, k, t) == pytest.approx(1.0, abs=0.01)
    assert abs(dg(-300.0, k, t)) < 0.01


def test_potential_gradient_matches_finite_differences(rng):
    uv = rng.uniform(-200, 850, size=(40, 2))
    V, grad = visibility_potential(uv, C_FREE, 0.05, 0.5)
    h = 1e-4
    fd = np.zeros_like(uv)
    for j in range(len(uv)):
        for a in range(2):
            p, m = uv.copy(), uv.copy()
            p[j, a] += h
            m[j, a] -= h
            fd[j, a] = (
                visibility_potential(p, C_FREE, 0.05, 0.5)[0]
                - visibility_potential(m, C_FREE, 0.05, 0.5)[0]
            ) / (2 * h)
    np.testing.assert_allclose(grad, fd, atol=1e-5)


def test_potential_is_near_zero_inside_and_grows_outside():
    inside = np.array([[320.0, 240.0], [200.0, 300.0]])
    V_in, grad_in = visibility_potential(inside, C_FREE, 0.05, 0.5)
    assert abs(V_in) < 0.2 and np.abs(grad_in).max() < 0.02
    V_out, grad_out = visibility_potential(np.array([[700.0, 240.0]]), C_FREE, 0.05, 0.5)
    assert V_out == pytest.approx(100.0, abs=1.0)  # ≈ distance outside u_M = 600
    assert grad_out[0, 0] == pytest.approx(1.0, abs=0.01)


def test_gradient_carried_to_normalised_coordinates(rng):
    K_skew = K.copy()
    K_skew[0, 1] = 3.0
    xy = rng.uniform(-0.8, 0.8, size=(10, 2))

    def V_of_xy(xy):
        uv = (np.c_[xy, np.ones(len(xy))] @ K_skew.T)[:, :2]
        return visibility_potential(uv, C_FREE, 0.05, 0.5)

    _, grad_uv = V_of_xy(xy)
    grad_xy = grad_uv_to_xy(grad_uv, K_skew)
    h = 1e-7
    for j in range(3):
        for a in range(2):
            p, m = xy.copy(), xy.copy()
            p[j, a] += h
            m[j, a] -= h
            fd = (V_of_xy(p)[0] - V_of_xy(m)[0]) / (2 * h)
            assert grad_xy[j, a] == pytest.approx(fd, rel=1e-5, abs=1e-4)


def test_damped_pinv_limits():
    L = np.random.default_rng(1).normal(size=(20, 6))
    np.testing.assert_allclose(damped_pinv(L, 1e-12), np.linalg.pinv(L), atol=1e-8)
    # heavy damping tends to the scaled transpose (gradient descent)
    mu = 1e6
    lam = mu * np.trace(L.T @ L) / 6
    np.testing.assert_allclose(damped_pinv(L, mu) * lam, L.T, rtol=1e-3)


def _one_border_set(rng):
    """M_{i*} along the right border: 12 points outside C_free, 20 already inside."""
    out = np.column_stack([rng.uniform(610, 700, 12), rng.uniform(150, 330, 12)])
    ins = np.column_stack([rng.uniform(560, 598, 20), rng.uniform(150, 330, 20)])
    return np.vstack([out, ins]), 12


def _step_points(uv, twist_scaled, d, dt):
    """Exact motion of plane points (fronto-parallel plane at depth d) under a twist."""
    xy = pixel_to_normalised(K, uv)
    X = np.c_[xy * d, np.full(len(xy), d)]
    T = twist_exp(dt * np.r_[d * twist_scaled[:3], twist_scaled[3:]])
    Xn = (X - T[:3, 3]) @ T[:3, :3]  # new camera frame: X_new = Rᵀ (X - t)
    p = Xn @ K.T
    return p[:, :2] / p[:, 2:3], Xn[:, 2]


def test_plain_pinv_explodes_on_one_border_configuration_damped_is_bounded(rng):
    """DESIGN.md §3 'Conditioning': reproduce the huge opposing (v_x, ω_y) twist."""
    uv, n_out = _one_border_set(rng)
    xy = pixel_to_normalised(K, uv)
    rho = np.ones(len(uv))
    V0, grad = visibility_potential(uv, C_FREE, 0.05, 0.5)
    gxy = grad_uv_to_xy(grad, K)
    assert np.linalg.cond(interaction_matrix_scaled(xy, rho)) > 50
    naive = potential_force(xy, rho, gxy, 1.0, mu=0.0)  # all points, plain pinv
    assert np.linalg.norm(naive) > 5000
    assert naive[0] * naive[4] < 0  # v_x and ω_y fight each other
    # the fix: only the points outside C_free, damped inverse
    fix = potential_force(xy[:n_out], rho[:n_out], gxy[:n_out], 1.0, mu=0.01)
    assert np.linalg.norm(fix) < np.linalg.norm(naive) / 10
    assert fix[0] > 0 and fix[4] > 0  # both move the points left, into C_free
    # damped, all points kept, is bounded too
    assert np.linalg.norm(potential_force(xy, rho, gxy, 1.0, mu=0.1)) < 500
    # a 40 ms step with ε = 1e-3 (plane at 0.5 m) decreases V under the fix; the naive
    # twist moves the camera by more than 0.1 m in that one step
    d, dt, eps = 0.5, 0.04, 1e-3
    uv1, _ = _step_points(uv, eps * fix, d, dt)
    assert visibility_potential(uv1, C_FREE, 0.05, 0.5)[0] < V0 - 1.0
    assert np.linalg.norm(d * eps * naive[:3]) * dt > 0.1


def test_potential_force_descends_V(rng):
    for _ in range(20):
        uv = rng.uniform(-150, 800, size=(15, 2))
        xy = pixel_to_normalised(K, uv)
        rho = rng.uniform(0.8, 1.2, len(uv))
        _, grad = visibility_potential(uv, C_FREE, 0.05, 0.5)
        gxy = grad_uv_to_xy(grad, K)
        F = potential_force(xy, rho, gxy, 1.0, mu=0.01)
        L = interaction_matrix_scaled(xy, rho)
        assert gxy.ravel() @ (L @ F) < 0  # dV/dt = ∇Vᵀ L F


def test_potential_force_through_a_robot_jacobian(rng):
    """u = -ε (L J_s)⁺ ∇V: with J_r = I (a 6-DOF camera) the metric twist is the one of the
    law without a Jacobian (plain pseudo-inverse); with a 2-DOF robot (forward speed and
    yaw rate) the camera twist stays in J_r's span and still descends V."""
    from vismem.control import scaled_jacobian

    d_hat = 0.3
    uv = rng.uniform(-150, 800, size=(15, 2))
    xy = pixel_to_normalised(K, uv)
    rho = rng.uniform(0.8, 1.2, len(uv))
    _, grad = visibility_potential(uv, C_FREE, 0.05, 0.5)
    gxy = grad_uv_to_xy(grad, K)
    F = potential_force(xy, rho, gxy, 1.0, mu=0.0)
    J_s = scaled_jacobian(np.eye(6), d_hat)
    u = potential_force(xy, rho, gxy, 1.0, mu=0.0, J=J_s)
    np.testing.assert_allclose(u, np.r_[d_hat * F[:3], F[3:]], rtol=1e-9, atol=1e-12)
    J_r = np.zeros((6, 2))
    J_r[2, 0] = 1.0  # forward speed along the optical axis (a camera looking ahead)
    J_r[4, 1] = 1.0  # and a turn about the camera's y axis
    J_s = scaled_jacobian(J_r, d_hat)
    u = potential_force(xy, rho, gxy, 1.0, mu=0.0, J=J_s)
    assert u.shape == (2,)
    L = interaction_matrix_scaled(xy, rho)
    assert gxy.ravel() @ (L @ (J_s @ u)) < 0


# --------------------------------------------------------------------------- 2.5D law


def _random_start(rng, w_T_goal):
    dp = rng.uniform(-0.12, 0.12, 3) * np.array([1, 1, 0.5])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.radians(rng.uniform(5, 60))
    T = w_T_goal.copy()
    T[:3, 3] = T[:3, 3] + dp
    T[:3, :3] = T[:3, :3] @ so3_exp(axis * ang)
    return T


def _goal():
    w_T_N = np.eye(4)
    w_T_N[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down at z = 0
    w_T_N[:3, 3] = (0.05, -0.02, 0.3)
    return w_T_N


def _run_final_law(w_T_c, w_T_N, sign, steps=250, eps=2.0, dt=0.04):
    n_w = np.array([0.0, 0.0, -1.0])  # plane normal pointing away from cameras above it
    N_T_w = pose_inv(w_T_N)
    n_N = N_T_w[:3, :3] @ n_w
    d_N = float(n_N @ (N_T_w[:3, 3]))  # n_Nᵀ X_N = d_N for X on z = 0
    d_N = abs(d_N)
    xy_N = np.array([[0.0, 0.0], [0.2, 0.1], [-0.2, -0.1]])
    n_hint = np.array([0.0, 0.0, 1.0])
    for _ in range(steps):
        t_T_N = pose_inv(w_T_c) @ w_T_N
        H = homography_from_pose(t_T_N, n_N, d_N)
        dec = decompose_homography(H, xy_N, n_hint)
        n_hint = dec.n
        twist = sign * final_law(dec.R, dec.t_over_d, eps)
        w_T_c = w_T_c @ twist_exp(dt * np.r_[d_N * twist[:3], twist[3:]])
        if np.linalg.norm(w_T_c[:3, 3]) > 10:
            break
    err = pose_inv(w_T_N) @ w_T_c
    return np.linalg.norm(err[:3, 3]), np.linalg.norm(theta_u(err[:3, :3]))


def test_final_law_converges_from_random_starts(rng):
    w_T_N = _goal()
    for _ in range(30):
        w_T_c = _random_start(rng, w_T_N)
        e_t, e_r = _run_final_law(w_T_c, w_T_N, +1)
        assert e_t < 1e-6 and e_r < 1e-6


def test_final_law_literal_paper_sign_diverges(rng):
    """X = (t_t_N / d_N, θu(t_R_N)) with F = -εX pushes the camera away (our pose convention)."""
    w_T_N = _goal()
    w_T_c = _random_start(rng, w_T_N)
    e0 = np.linalg.norm((pose_inv(w_T_N) @ w_T_c)[:3, 3])
    e_t, _ = _run_final_law(w_T_c, w_T_N, -1, steps=30)
    assert e_t > 2 * e0


def test_pose_error_is_zero_at_goal_and_camera_centre_moves_straight(rng):
    assert np.allclose(pose_error_25d(np.eye(3), np.zeros(3)), 0)
    # under the law, the optical centre's world velocity points at the goal
    w_T_N = _goal()
    w_T_c = _random_start(rng, w_T_N)
    t_T_N = pose_inv(w_T_c) @ w_T_N
    F = final_law(t_T_N[:3, :3], t_T_N[:3, 3], 1.0)
    v_world = w_T_c[:3, :3] @ F[:3]
    to_goal = w_T_N[:3, 3] - w_T_c[:3, 3]
    np.testing.assert_allclose(v_world, to_goal, atol=1e-12)


def test_ibvs_converges_on_points(rng):
    """IBVS with true depths drives the points to their desired positions."""
    X_w = np.c_[rng.uniform(-0.1, 0.1, (8, 2)), np.zeros(8)]
    w_T_star = _goal()
    w_T_c = w_T_star @ twist_exp(np.array([0.02, -0.01, 0.03, 0.05, -0.04, 0.2]))

    def xy_Z(w_T):
        X = (X_w - w_T[:3, 3]) @ w_T[:3, :3]
        return X[:, :2] / X[:, 2:3], X[:, 2]

    xy_star, _ = xy_Z(w_T_star)
    for _ in range(300):
        xy, Z = xy_Z(w_T_c)
        w_T_c = w_T_c @ twist_exp(0.04 * ibvs_twist(xy, xy_star, Z, 2.0))
    np.testing.assert_allclose(xy_Z(w_T_c)[0], xy_star, atol=1e-6)


def test_saturate_keeps_direction():
    tw = np.array([0.3, 0.4, 0.0, 0.0, 2.0, 0.0])
    out, s = saturate(tw, 0.1, 1.0)
    assert np.linalg.norm(out[:3]) == pytest.approx(0.1)
    np.testing.assert_allclose(out / s, tw)
    same, s1 = saturate(tw, 10, 10)
    assert s1 == 1.0 and np.allclose(same, tw)


def test_decompose_with_known_normal_is_exact_and_defined_at_identity(rng):
    from vismem.control import decompose_with_normal

    n = np.array([0.05, -0.1, 1.0])
    n /= np.linalg.norm(n)
    for scale in (1e-6, 1e-3, 0.3):
        for _ in range(20):
            T = np.eye(4)
            T[:3, :3] = so3_exp(rng.normal(0, scale, 3))
            T[:3, 3] = rng.normal(0, min(scale, 0.05), 3)  # the camera stays above the plane
            H = homography_from_pose(T, n, 0.3) * rng.uniform(0.5, 2.0)  # any scale
            R, t = decompose_with_normal(H, n)
            np.testing.assert_allclose(R, T[:3, :3], atol=1e-9)
            np.testing.assert_allclose(t, T[:3, 3] / 0.3, atol=1e-9)
    R, t = decompose_with_normal(np.eye(3), n)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(t, 0.0, atol=1e-12)


def test_appearance_twist_restores_distance_and_tilt(rng):
    from vismem.control import appearance_twist

    w_T_i = _goal()  # the path image: 0.3 m above the plane, looking straight down
    n_w = np.array([0.0, 0.0, -1.0])
    for _ in range(10):
        w_T_c = w_T_i.copy()
        w_T_c[:3, 3] += np.r_[rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.1, 0.1)]
        w_T_c[:3, :3] = w_T_c[:3, :3] @ so3_exp(np.r_[rng.uniform(-0.4, 0.4, 2), 1.0])
        for _ in range(200):
            t_T_i = pose_inv(w_T_c) @ w_T_i
            n_i = pose_inv(w_T_i)[:3, :3] @ n_w
            H = homography_from_pose(t_T_i, n_i, 0.3)
            dec = decompose_homography(H, None, n_i)
            tw = appearance_twist(dec.R, dec.t_over_d, dec.n, 2.0, 2.0)
            w_T_c = w_T_c @ twist_exp(0.04 * np.r_[0.3 * tw[:3], tw[3:]])
        assert w_T_c[2, 3] == pytest.approx(0.3, abs=1e-4)  # back at the path image's height
        assert w_T_c[:3, 2] @ n_w == pytest.approx(1.0, abs=1e-8)  # optical axis along -z


def test_appearance_tilt_part_is_measured_against_the_plane_normal():
    """A path image tilted by 5°: the distance part restores its distance to the plane, the
    tilt part turns the optical axis onto the plane normal (not onto the view's tilt); each
    part alone moves only its own quantity."""
    from vismem.control import appearance_twist

    w_T_i = _goal()
    w_T_i[:3, :3] = w_T_i[:3, :3] @ so3_exp(np.radians([5.0, 0.0, 0.0]))
    n_w = np.array([0.0, 0.0, -1.0])
    d_i = float(w_T_i[2, 3])  # the distance of the view's centre to the plane z = 0

    def run(dist_gain, tilt_gain):
        w_T_c = w_T_i.copy()
        w_T_c[:3, 3] += [0.02, -0.01, 0.05]
        w_T_c[:3, :3] = w_T_c[:3, :3] @ so3_exp(np.radians([-8.0, 6.0, 20.0]))
        for _ in range(300):
            t_T_i = pose_inv(w_T_c) @ w_T_i
            n_i = pose_inv(w_T_i)[:3, :3] @ n_w
            H = homography_from_pose(t_T_i, n_i, d_i)
            dec = decompose_homography(H, None, n_i)
            tw = appearance_twist(dec.R, dec.t_over_d, dec.n, dist_gain, tilt_gain)
            w_T_c = w_T_c @ twist_exp(0.04 * np.r_[d_i * tw[:3], tw[3:]])
        return w_T_c

    w_T_c = run(2.0, 2.0)
    assert w_T_c[2, 3] == pytest.approx(d_i, abs=1e-4)
    assert w_T_c[:3, 2] @ n_w == pytest.approx(1.0, abs=1e-8)  # along the normal, not 5° off
    tilt0 = np.degrees(np.arccos(np.clip(w_T_i[:3, 2] @ n_w, -1, 1)))
    assert tilt0 == pytest.approx(5.0, abs=1e-6)
    only_d = run(2.0, 0.0)
    assert only_d[2, 3] == pytest.approx(d_i, abs=1e-4)
    start_tilt = np.degrees(np.arccos(np.clip(run(0.0, 0.0)[:3, 2] @ n_w, -1, 1)))
    assert np.degrees(np.arccos(np.clip(only_d[:3, 2] @ n_w, -1, 1))) == pytest.approx(
        start_tilt, abs=1e-6
    )
