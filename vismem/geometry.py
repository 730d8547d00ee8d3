"""Rigid motions and homographies, in the paper's notation.

Conventions (DESIGN.md §2): a pose ``a_T_b`` (4×4) maps coordinates of frame b
into frame a; ``t_H_i`` maps points of image i into image t, so
``t_H_k = t_H_i @ i_H_k``; ``G`` is a pixel homography and ``H = K⁻¹ G K`` the
Euclidean one; the plane is ``n_bᵀ X_b = d_b`` in frame b, n pointing away
from camera b, so ``a_H_b = a_R_b + (a_t_b / d_b) n_bᵀ``. Points are ``(N, 2)``
arrays: ``uv`` in pixels, ``xy`` in normalised coordinates (``m = K⁻¹ p``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from vismem.log import logger
from vismem.options import option


def skew(w: np.ndarray) -> np.ndarray:
    """The 3×3 matrix [w]× such that [w]× v = w × v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([w]×) (Rodrigues)."""
    theta = float(np.linalg.norm(w))
    W = skew(w)
    if theta < 1e-9:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + np.sin(theta) / theta * W + (1.0 - np.cos(theta)) / theta**2 * W @ W


def twist_exp(xi: np.ndarray) -> np.ndarray:
    """The 4×4 rigid motion exp(ξ^) of a twist ξ = (v, ω).

    For a camera moving with the constant twist ξ expressed in its own frame
    for a time dt, ``w_T_c(t + dt) = w_T_c(t) @ twist_exp(dt * ξ)``.
    """
    v, w = np.asarray(xi[:3], float), np.asarray(xi[3:], float)
    theta = float(np.linalg.norm(w))
    W = skew(w)
    if theta < 1e-9:
        V = np.eye(3) + 0.5 * W + W @ W / 6.0
    else:
        V = (
            np.eye(3)
            + (1.0 - np.cos(theta)) / theta**2 * W
            + (theta - np.sin(theta)) / theta**3 * W @ W
        )
    T = np.eye(4)
    T[:3, :3] = so3_exp(w)
    T[:3, 3] = V @ v
    return T


def pose_inv(a_T_b: np.ndarray) -> np.ndarray:
    """``b_T_a`` from ``a_T_b``, without a general matrix inverse."""
    R, t = a_T_b[:3, :3], a_T_b[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


# --------------------------------------------------------------------------- points and cameras


def to_homogeneous(pts: np.ndarray) -> np.ndarray:
    """``(N, 2)`` points (``uv`` pixels or ``xy`` normalised) as ``(N, 3)`` rows ``(·, ·, 1)``."""
    pts = np.asarray(pts, float).reshape(-1, 2)
    return np.concatenate([pts, np.ones((len(pts), 1))], axis=1)


def row_norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norms of the rows of ``x`` (n, k): ``np.linalg.norm(x, axis=1)`` bit for bit
    (the same square, sum and root), without its ~5 µs of dispatch in the servo's inner loop."""
    return np.sqrt(np.add.reduce(x * x, axis=1))


