"""Control laws: the visibility potential (paper eq. 6), its force, the 2.5D law, IBVS.

Sign convention (the one place it is written)
---------------------------------------------
A twist ``(v, ω)`` is the camera's velocity expressed in the *current* camera
frame ψt (OpenCV axes): after a period dt the camera pose is
``w_T_c @ twist_exp(dt * (v, ω))``. Image features then move as
``ṡ = L (v, ω)`` with the classical point interaction matrix L; written for the
*scaled* twist ``(v / d, ω)`` it is ``L_j = [S_j Q_j]`` with ρ_j = Z_j / d
(DESIGN.md §3 step 6, :func:`vismem.geometry.interaction_matrix_scaled`).

The decomposition of ``t_H_N = t_R_N + (t_t_N / d_N) n_Nᵀ`` (it maps points of
the desired image ψN into ψt) gives ``t_T_N``: the pose of the *desired*
camera frame in the *current* one, so ``t_t_N`` is the desired optical centre
seen from the current camera. Moving with (v, ω) changes it as
``d/dt t_T_N = -ξ^ t_T_N``, i.e.

    d/dt t_t_N = -v - ω × t_t_N,        d/dt t_R_N = -[ω]× t_R_N.

So the law ``v = λ t_t_N``, ``ω = λ θu(t_R_N)`` gives
``d/dt |t_t_N|² = -2λ |t_t_N|²`` (the ω × t term is orthogonal to t_t_N) and
``t_R_N(t) = exp((1 - λt) θu)``: both go to zero exponentially, and the optical
centre moves along the straight 3D line to the goal (its world velocity is
``w_R_t v = λ (w_p_N - w_p_t)``). To keep the paper's form ``F_a = -ε X_t`` we
define the error as the pose of the current camera relative to the desired one,
expressed in the current camera's axes:

    X_t = (-t_t_N / d_N, θu(N_R_t)) = -(t_t_N / d_N, θu(t_R_N)),
    F_a = -ε X_t = ε (t_t_N / d_N, θu(t_R_N)),

a scaled twist: the metric translation is ``d̂ · F_a[:3]`` with d̂ the plane
distance estimate. Taking the paper's words literally, ``X = (t_t_N / d_N, θu of
t_R_N)`` with ``-ε X``, drives the camera *away* from the goal under
DESIGN.md's pose convention; :mod:`tests.test_control` checks both.

For the potential law the same holds: ``F_s = -ε L⁺ ∇V`` descends V because
``dV/dt = ∇Vᵀ ṡ = ∇Vᵀ L F_s = -ε ∇Vᵀ L L⁺ ∇V ≤ 0`` (L L⁺ is positive
semi-definite, also for the damped inverse).
"""

from __future__ import annotations

import numpy as np

from vismem.geometry import _cross, interaction_matrix_scaled, normalise_H, theta_u


# --------------------------------------------------------------------------- potential
def g(x: np.ndarray, k: float, t: float) -> np.ndarray:
    """The paper's ramp g(x) = x (atan(kπx)/π + t): ≈ 0 far inside, ≈ x far outside (t = 1/2)."""
    x = np.asarray(x, float)
    return x * (np.arctan(k * np.pi * x) / np.pi + t)


def dg(x: np.ndarray, k: float, t: float) -> np.ndarray:
    """g'(x) = atan(kπx)/π + t + kx / (1 + (kπx)²)."""
    x = np.asarray(x, float)
    kpx = k * np.pi * x
    return np.arctan(kpx) / np.pi + t + k * x / (1.0 + kpx * kpx)


def visibility_potential(
    uv: np.ndarray, C_free: tuple[float, float, float, float], k: float, t: float
) -> tuple[float, np.ndarray]:
    """V = Σ_j g(u_j-u_M) + g(v_j-v_M) + g(u_m-u_j) + g(v_m-v_j) and dV/duv, (n, 2).

    ``C_free = (u_m, u_M, v_m, v_M)`` in pixels. With t = 1/2 the constant part
    of g far inside (g → -1/(kπ²)) is removed so that V ≈ 0 when every point
    is well inside C_free (the paper says V is null there).
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    u_m, u_M, v_m, v_M = C_free
    a = np.stack([uv[:, 0] - u_M, uv[:, 1] - v_M, u_m - uv[:, 0], v_m - uv[:, 1]], axis=1)
    floor = -1.0 / (k * np.pi**2) if t == 0.5 else 0.0
    V = float(np.sum(g(a, k, t) - floor))
    d = dg(a, k, t)
    grad = np.stack([d[:, 0] - d[:, 2], d[:, 1] - d[:, 3]], axis=1)
    return V, grad


def grad_uv_to_xy(grad_uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Carry dV/duv to dV/dxy through u = fx x + s y + cx, v = fy y + cy: ∂V/∂xy = ∂V/∂uv · K₂ₓ₂."""
    return np.asarray(grad_uv, float).reshape(-1, 2) @ np.asarray(K, float)[:2, :2]


