"""Point tracking for the servo loop: pyramidal KLT with a forward–backward check, and the
template refinement of points that enter the view from a prediction.

KLT (the paper's Shi–Tomasi–Kanade tracker) follows points from one frame to
the next; the forward–backward check tracks them back and rejects those that
do not return within a threshold. A point that *enters* the tracked set is a
prediction through a homography ``t_G_i``, with the error of that homography;
:func:`refine_entering_points` corrects it by matching a small patch of the
path image, warped into the current view by the local affine approximation of
``t_G_i``, so that prediction error does not become tracking error.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from vismem.geometry import row_norms
from vismem.options import option


@dataclass(frozen=True)
class TrackerConfig:
    """Pyramidal KLT and entry refinement."""

    win_px: int = option(11, doc="KLT window side", unit="px", min=5, max=61)
    levels: int = option(2, doc="KLT pyramid levels above the full image", min=0, max=6)
    max_iters: int = option(20, doc="KLT iterations per level", min=1, max=200)
    eps: float = option(0.01, doc="KLT convergence threshold", unit="px", min=0.0)
    fb_threshold_px: float = option(
        0.5, doc="forward-backward check: max distance after tracking back", unit="px", min=0.0
    )
    predict_motion: bool = option(
        False,
        doc="start each point where its last displacement (constant image velocity) puts it, "
        "so the pyramid absorbs only the change of motion",
    )
    adaptive_levels: bool = option(
        False,
        doc="pyramid levels from the last frame's start errors (90th percentile of the motion "
        "KLT had to find), at most `levels`; points lost with fewer are tracked again with all",
    )
    capture_px: float = option(
        2.5,
        doc="adaptive levels: start error one pyramid level absorbs (level L: capture_px·2^L)",
        unit="px",
        min=0.1,
    )
    patch_px: int = option(13, doc="entry refinement: template side (odd)", unit="px", min=5)
    search_px: int = option(
        4, doc="entry refinement: search radius around the prediction", unit="px", min=1
    )
    min_correlation: float = option(
        0.8, doc="entry refinement: minimum normalised cross-correlation", min=-1.0, max=1.0
    )
    lk_iters: int = option(
        10, doc="entry refinement: Lucas-Kanade iterations after the correlation peak", min=0
    )
    lk_max_shift_px: float = option(
        2.0, doc="entry refinement: largest move of the alignment from its start", unit="px", min=0
    )
    min_texture: float = option(
        4.0, doc="entry refinement: minimum grey-level std of the template", unit="grey", min=0.0
    )
    photometric: bool = option(
        False,
        doc="entry refinement and re-anchoring: give each template the mean and contrast of the "
        "live image around it before aligning, so that a gain and offset between the path "
        "images and the camera do not bias the alignment",
    )


class KLTTracker:
    """Frame-to-frame pyramidal KLT; keeps the previous frame between calls.

    (OpenCV 5's Python binding no longer accepts prebuilt pyramids in
    ``calcOpticalFlowPyrLK``, so each call builds them; that is ~0.1 ms a frame.)
    """

    def __init__(self, cfg: TrackerConfig | None = None):
        self.cfg = cfg or TrackerConfig()
        self._prev = None
        #: the last frame's 90th percentile of |found − start| over the points (adaptive levels)
        self._start_error: float | None = None
        self._crit = (
            cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
            self.cfg.max_iters,
            self.cfg.eps,
        )

    def set_reference(self, image: np.ndarray) -> None:
        """Make ``image`` the previous frame (e.g. ψ0 at initialisation)."""
        self._prev = image
        self._start_error = None

    def track(
        self, image: np.ndarray, uv_prev: np.ndarray, uv_guess: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Track ``uv_prev`` (n, 2) from the previous frame into ``image``.

        ``uv_guess`` (n, 2): where each point is expected (e.g. its position plus its last
        displacement), the start of the search. Returns (uv (n, 2), ok (n,) bool): ok is the
        KLT status of both directions and the forward–backward distance ≤
        ``fb_threshold_px``. ``image`` becomes the previous frame.
        """
        n = len(uv_prev)
        if self._prev is None or n == 0:
            self._prev = image
            return np.asarray(uv_prev, float).reshape(-1, 2).copy(), np.ones(n, bool)
        p0 = np.ascontiguousarray(uv_prev, np.float32).reshape(-1, 1, 2)
        p_start = p0 if uv_guess is None else np.ascontiguousarray(uv_guess, np.float32)
        p_start = p_start.reshape(-1, 1, 2)
        levels = self.levels_needed()
        # only the adaptive pyramid reads the start errors (a quantile costs ~0.1 ms a frame)
        cfg_adaptive = self.cfg.adaptive_levels
        uv, ok = self._lk(image, p0, p_start, levels)
        if levels < self.cfg.levels and not ok.all():
            # the motion changed more than the last frame's did (a stop, a new law): the
            # points lost with the shallow pyramid get the full one, from no guess
            lost = np.flatnonzero(~ok)
            uv[lost], ok[lost] = self._lk(image, p0[lost], p0[lost], self.cfg.levels)
        if cfg_adaptive and ok.any():
            start = p_start.reshape(-1, 2)[ok]
            # a high quantile, not the maximum: the few points a shallow pyramid misses are
            # tracked again with every level, and one of them should not deepen every frame
            err = row_norms(uv[ok] - start)
            self._start_error = float(np.quantile(err, 0.9))
        self._prev = image
        return uv, ok

    def levels_needed(self) -> int:
        """Pyramid levels for the next frame: ``levels``, or with ``adaptive_levels`` the
        fewest whose capture (``capture_px``·2^L) covers the last frame's start errors (their
        90th percentile)."""
        cfg = self.cfg
        if not cfg.adaptive_levels or self._start_error is None:
            return cfg.levels
        need = int(np.ceil(np.log2(max(self._start_error / cfg.capture_px, 1.0))))
        return min(cfg.levels, need)

    def _lk(self, image, p0, p_start, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """Forward KLT from ``p_start`` over ``levels``, the forward–backward check; (uv, ok)."""
        win = (self.cfg.win_px, self.cfg.win_px)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(
            self._prev,
            image,
            p0,
            p_start.copy(),
            winSize=win,
            maxLevel=levels,
            criteria=self._crit,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(
            image,
            self._prev,
            p1,
            p0.copy(),
            winSize=win,
            maxLevel=0,  # started from the forward result: one level is enough
            criteria=self._crit,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        fb = row_norms((p0b - p0).reshape(-1, 2))
        ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb <= self.cfg.fb_threshold_px)
        h, w = image.shape[:2]
        uv = p1.reshape(-1, 2).astype(float)
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        return uv, ok


def homography_jacobians(
    G: np.ndarray, uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Transfer of ``uv`` (n, 2) by G, its 2×2 Jacobians (n, 2, 2) and the depth sign w (n,).

    w ≤ 0 means the point maps behind the camera (no valid transfer).
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    G = np.asarray(G, float)
    p = np.ones((len(uv), 3))  # (u, v, 1) rows, as np.column_stack makes them
    p[:, :2] = uv
    q = p @ G.T
    w = q[:, 2]
    ws = np.where(np.abs(w) < 1e-12, 1e-12, w)
    out = q[:, :2] / ws[:, None]
    # d(q_a / w)/dp_b = (G[a, b] - out_a G[2, b]) / w, for a, b ∈ {0, 1}
    J = (G[None, :2, :2] - out[:, :, None] * G[None, 2:3, :2]) / ws[:, None, None]
    return out, J, w


def local_scale(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-point (scale = sqrt|det J|, anisotropy = σ_min / σ_max) of the Jacobians (n, 2, 2)."""
    return scale_anisotropy(J[:, 0, 0], J[:, 0, 1], J[:, 1, 0], J[:, 1, 1])


def scale_anisotropy(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`local_scale` of the Jacobians [[a, b], [c, d]] given entry by entry (n,) each."""
    det = a * d - b * c
    fro2 = a * a + b * b + c * c + d * d
    disc = np.sqrt(np.maximum(fro2 * fro2 - 4 * det * det, 0.0))
    s_max = np.sqrt(np.maximum((fro2 + disc) / 2, 1e-300))
    s_min = np.sqrt(np.maximum((fro2 - disc) / 2, 0.0))
    return np.sqrt(np.abs(det)), np.where(det > 0, s_min / s_max, 0.0)


def _subpixel(r: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """Parabolic sub-pixel offset of the peak (i row, j column) of a correlation map."""

    def off(a, b, c):
        den = a - 2 * b + c
        return 0.0 if abs(den) < 1e-12 else max(-0.5, min(0.5, 0.5 * float(a - c) / float(den)))

    dx = off(r[i, j - 1], r[i, j], r[i, j + 1]) if 0 < j < r.shape[1] - 1 else 0.0
    dy = off(r[i - 1, j], r[i, j], r[i + 1, j]) if 0 < i < r.shape[0] - 1 else 0.0
    return dx, dy


@lru_cache(maxsize=16)
def _grid(P: int) -> np.ndarray:
    """Offsets (P*P, 2) of a P×P patch's pixels from its centre, row-major, as (du, dv)."""
    c = (P - 1) / 2.0
    v, u = np.mgrid[0:P, 0:P]
    g = np.column_stack([u.ravel() - c, v.ravel() - c])
    g.setflags(write=False)
    return g


@lru_cache(maxsize=16)
def _corners(e: float) -> np.ndarray:
    """The corners (4, 2) of the square ±``e`` around a point (read-only)."""
    out = np.array([[-e, -e], [e, -e], [e, e], [-e, e]])
    out.setflags(write=False)
    return out


@lru_cache(maxsize=16)
def _pixel_grid(S: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:S, 0:S].astype(np.float32)
    v.setflags(write=False)
    u.setflags(write=False)
    return v, u


def _sample(image: np.ndarray, x: np.ndarray, y: np.ndarray, P: int) -> np.ndarray:
    """Bilinear samples of ``image`` at (``x``, ``y``) (n, P*P) each: (n, P, P), one remap.

    The coordinates come as two arrays, each cast once to the contiguous float32 map remap
    takes (a stacked (…, 2) array would be split into strided views that the binding copies).
    """
    n = x.shape[0]
    mx = x.reshape(n * P, P).astype(np.float32)
    my = y.reshape(n * P, P).astype(np.float32)
    out = cv2.remap(
        image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )  # uint8 like the image: bilinear, rounded
    return out.reshape(n, P, P)


def warp_templates(
    path_image: np.ndarray,
    uv_in_path: np.ndarray,
    J: np.ndarray,
    P: int,
    Ji: np.ndarray | None = None,
) -> np.ndarray:
    """Patches (n, P, P) of the path image around ``uv_in_path``, as seen in the current view.

    ``J`` (n, 2, 2) is the Jacobian of the map path image → current image at
    each point (local affine approximation of the homography): template pixel
    q shows path pixel ``uv_i + J⁻¹ (q - centre)``. ``Ji``: ``J⁻¹`` if the caller has it.
    """
    Ji = np.linalg.inv(J) if Ji is None else Ji
    g = _grid(P)
    uv = np.asarray(uv_in_path, float)
    sx = uv[:, 0:1] + Ji[:, 0, 0:1] * g[None, :, 0] + Ji[:, 0, 1:2] * g[None, :, 1]
    sy = uv[:, 1:2] + Ji[:, 1, 0:1] * g[None, :, 0] + Ji[:, 1, 1:2] * g[None, :, 1]
    return _sample(path_image, sx, sy, P)


def _zncc(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Zero-mean normalised cross-correlation of stacks of patches (n, P, P)."""
    A, B = A.astype(np.float32), B.astype(np.float32)
    a = A - A.mean(axis=(1, 2), keepdims=True)
    b = B - B.mean(axis=(1, 2), keepdims=True)
    den = np.sqrt(np.sum(a * a, axis=(1, 2)) * np.sum(b * b, axis=(1, 2)))
    return np.sum(a * b, axis=(1, 2)) / np.maximum(den, 1e-12)


def lk_align(
    image: np.ndarray,
    tiles: np.ndarray,
    p0: np.ndarray,
    win_px: int,
    iters: int,
    max_shift_px: float,
    photometric: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Batched Lucas–Kanade alignment of templates on ``image``, in one OpenCV call.

    ``tiles`` (n, S, S) are templates whose centre pixel ((S-1)/2) is the
    point sought; ``p0`` (n, 2) its estimated positions in ``image``. The
    templates are laid out as one mosaic, the image around each ``p0`` as a
    second mosaic of the same layout, and ``cv2.calcOpticalFlowPyrLK`` (one
    level, ``win_px`` window) aligns every tile at once. Returns (p (n, 2),
    ok (n,)): ok when LK converged and moved less than ``max_shift_px``. ``photometric``:
    each template first takes the mean and standard deviation of the image tile it is
    aligned on (KLT minimises grey-level differences, so a gain or offset between them
    pulls the result towards the template's strongest gradients).
    """
    n, S = tiles.shape[0], tiles.shape[1]
    cs = (S - 1) // 2
    org, org_c, a, shape, at = _mosaic(n, S)
    # the image around each estimate, integer-aligned (remap at integer coordinates copies)
    r0 = np.rint(p0)
    base = r0 - cs
    v, u = _pixel_grid(S)
    mx = (base[:, 0, None, None] + u[None]).astype(np.float32)
    my = (base[:, 1, None, None] + v[None]).astype(np.float32)
    if photometric:
        live = cv2.remap(
            image, mx.reshape(-1, S), my.reshape(-1, S), cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_REPLICATE,
        ).reshape(n, S, S).astype(np.float32)  # fmt: skip
        t = tiles.astype(np.float32)
        mu_t, sd_t = t.mean(axis=(1, 2)), t.std(axis=(1, 2))
        mu_l, sd_l = live.mean(axis=(1, 2)), live.std(axis=(1, 2))
        gain = np.where(sd_t > 1e-3, sd_l / np.maximum(sd_t, 1e-3), 1.0)
        tiles = (t - mu_t[:, None, None]) * gain[:, None, None] + mu_l[:, None, None]
    t8 = tiles if tiles.dtype == np.uint8 else np.clip(np.rint(tiles), 0, 255).astype(np.uint8)
    # the templates and the maps laid out as mosaics (the cells past n stay 0)
    prev = np.zeros(shape, np.uint8)
    prev.reshape(-1)[at] = t8.reshape(-1)
    mapx = np.zeros(shape, np.float32)
    mapy = np.zeros(shape, np.float32)
    mapx.reshape(-1)[at] = mx.reshape(-1)
    mapy.reshape(-1)[at] = my.reshape(-1)
    nxt = cv2.remap(image, mapx, mapy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    guess = (org_c + (p0 - r0)).astype(np.float32).reshape(-1, 1, 2)
    b, st, _ = cv2.calcOpticalFlowPyrLK(
        prev,
        nxt,
        a,
        guess,
        winSize=(win_px, win_px),
        maxLevel=0,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iters, 0.001),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
    )
    p = base + (b.reshape(-1, 2) - org)
    ok = (st.reshape(-1) == 1) & (row_norms(p - p0) <= max_shift_px)
    return p, ok


@lru_cache(maxsize=64)
def _mosaic(n: int, S: int):
    """:func:`lk_align`'s layout of ``n`` tiles S×S, ``cols = ceil(sqrt(n))`` a row: each tile's
    origin (n, 2) (u, v) and its centre (float64, and float32 (n, 1, 2) for KLT), the mosaic's
    shape, and the flat index in the mosaic of each tile pixel (n·S·S,), row-major."""
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    k = np.arange(n)
    org = np.column_stack([(k % cols) * S, (k // cols) * S]).astype(float)
    org_c = org + (S - 1) // 2
    a = org_c.astype(np.float32).reshape(-1, 1, 2)
    d = np.arange(S)
    at = ((k // cols) * S)[:, None, None] + d[None, :, None]
    at = at * (cols * S) + ((k % cols) * S)[:, None, None] + d[None, None, :]
    for x in (org, org_c, a, at):
        x.setflags(write=False)
    return org, org_c, a, (rows * S, cols * S), at.reshape(-1)


def refine_entering_points(
    image_t: np.ndarray,
    uv_pred: np.ndarray,
    path_image: np.ndarray,
    uv_in_path: np.ndarray,
    t_G_i: np.ndarray,
    cfg: TrackerConfig | None = None,
    search: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine predicted positions ``uv_pred`` (n, 2) of path points ``uv_in_path`` in ψt.

    For each point, a ``patch_px`` template is cut from the path image around
    the point, warped by the local affine approximation of ``t_G_i`` (pixel
    homography path image → current image) so that it looks as in the
    current view. With ``search``, it is first located within ±``search_px``
    of the prediction by normalised cross-correlation (one
    ``cv2.matchTemplate`` per point); the position is then refined to
    sub-pixel accuracy by a batched Lucas–Kanade alignment
    of the same templates (:func:`lk_align`). Without ``search`` (re-anchoring a tracked point
    whose position is already close) only the alignment runs.

    Returns (uv (n, 2), ok (n,) bool, score (n,) correlation at the result):
    ok when the point maps in front of the camera, its template lies inside the path
    image, the template has texture,
    the peak is not on the search border, the alignment converged and the
    correlation is ≥ ``min_correlation``.
    """
    cfg = cfg or TrackerConfig()
    uv_pred = np.asarray(uv_pred, float).reshape(-1, 2)
    uv_in_path = np.asarray(uv_in_path, float).reshape(-1, 2)
    n = len(uv_pred)
    out = uv_pred.copy()
    ok = np.zeros(n, bool)
    score = np.full(n, -1.0)
    if n == 0:
        return out, ok, score
    P = cfg.patch_px | 1
    c = (P - 1) / 2.0
    r = cfg.search_px
    h, w = image_t.shape[:2]
    _, J, wsign = homography_jacobians(t_G_i, uv_in_path)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    valid = (wsign > 0) & (np.abs(det) > 1e-6)
    margin = c + r + 4
    valid &= (uv_pred[:, 0] >= margin) & (uv_pred[:, 0] <= w - 1 - margin)
    valid &= (uv_pred[:, 1] >= margin) & (uv_pred[:, 1] <= h - 1 - margin)
    idx = np.flatnonzero(valid)
    if len(idx) == 0:
        return out, ok, score
    q = (r if search else int(np.ceil(cfg.lk_max_shift_px))) + 3
    S = P + 2 * q
    # the template must lie inside the path image: a replicated border biases the alignment
    Ji = np.linalg.inv(J[idx])
    hp, wp = path_image.shape[:2]
    reach = uv_in_path[idx][:, None, :] + _corners(c + 1.0)[None] @ np.transpose(Ji, (0, 2, 1))
    inside = np.all(
        (reach[..., 0] >= 0) & (reach[..., 0] <= wp - 1) & (reach[..., 1] >= 0)
        & (reach[..., 1] <= hp - 1),
        axis=1,
    )  # fmt: skip
    idx = idx[inside]
    if len(idx) == 0:
        return out, ok, score
    # numpy inverts a stack matrix by matrix: Ji[inside] is inv(J[idx]) bit for bit
    tiles = warp_templates(path_image, uv_in_path[idx], J[idx], S, Ji[inside])
    tmpl = np.ascontiguousarray(tiles[:, q:-q, q:-q])
    textured = tmpl.astype(np.float32).std(axis=(1, 2)) >= cfg.min_texture
    p0 = uv_pred[idx].copy()
    if search:
        side = P + 2 * r
        for m, k in enumerate(idx):
            if not textured[m]:
                continue
            U0 = int(np.round(uv_pred[k, 0] - c)) - r
            V0 = int(np.round(uv_pred[k, 1] - c)) - r
            win = image_t[V0 : V0 + side, U0 : U0 + side]
            res = cv2.matchTemplate(win, tmpl[m], cv2.TM_CCOEFF_NORMED)
            _, best, _, (j, i) = cv2.minMaxLoc(res)
            if best < cfg.min_correlation or i in (0, 2 * r) or j in (0, 2 * r):
                textured[m] = False
                continue
            dx, dy = _subpixel(res, i, j)
            p0[m] = (U0 + j + dx + c, V0 + i + dy + c)
    p, aligned = lk_align(
        image_t, tiles, p0, P, cfg.lk_iters, cfg.lk_max_shift_px, photometric=cfg.photometric
    )
    g = _grid(P)
    s = _zncc(_sample(image_t, p[:, 0:1] + g[None, :, 0], p[:, 1:2] + g[None, :, 1], P), tmpl)
    good = textured & aligned & (s >= cfg.min_correlation)
    out[idx[good]] = p[good]
    ok[idx] = good
    score[idx] = s
    return out, ok, score