def apply_homography(G: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Map ``(N, 2)`` points through a homography: ``uv_a = G · uv_b`` for ``G = a_G_b``.

    Works alike for pixel homographies on ``uv`` and Euclidean ones on ``xy``.
    Points sent to infinity come back as ``inf``/``nan``.
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    p = uv @ G[:, :2].T + G[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[:, :2] / p[:, 2:3]


def pixel_to_normalised(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Pixels ``uv`` → normalised coordinates ``xy`` (``m = K⁻¹ p``), both ``(N, 2)``."""
    return apply_homography(np.linalg.inv(K), uv)


def normalised_to_pixel(K: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Normalised coordinates ``xy`` → pixels ``uv`` (``p = K m``), both ``(N, 2)``."""
    return apply_homography(np.asarray(K, float), xy)


def euclidean_from_pixel(a_G_b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray) -> np.ndarray:
    """The Euclidean ``a_H_b = K_a⁻¹ a_G_b K_b`` (up to scale, as ``G``)."""
    return np.linalg.solve(K_a, a_G_b @ K_b)


def pixel_from_euclidean(a_H_b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray) -> np.ndarray:
    """The pixel ``a_G_b = K_a a_H_b K_b⁻¹`` (up to scale, as ``H``)."""
    return K_a @ a_H_b @ np.linalg.inv(K_b)


def normalise_H(H: np.ndarray, how: str = "median_sv") -> np.ndarray:
    """Fix the free scale of one homography ``(3, 3)`` or a stack ``(..., 3, 3)``.

    ``how``:

    - ``"median_sv"`` (default, the one for Euclidean homographies): divide by
      the middle singular value and fix the sign so that ``det > 0``. For a
      plane-induced ``a_H_b = a_R_b + (a_t_b/d_b) n_bᵀ`` the middle singular
      value is exactly 1 (Faugeras & Lustman 1988; Malis & Vargas 2007), and
      ``det = 1 + n_bᵀ a_R_bᵀ a_t_b/d_b = d_a/d_b > 0`` when both cameras are on
      the same side of the plane; so this recovers the true ``H``, sign
      included, which decomposition and ρ need.
    - ``"h33"``: ``H[2, 2] = 1`` (OpenCV's habit; for pixel ``G`` and display).
    - ``"det"``: ``det = 1`` (real cube root, so the sign is fixed too).
    """
    H = np.asarray(H, float)
    if how == "median_sv":
        s = np.linalg.svd(H, compute_uv=False)[..., 1]
        sign = np.where(np.linalg.det(H) < 0, -1.0, 1.0)
        return H / (s * sign)[..., None, None]
    if how == "h33":
        return H / H[..., 2:3, 2:3]
    if how == "det":
        return H / np.cbrt(np.linalg.det(H))[..., None, None]
    raise ValueError(f"normalise_H: unknown how={how!r} (median_sv, h33, det)")


def homography_from_pose(a_T_b: np.ndarray, n_b: np.ndarray, d_b: float) -> np.ndarray:
    """Ground-truth ``a_H_b = a_R_b + (a_t_b / d_b) n_bᵀ`` for the plane ``n_bᵀ X_b = d_b``."""
    n_b = np.asarray(n_b, float)
    return a_T_b[:3, :3] + np.outer(a_T_b[:3, 3] / d_b, n_b)


# --------------------------------------------------------------------------- estimation

HomographyMethod = Literal["usac_magsac", "usac_default", "ransac", "lmeds", "dlt"]


@dataclass(frozen=True)
class HomographyOptions:
    """Robust pixel-homography estimation: the keyword arguments of :func:`estimate_homography`."""

    method: HomographyMethod = option(
        "usac_magsac",
        doc="estimator: usac_magsac (MAGSAC++), usac_default (MSAC+LO), ransac, lmeds, "
        "dlt (least squares on all points, no outlier rejection)",
    )
    threshold_px: float = option(
        3.0,
        doc="inlier threshold on the transfer error (MAGSAC: its upper bound)",
        unit="px",
        min=0,
    )
    confidence: float = option(
        0.999, doc="probability of drawing an outlier-free sample", min=0, max=1
    )
    max_iters: int = option(2000, doc="maximum number of robust-estimation iterations", min=1)
    seed: int = option(
        0, doc="random state of the USAC sampler (ransac/lmeds use OpenCV's fixed one)"
    )


def _hartley(uv: np.ndarray) -> np.ndarray:
    """The similarity that moves ``uv`` to zero mean and mean distance √2."""
    c = uv.mean(axis=0)
    s = np.sqrt(2.0) / max(float(np.mean(np.linalg.norm(uv - c, axis=1))), 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _collinear(uv: np.ndarray, tol: float = 1e-3) -> bool:
    """True when the points lie (nearly) on one line, which leaves a homography undetermined."""
    c = uv - uv.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    return bool(len(s) < 2 or s[1] <= tol * max(s[0], 1e-300))


def _degenerate(G: np.ndarray, uv_dst: np.ndarray, uv_src: np.ndarray) -> bool:
    """True when ``G`` is not finite, (nearly) singular once the points are conditioned, or
    supported by collinear inliers."""
    if G is None or np.size(G) != 9 or not np.all(np.isfinite(G)):
        return True
    if _collinear(uv_src) or _collinear(uv_dst):
        return True
    Gn = _hartley(uv_dst) @ G @ np.linalg.inv(_hartley(uv_src))
    s = np.linalg.svd(Gn, compute_uv=False)
    return bool(s[2] <= 1e-9 * s[0])


def estimate_homography(
    uv_dst: np.ndarray,
    uv_src: np.ndarray,
    method: HomographyMethod = "usac_magsac",
    threshold_px: float = 3.0,
    confidence: float = 0.999,
    max_iters: int = 2000,
    seed: int = 0,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Robustly estimate ``dst_G_src`` (``uv_dst ∝ G uv_src``) with OpenCV.

    Returns ``(G, inlier_mask)`` with ``G[2, 2] = 1``, or ``(None, mask)`` with
    fewer than 4 points or when OpenCV finds no model, fewer than 4 inliers or
    a degenerate (rank-deficient) one. The USAC methods run through
    ``cv2.UsacParams`` so that ``seed`` sets their sampler's random state: the
    result is a function of the inputs and the seed only. OpenCV's ``ransac``
    and ``lmeds`` draw from a fixed internal state and are deterministic too;
    ``seed`` does not change them. ``dlt`` fits all points (OpenCV's method 0:
    normalised DLT, then Levenberg–Marquardt).
    """
    uv_dst = np.asarray(uv_dst, np.float64).reshape(-1, 2)
    uv_src = np.asarray(uv_src, np.float64).reshape(-1, 2)
    if len(uv_dst) != len(uv_src):
        raise ValueError(f"estimate_homography: {len(uv_dst)} dst points but {len(uv_src)} src")
    n = len(uv_src)
    mask = np.zeros(n, bool)
    if n < 4:
        return None, mask
    if method == "dlt":
        G, m = cv2.findHomography(uv_src, uv_dst, 0)
        m = np.ones(n, np.uint8)
    elif method in ("ransac", "lmeds"):
        flag = cv2.RANSAC if method == "ransac" else cv2.LMEDS
        G, m = cv2.findHomography(
            uv_src, uv_dst, flag, threshold_px, maxIters=max_iters, confidence=confidence
        )
    elif method in ("usac_magsac", "usac_default"):
        p = cv2.UsacParams()
        p.threshold = float(threshold_px)
        p.confidence = float(confidence)
        p.maxIterations = int(max_iters)
        p.randomGeneratorState = int(seed) & 0x7FFFFFFF
        p.sampler = cv2.SAMPLING_UNIFORM
        if method == "usac_magsac":  # as OpenCV's USAC_MAGSAC preset
            p.score = cv2.SCORE_METHOD_MAGSAC
            p.loMethod = cv2.LOCAL_OPTIM_SIGMA
            p.final_polisher = cv2.MAGSAC
        try:
            G, m = cv2.findHomography(uv_src, uv_dst, p)
        except cv2.error:  # USAC raises on some degenerate inputs instead of returning empty
            G, m = None, None
    else:
        raise ValueError(f"estimate_homography: unknown method {method!r}")
    if G is None or m is None or np.size(G) != 9:
        return None, mask
    mask = np.asarray(m).ravel().astype(bool)
    if mask.sum() < 4 or _degenerate(G, uv_dst[mask], uv_src[mask]):
        return None, mask
    return G / G[2, 2], mask


def transfer_error(G: np.ndarray, uv_dst: np.ndarray, uv_src: np.ndarray) -> np.ndarray:
    """Per-point transfer error ``‖uv_dst − G(uv_src)‖`` in the units of ``uv_dst``, ``(N,)``."""
    return np.linalg.norm(apply_homography(G, uv_src) - np.asarray(uv_dst, float), axis=1)


def refine_homography(
    uv_dst: np.ndarray,
    uv_src: np.ndarray,
    G: np.ndarray,
    mask: np.ndarray | None = None,
    max_iters: int = 20,
) -> np.ndarray:
    """Levenberg–Marquardt refinement of ``dst_G_src`` on the transfer error of the inliers.

    Minimises Σ‖uv_dst − G(uv_src)‖² over the points of ``mask`` (all if None),
    starting from ``G``, in Hartley-normalised coordinates (the 9 entries with
    the scale fixed by renormalising to unit norm after each step). Returns
    ``G`` with ``G[2, 2] = 1``; the start if there are fewer than 4 points.
    """
    uv_dst = np.asarray(uv_dst, float).reshape(-1, 2)
    uv_src = np.asarray(uv_src, float).reshape(-1, 2)
    if mask is not None:
        uv_dst, uv_src = uv_dst[mask], uv_src[mask]
    if len(uv_src) < 4:
        return G / G[2, 2]
    Td, Ts = _hartley(uv_dst), _hartley(uv_src)
    xd = apply_homography(Td, uv_dst)
    xs = to_homogeneous(apply_homography(Ts, uv_src))
    h = (Td @ G @ np.linalg.inv(Ts)).ravel()
    h /= np.linalg.norm(h)

    def residual(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = xs @ h.reshape(3, 3).T
        return p, (p[:, :2] / p[:, 2:3] - xd).ravel()

    p, r = residual(h)
    cost, lam = float(r @ r), 1e-3
    for _ in range(max_iters):
        w = p[:, 2:3]
        proj = p[:, :2] / w
        J = np.zeros((len(xs), 2, 9))
        J[:, 0, 0:3] = xs / w
        J[:, 1, 3:6] = xs / w
        J[:, 0, 6:9] = -proj[:, 0:1] * xs / w
        J[:, 1, 6:9] = -proj[:, 1:2] * xs / w
        J = J.reshape(-1, 9)
        A, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(10):
            step = np.linalg.solve(A + lam * (np.diag(np.diag(A)) + 1e-12 * np.eye(9)), -g)
            h_new = h + step
            h_new /= np.linalg.norm(h_new)
            p_new, r_new = residual(h_new)
            c_new = float(r_new @ r_new)
            if np.isfinite(c_new) and c_new < cost:
                h, p, r, lam, improved = h_new, p_new, r_new, lam * 0.3, True
                done = cost - c_new <= 1e-14 * max(cost, 1e-300)
                cost = c_new
                break
            lam *= 10.0
        if not improved or done:
            break
    G_out = np.linalg.inv(Td) @ h.reshape(3, 3) @ Ts
    return G_out / G_out[2, 2]


# --------------------------------------------------------------------------- decomposition


@dataclass(frozen=True)
class HomographyDecomposition:
    """The chosen solution of ``a_H_b = R + t_over_d nᵀ`` and every candidate.

    ``R = a_R_b``, ``t_over_d = a_t_b / d_b``, ``n = n_b`` (unit normal of the
    plane in frame b, pointing away from camera b). ``candidates`` holds all
    the algebraic solutions ``(R, t_over_d, n)``, ``feasible`` which of them
    passed the visibility test, ``index`` the chosen one. For a pure rotation
    there is one candidate with ``t_over_d = 0`` and ``n`` = the hint.
    """

    R: np.ndarray
    t_over_d: np.ndarray
    n: np.ndarray
    candidates: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    feasible: tuple[bool, ...]
    index: int
    pure_rotation: bool


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` for 3-vectors (np.cross costs ~20 µs a call here)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _homography_solutions(
    H: np.ndarray, s: np.ndarray, Vt: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The four ``(R, t/d, n)`` of a normalised ``H`` (σ₂ = 1, det > 0) given its SVD.

    Faugeras & Lustman's SVD construction as written by Ma, Soatto, Košecká &
    Sastry ("An Invitation to 3-D Vision", Algorithm 5.2), whose convention
    ``X_2 = R X_1 + T``, ``H = R + T Nᵀ/d`` with ``N, d`` in frame 1 is ours
    with 1 = b (source) and 2 = a (destination).
    """
    V = Vt.T
    if np.linalg.det(V) < 0:
        V = -V
    v1, v2, v3 = V[:, 0], V[:, 1], V[:, 2]
    s1, s3 = s[0] ** 2, s[2] ** 2
    a, b = np.sqrt(max(1.0 - s3, 0.0)), np.sqrt(max(s1 - 1.0, 0.0))
    c = np.sqrt(max(s1 - s3, 1e-300))
    out = []
    Hv2 = H @ v2
    for u in ((a * v1 + b * v3) / c, (a * v1 - b * v3) / c):
        n = _cross(v2, u)
        Hu = H @ u
        # R maps the orthonormal frame (v2, u, n) onto (Hv2, Hu, Hv2 × Hu)
        # np.outer(a, b) is a[:, None] * b[None, :], without its ~5 µs of dispatch
        R = Hv2[:, None] * v2 + Hu[:, None] * u + _cross(Hv2, Hu)[:, None] * n
        t = (H - R) @ n
        out.append((R, t, n))
    out += [(R, -t, -n) for R, t, n in out]
    return out


def _polar_rotation(H: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(H)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1.0, 1.0, -1.0]) @ Vt
    return R


def decompose_homography(
    H: np.ndarray,
    xy_visible: np.ndarray | None = None,
    n_hint: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 1.0),
    xy_visible_a: np.ndarray | None = None,
    pure_rotation_tol: float = 1e-7,
) -> HomographyDecomposition:
    """Decompose a Euclidean ``a_H_b`` (any scale) into ``a_R_b``, ``a_t_b/d_b``, ``n_b``.

    ``H`` maps normalised points of frame b into frame a. Its scale is fixed by
    :func:`normalise_H` (middle singular value 1, det > 0), which gives four
    algebraic solutions in two pairs ``(R, t/d, n)`` / ``(R, −t/d, −n)``.
    Selection (DESIGN.md §3):

    1. keep the solutions under which the plane is in front: every visible
       point ``m_b = (x, y, 1)`` of frame b (``xy_visible``; the principal
       ray ``(0, 0, 1)`` when None, i.e. ``n_z > 0``) has depth
       ``Z_b = d_b / (nᵀ m_b) > 0``, and every point ``m_a`` seen in frame a
       (``xy_visible_a``, optional) has ``Z_a > 0``, i.e. ``(R n)ᵀ m_a > 0``
       (``1 + nᵀRᵀt/d = det H > 0`` holds for every solution). Points of b
       carried by H into a add nothing: ``(Rn)ᵀ H m_b = det H · nᵀ m_b``.
       If no solution passes for all points, those passing for most are kept;
    2. among those, take the one whose normal is closest to ``n_hint`` (the
       previous estimate of ``n_b``; a configured prior, (0, 0, 1) by
       default, as ViSP does).

    The visibility test alone usually leaves two solutions: only the hint
    tells them apart, so pass the previous estimate whenever there is one.
    When the singular values of H are equal within ``pure_rotation_tol``
    (t/d ≈ 0: pure rotation or no motion) the normal is unobservable: the
    result is the rotation nearest to H, ``t_over_d = 0`` and ``n = n_hint``.
    """
    n_hint = np.asarray(n_hint, float)
    n_hint = n_hint / np.linalg.norm(n_hint)
    H = np.asarray(H, float)
    _, s, Vt = np.linalg.svd(H)
    scale = s[1] if np.linalg.det(H) > 0 else -s[1]  # normalise_H(H), sharing the SVD
    Hn, s = H / scale, s / s[1]
    if s[0] - s[2] < pure_rotation_tol:
        R = _polar_rotation(Hn)
        cand = ((R, np.zeros(3), n_hint.copy()),)
        return HomographyDecomposition(R, np.zeros(3), n_hint.copy(), cand, (True,), 0, True)
    sols = _homography_solutions(Hn, s, Vt)
    m_b = np.array([[0.0, 0.0, 1.0]]) if xy_visible is None else to_homogeneous(xy_visible)
    m_a = None if xy_visible_a is None else to_homogeneous(xy_visible_a)
    # solutions 3 and 4 are 1 and 2 with (−t, −n): their products are the same ones negated
    # (exactly: IEEE rounding is symmetric), so each pair's depths are counted on one product
    passed = [0] * 4
    for j, (R, _, n) in enumerate(sols[:2]):
        zb = m_b @ n
        passed[j], passed[j + 2] = int(np.count_nonzero(zb > 0)), int(np.count_nonzero(zb < 0))
        if m_a is not None:
            za = m_a @ (R @ n)
            passed[j] += int(np.count_nonzero(za > 0))
            passed[j + 2] += int(np.count_nonzero(za < 0))
    total = len(m_b) + (0 if m_a is None else len(m_a))
    best_k = max(passed)
    if best_k < total:
        logger.debug(
            "decompose_homography: no solution has every point in front (%d/%d)", best_k, total
        )
    feasible = tuple(k == best_k for k in passed)
    idx = max((i for i in range(len(sols)) if feasible[i]), key=lambda i: sols[i][2] @ n_hint)
    R, t, n = sols[idx]
    return HomographyDecomposition(R, t, n, tuple(sols), feasible, idx, False)


# --------------------------------------------------------------------------- depth ratio and L


def rho_ratios(
    decomp: HomographyDecomposition, pts_a: np.ndarray, K: np.ndarray | None = None
) -> np.ndarray:
    """Depth ratios ``ρ_j = Z_{a,j} / d_b`` (paper eq. 1) of points seen in image a, ``(N,)``.

    ``decomp`` is the decomposition of ``a_H_b`` with a = the current image t and
    b = the path image i*+1; ``pts_a`` are the points' normalised ``xy`` in
    image a, or pixels ``uv`` if ``K`` is given.

    Derivation. With ``R = a_R_b``, ``t = a_t_b``, a point of the plane
    satisfies ``n_bᵀ X_b = d_b`` and ``X_b = Rᵀ (X_a − t)``, hence
    ``n_bᵀ Rᵀ X_a = d_b + n_bᵀ Rᵀ t``: the plane in frame a has normal
    ``n_a = R n_b`` and distance ``d_a = d_b + n_aᵀ t``. With ``X_a = Z_a m_a``,
    ``m_a = (x, y, 1)``::

        ρ_j = Z_a / d_b = (1 + n_bᵀ Rᵀ (t / d_b)) / (n_bᵀ Rᵀ m_a).

    This is the paper's eq. (1) as printed in §III-A (with ¹R₂ᵀ). The version
    printed in §III-B.5 (``n_{i*+1}ᵀ ᵗR_{i*+1}`` without the transpose) is
    wrong for ``ᵗR_{i*+1}`` in the paper's own convention (it would need
    ``^{i*+1}R_t``); tests/test_geometry.py shows it departs from the true
    depth ratio on a generic pose. The numerator ``1 + n_bᵀRᵀt/d_b = d_a/d_b``
    equals ``det(a_H_b)`` for the normalised H.
    """
    xy = np.asarray(pts_a, float).reshape(-1, 2)
    if K is not None:
        xy = pixel_to_normalised(K, xy)
    n_a = decomp.R @ decomp.n
    return (1.0 + float(n_a @ decomp.t_over_d)) / (xy @ n_a[:2] + n_a[2])


def interaction_matrix(xy: np.ndarray, Z: np.ndarray | float) -> np.ndarray:
    """Classic point interaction matrix ``L`` ``(2N, 6)`` for the camera twist ``(v, ω)``.

    ``ẋy = L (v, ω)`` with ``(v, ω)`` the camera's velocity in its own frame
    (the convention of :func:`twist_exp`); rows are interleaved (x₀, y₀, x₁,
    y₁, …), i.e. they match ``xy.ravel()``. ``Z`` is the depth of each point in
    the camera frame (scalar or ``(N,)``).
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    x, y = xy[:, 0], xy[:, 1]
    iZ = 1.0 / np.broadcast_to(np.asarray(Z, float), x.shape)
    L = np.empty((len(xy), 2, 6))
    # row x: (-1/Z, 0, x/Z, xy, -(1 + x²), y); row y: (0, -1/Z, y/Z, 1 + y², -xy, -x)
    L[:, 0, 0], L[:, 0, 1], L[:, 0, 2] = -iZ, 0.0, x * iZ
    L[:, 0, 3], L[:, 0, 4], L[:, 0, 5] = x * y, -(1.0 + x * x), y
    L[:, 1, 0], L[:, 1, 1], L[:, 1, 2] = 0.0, -iZ, y * iZ
    L[:, 1, 3], L[:, 1, 4], L[:, 1, 5] = 1.0 + y * y, -x * y, -x
    return L.reshape(-1, 6)


def interaction_matrix_scaled(xy: np.ndarray, rho: np.ndarray | float) -> np.ndarray:
    """``L = [S Q]`` ``(2N, 6)`` for the scaled twist ``(v / d, ω)`` (paper §III-B.5).

    ``S_j = [[−1/ρ_j, 0, x/ρ_j], [0, −1/ρ_j, y/ρ_j]]``,
    ``Q_j = [[xy, −(1+x²), y], [1+y², −xy, −x]]`` with ``ρ_j = Z_j / d``: it is
    the classic matrix with ``Z`` replaced by ``ρ``, since ``v/Z = (v/d)/ρ``.
    Rows interleaved as in :func:`interaction_matrix`.
    """
    return interaction_matrix(xy, rho)


# --------------------------------------------------------------------------- rotations


def theta_u(R: np.ndarray) -> np.ndarray:
    """Axis-angle ``θu`` (3,) of a rotation, θ ∈ [0, π], accurate near 0 and near π."""
    R = np.asarray(R, float)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # 2 sinθ u
    sw = float(np.linalg.norm(w))
    c2 = float(np.trace(R)) - 1.0  # 2 cosθ
    theta = float(np.arctan2(sw, c2))
    if c2 > -1.8:  # θ below ~154°: u from the antisymmetric part is well conditioned
        if sw < 1e-12:
            return 0.5 * w
        return w * (theta / sw)
    # near π, sinθ → 0: read u from the symmetric part (1 − cosθ) u uᵀ
    cos_t = 0.5 * c2
    M = (0.5 * (R + R.T) - cos_t * np.eye(3)) / (1.0 - cos_t)
    j = int(np.argmax(np.diag(M)))
    u = M[:, j] / np.sqrt(M[j, j])
    u /= np.linalg.norm(u)
    if u @ w < 0:
        u = -u
    return theta * u


def rotation_from_theta_u(tu: np.ndarray) -> np.ndarray:
    """Rotation matrix of the axis-angle vector ``θu`` (inverse of :func:`theta_u`)."""
    return so3_exp(np.asarray(tu, float))


def slerp_rotation(R0: np.ndarray, R1: np.ndarray, s: float | np.ndarray) -> np.ndarray:
    """Geodesic interpolation ``R0 exp(s log(R0ᵀ R1))``: R0 at s=0, R1 at s=1.

    ``s`` scalar gives ``(3, 3)``; an array of k values gives ``(k, 3, 3)``.
    """
    tu = theta_u(R0.T @ R1)
    s_arr = np.asarray(s, float)
    if s_arr.ndim == 0:
        return R0 @ so3_exp(float(s_arr) * tu)
    return np.stack([R0 @ so3_exp(si * tu) for si in s_arr.ravel()])


def interpolate_pose_scaled(
    theta_u_ab: np.ndarray, t_over_d: np.ndarray, s: float
) -> tuple[np.ndarray, np.ndarray]:
    """An intermediate frame between a (s = 0) and b (s = 1), given θu of the rotation from
    a to b (either way round of a half turn) and ``a_t_b/d_b``.

    Returns ``(a_R_s, a_t_s / d_b)``: geodesic rotation ``exp(s θu)`` and
    straight-line translation ``s · a_t_b/d_b`` (the "temporal decomposition"
    of the collineation used by the paper's baseline [18]). The homography the
    intermediate camera would see is then ``s_H_b = s_R_b + (s_t_b/d_b) n_bᵀ``
    with ``s_R_b = a_R_sᵀ a_R_b`` and ``s_t_b = a_R_sᵀ (a_t_b − a_t_s)``.
    """
    R_s = so3_exp(float(s) * np.asarray(theta_u_ab, float))
    return R_s, float(s) * np.asarray(t_over_d, float)