# --------------------------------------------------------------------------- solvers
def damped_pinv(
    L: np.ndarray, mu: float, relative: bool = True, weights: np.ndarray | None = None
) -> np.ndarray:
    """(LᵀL + μ' W)⁻¹ Lᵀ, with μ' = μ · trace(LᵀL) / n_cols when ``relative``, W = diag(weights).

    The attracted points of one matching set often lie along one image border,
    where translation along x and rotation about y move them alike; the plain
    pseudo-inverse then returns huge opposing components (DESIGN.md §3,
    "Conditioning"). Damping bounds the twist and keeps descent on V. Unequal
    ``weights`` (default all 1) make some components of the twist costlier
    than others (e.g. tilting the camera), so the solution prefers the rest.
    """
    L = np.asarray(L, float)
    A = L.T @ L
    lam = mu * np.trace(A) / A.shape[0] if relative else mu
    W = np.eye(A.shape[0]) if weights is None else np.diag(np.asarray(weights, float))
    return np.linalg.solve(A + lam * W, L.T)


def potential_force(
    xy: np.ndarray,
    rho: np.ndarray,
    grad_xy: np.ndarray,
    eps: float,
    mu: float,
    relative: bool = True,
    weights: np.ndarray | None = None,
    J: np.ndarray | None = None,
) -> np.ndarray:
    """Scaled twist (v/d, ω) = -ε L⁺ ∇V, L = [S Q] of the points ``xy`` (n, 2), ρ = Z/d (n,).

    ``mu = 0`` gives the plain (Moore–Penrose) pseudo-inverse, otherwise
    :func:`damped_pinv` with ``weights``. With a robot Jacobian ``J`` (6×m, scaled twist =
    J u) the result is the robot command u = -ε (L J)⁺ ∇V instead.
    """
    L = interaction_matrix_scaled(np.asarray(xy, float), np.asarray(rho, float))
    if J is not None:
        L = L @ J
    gvec = np.asarray(grad_xy, float).reshape(-1)
    if mu <= 0:
        return -eps * (np.linalg.pinv(L) @ gvec)
    return -eps * (damped_pinv(L, mu, relative, weights) @ gvec)


def scaled_jacobian(J_r: np.ndarray, d_hat: float) -> np.ndarray:
    """The robot Jacobian for scaled twists: (v/d, ω) = J_s u when the metric camera twist
    (v, ω) = ``J_r`` u and d = ``d_hat`` (the rows of v divided by d̂)."""
    J_s = np.array(J_r, float)
    J_s[:3] /= d_hat
    return J_s


def through_robot(twist_s: np.ndarray, J_s: np.ndarray | None) -> np.ndarray:
    """The robot command u whose scaled camera twist J_s u is nearest ``twist_s`` (least
    squares, J_s⁺ twist_s); the twist itself for a 6-DOF camera (``J_s`` None)."""
    if J_s is None:
        return np.asarray(twist_s, float)
    return np.linalg.pinv(J_s) @ np.asarray(twist_s, float)


def appearance_twist(
    R: np.ndarray,
    t_over_d: np.ndarray,
    n: np.ndarray,
    distance_gain: float,
    tilt_gain: float,
) -> np.ndarray:
    """Scaled twist that brings the camera back to a path image's distance to the plane and
    its optical axis onto the plane normal.

    From the decomposition ``t_H_i = R + (t/d) nᵀ``: the plane normal in the
    current frame is ``n_t = R n`` (the estimated normal) and the distance ratio
    ``d_t / d_i = 1 + n_tᵀ t/d``. Since ``ḋ_t = -n_tᵀ v`` and ``ṅ_t = -ω × n_t``, the
    distance part ``v/d = λ_d (d_t/d_i - 1) n_t`` drives the ratio to 1 and the tilt part
    ``ω = λ_t z × n_t`` (z the optical axis, n_t oriented along it) turns n_t onto z, both
    exponentially: the tilt is measured against the estimated plane normal, not against
    the path image's own tilt.
    """
    n_t = np.asarray(R, float) @ np.asarray(n, float)
    ratio = 1.0 + float(n_t @ np.asarray(t_over_d, float))
    z = np.array([0.0, 0.0, 1.0 if n_t[2] >= 0 else -1.0])
    return np.concatenate((distance_gain * (ratio - 1.0) * n_t, tilt_gain * _cross(z, n_t)))


# --------------------------------------------------------------------------- 2.5D law
def pose_error_25d(t_R_N: np.ndarray, t_t_N_over_d: np.ndarray) -> np.ndarray:
    """X_t = -(t_t_N / d_N, θu(t_R_N)): the current camera relative to the desired one."""
    return -np.concatenate([np.asarray(t_t_N_over_d, float).reshape(3), theta_u(t_R_N)])


def final_law(t_R_N: np.ndarray, t_t_N_over_d: np.ndarray, eps: float) -> np.ndarray:
    """Scaled twist F_a = -ε X_t (Malis' 2.5D / hybrid law): drives ``t_T_N`` to identity."""
    return -eps * pose_error_25d(t_R_N, t_t_N_over_d)


def decompose_with_normal(H: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t/d)`` of ``H = R + (t/d) nᵀ`` (any scale) for a known unit normal ``n``.

    Vectors a ⊥ n are mapped by the rotation alone (``H a = R a`` once H is scaled
    so that its middle singular value is 1), so R is the rotation nearest to
    ``[Ha, Hb, Ha × Hb] [a, b, n]ᵀ`` for an orthonormal basis (a, b) of n's
    plane, and ``t/d = (H - R) n``. Well conditioned also when t/d → 0, where
    the normal of the algebraic decomposition is unobservable.
    """
    Hn = normalise_H(np.asarray(H, float))
    n = np.asarray(n, float) / np.linalg.norm(n)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    ua, ub = Hn @ a, Hn @ b
    M = np.column_stack([ua, ub, np.cross(ua, ub)]) @ np.column_stack([a, b, n]).T
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, (Hn - R) @ n


# --------------------------------------------------------------------------- IBVS
def ibvs_twist(
    xy: np.ndarray,
    xy_star: np.ndarray,
    Z_or_rho: np.ndarray | None,
    gain: float,
    mu: float = 0.0,
    L: np.ndarray | None = None,
    J: np.ndarray | None = None,
) -> np.ndarray:
    """Classical IBVS v = -λ L⁺ (s - s*) with L = [S Q] at the current points.

    With depths Z the twist is metric; with ρ = Z / d it is the scaled twist
    (v / d, ω). ``mu > 0`` uses :func:`damped_pinv` (relative damping). An interaction
    matrix ``L`` built otherwise (at s*, or a mean) replaces the one at the current points;
    with a robot Jacobian ``J`` (twist = J u) the result is u = -λ (L J)⁺ (s - s*).
    """
    if L is None:
        L = interaction_matrix_scaled(np.asarray(xy, float), np.asarray(Z_or_rho, float))
    if J is not None:
        L = L @ J
    e = (np.asarray(xy, float) - np.asarray(xy_star, float)).reshape(-1)
    Lp = damped_pinv(L, mu) if mu > 0 else np.linalg.pinv(L)
    return -gain * (Lp @ e)


def saturate(twist: np.ndarray, v_max: float, w_max: float) -> tuple[np.ndarray, float]:
    """Scale the whole twist uniformly so |v| ≤ v_max and |ω| ≤ w_max; returns (twist, scale)."""
    twist = np.asarray(twist, float)
    nv, nw = float(np.linalg.norm(twist[:3])), float(np.linalg.norm(twist[3:]))
    s = 1.0
    if v_max > 0 and nv > v_max:
        s = min(s, v_max / nv)
    if w_max > 0 and nw > w_max:
        s = min(s, w_max / nw)
    return twist * s, s
