"""The graph's checks against false edges (issue 14): conflicting observations on rendered
views of a photo laid twice, loop consistency on exact homographies, and plan-path's check
of its path."""

from __future__ import annotations

import numpy as np
import pytest

from vismem.geometry import apply_homography
from vismem.graph_checks import (
    REASON_CONFLICTING,
    REASON_LOOPS,
    GraphChecksConfig,
    check_edges,
    overlap_agreement,
)
from vismem.path import ImagePath, PathImage, PathPair
from vismem.path_checks import inconsistent_edge
from vismem.sim.camera import CameraConfig, look_down_pose, plane_homography
from vismem.sim.render import Renderer
from vismem.sim.scene import PhotoPlacement, Scene, SceneConfig

CAM = CameraConfig()
K = CAM.K
SIZE = CAM.size


def _grid_views(nx: int = 4, ny: int = 3, step: float = 0.08):
    return [
        look_down_pose((-0.12 + step * c, -0.08 + step * r, 0.3), yaw_deg=3.0 * (r - c))
        for r in range(ny)
        for c in range(nx)
    ]


def _points(rng, n=60):
    return np.column_stack([rng.uniform(40, 600, n), rng.uniform(40, 440, n)])


def _exact_pairs(views, rng, false: dict | None = None):
    """Every overlapping pair of views with its exact homography and exact inliers; pairs in
    ``false`` get a wrong homography (a shift of the plane) and inliers that follow it."""
    false = false or {}
    kps, pairs = [], []
    for _ in views:
        kps.append(np.zeros((0, 2)))
    rows = []
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            G = plane_homography(K, views[i], K, views[j])
            if (i, j) in false:
                G = np.array([[1, 0, false[(i, j)][0]], [0, 1, false[(i, j)][1]], [0, 0, 1.0]]) @ G
            uv_j = _points(rng)
            uv_i = apply_homography(G, uv_j)
            inside = (uv_i[:, 0] > 0) & (uv_i[:, 0] < 639) & (uv_i[:, 1] > 0) & (uv_i[:, 1] < 479)
            if inside.sum() < 20:
                continue
            rows.append((i, j, G, uv_i[inside], uv_j[inside]))
    # keypoints per image: the concatenation of every pair's points in that image
    kp = [[] for _ in views]
    for i, j, G, uv_i, uv_j in rows:
        ai = sum(len(x) for x in kp[i])
        aj = sum(len(x) for x in kp[j])
        kp[i].append(uv_i)
        kp[j].append(uv_j)
        idx = np.column_stack([np.arange(len(uv_i)) + ai, np.arange(len(uv_j)) + aj])
        pairs.append((i, j, G, idx, True, "accepted"))
    kps = [np.concatenate(x) if x else np.zeros((0, 2)) for x in kp]
    return pairs, kps


def _loops_only(**kw):
    return GraphChecksConfig(conflicting=False, **kw)


def test_consistent_cycles_keep_every_edge(rng):
    views = _grid_views()
    pairs, kps = _exact_pairs(views, rng)
    res = check_edges(pairs, None, lambda k: kps[k], [SIZE] * len(views), _loops_only())
    assert len(pairs) > 20 and res.accepted.all()
    assert (res.loops_tested > 0).all() and (res.loops_contradicting == 0).all()


def test_cycle_with_one_false_edge_rejects_it_alone(rng):
    views = _grid_views()
    true_pairs, _ = _exact_pairs(views, np.random.default_rng(1))
    # a pair that really overlaps, given a relation 150 px off (a repeated photo's)
    target = next((i, j) for i, j, *_ in true_pairs if j == i + 1)
    pairs, kps = _exact_pairs(views, rng, false={target: (150.0, -40.0)})
    res = check_edges(pairs, None, lambda k: kps[k], [SIZE] * len(views), _loops_only())
    rows = {(p[0], p[1]): r for r, p in enumerate(pairs)}
    r = rows[target]
    assert not res.accepted[r] and res.reason[r] == REASON_LOOPS
    assert res.loops_contradicting[r] >= 2
    # every true edge stays, although the false edge made some of their cycles inconsistent
    assert res.accepted.sum() == len(pairs) - 1


def test_loops_never_reject_on_suspect_edges_alone(rng):
    """Two false edges that only meet each other: no cycle of confirmed edges contradicts a
    true edge, so none is rejected; each false edge is contradicted by confirmed ones."""
    views = _grid_views()
    true_pairs, _ = _exact_pairs(views, np.random.default_rng(1))
    adj = [(i, j) for i, j, *_ in true_pairs if j == i + 1][:2]
    pairs, kps = _exact_pairs(views, rng, false={adj[0]: (120.0, 0.0), adj[1]: (0.0, 90.0)})
    res = check_edges(pairs, None, lambda k: kps[k], [SIZE] * len(views), _loops_only())
    rows = {(p[0], p[1]): r for r, p in enumerate(pairs)}
    assert {res.reason[rows[p]] for p in adj} == {REASON_LOOPS}
    assert res.accepted.sum() == len(pairs) - 2


# --- conflicting observations ---------------------------------------------------------------


@pytest.fixture(scope="module")
def twice_laid():
    """The coffee photo laid twice, 0.2 m apart, with different photos around each copy."""
    P = PhotoPlacement
    scene = Scene.from_config(
        SceneConfig(
            photos=(
                P("coffee", (-0.1, 0.0), 0.12),
                P("coffee", (0.1, 0.0), 0.12),
                P("camera", (-0.1, -0.12), 0.12),
                P("chelsea", (0.1, -0.12), 0.12),
                P("astronaut", (-0.1, 0.12), 0.12),
                P("rocket", (0.1, 0.12), 0.12),
            )
        )
    )
    return Renderer(scene, CAM)


def _view(x, y, yaw=0.0):
    return look_down_pose((x, y, 0.3), yaw_deg=yaw)


def _shift(dx_m: float, w_T_c):
    """The homography of a view of one copy carried onto the other (a false relation)."""
    w_T_moved = w_T_c.copy()
    w_T_moved[0, 3] += dx_m
    return w_T_moved


def test_conflicting_observations_reject_the_repeated_photos_relation(twice_laid):
    cfg = GraphChecksConfig()
    a, b = _view(-0.1, 0.0, 4.0), _view(0.13, 0.01, -6.0)
    ia = twice_laid.render(a, rng=np.random.default_rng(0))
    ib = twice_laid.render(b, rng=np.random.default_rng(1))
    # b sees the right copy as a would see the left one from 0.2 m further left: the relation
    # a pairwise matcher finds between the copies
    G_false = plane_homography(K, a, K, _shift(-0.2, b))
    uv_b = np.column_stack(np.meshgrid(np.linspace(150, 350, 8), np.linspace(160, 320, 8))).reshape(
        -1, 2
    )
    inl_a = apply_homography(G_false, uv_b)
    ag = overlap_agreement(ia, ib, G_false, inl_a, cfg)
    assert ag.inside > 0.8 and ag.n_outside >= cfg.conflict_min_windows
    assert ag.conflicting(cfg)
    # a true relation of two views of one place, with gain, offset and noise on one of them
    c = _view(-0.06, 0.02, -5.0)
    ic = twice_laid.render(c, rng=np.random.default_rng(2)).astype(float) * 0.8 + 25
    ic = np.clip(ic + np.random.default_rng(3).normal(0, 2, ic.shape), 0, 255).astype(np.uint8)
    G_true = plane_homography(K, a, K, c)
    inl_a = apply_homography(G_true, uv_b)
    ag = overlap_agreement(ia, ic, G_true, inl_a, cfg)
    assert ag.n_outside >= cfg.conflict_min_windows and not ag.conflicting(cfg)
    assert ag.outside > 0.9


def test_check_edges_refits_a_pair_whose_first_relation_conflicts(twice_laid):
    """Two views of the gap between the copies: the matcher's first relation joins the two
    copies (conflicting); the refit on the other matches is the true one and is kept."""
    cfg = GraphChecksConfig(loops=False)
    a, c = _view(-0.1, 0.0), _view(0.1, 0.0)
    imgs = [twice_laid.render(v, rng=np.random.default_rng(k)) for k, v in enumerate((a, c))]
    G_false = plane_homography(K, a, K, _shift(-0.2, c))
    G_true = plane_homography(K, a, K, c)
    uv1 = np.column_stack(np.meshgrid(np.linspace(220, 420, 6), np.linspace(180, 300, 6))).reshape(
        -1, 2
    )
    uv2 = np.column_stack(np.meshgrid(np.linspace(10, 110, 5), np.linspace(60, 420, 6))).reshape(
        -1, 2
    )
    kps = [np.r_[apply_homography(G_false, uv1), apply_homography(G_true, uv2)], np.r_[uv1, uv2]]
    n1 = len(uv1)
    idx1 = np.column_stack([np.arange(n1), np.arange(n1)])
    idx2 = idx1[: len(uv2)] + n1
    calls = []

    def rematch(r, rejected):
        calls.append(len(rejected))
        return G_true, idx2

    res = check_edges(
        [(0, 1, G_false, idx1, True, "accepted")], lambda k: imgs[k], lambda k: kps[k],
        [SIZE, SIZE], cfg, rematch,
    )  # fmt: skip
    assert calls == [1] and res.accepted[0] and res.refits[0] == 1
    assert np.allclose(res.G[0], G_true) and res.agree_outside[0] > 0.9
    res = check_edges(
        [(0, 1, G_false, idx1, True, "accepted")], lambda k: imgs[k], lambda k: kps[k],
        [SIZE, SIZE], cfg,
    )  # fmt: skip
    assert not res.accepted[0] and res.reason[0] == REASON_CONFLICTING


# --- plan-path's check of its path ---------------------------------------------------------------


def _exact_path(views, wrong: int | None = None):
    images, pairs = [], []
    for _ in views:
        images.append(
            PathImage(
                "v", np.zeros((480, 640), np.uint8), K.copy(), np.zeros((0, 2)), np.zeros(0, int)
            )
        )
    for k in range(len(views) - 1):
        G = plane_homography(K, views[k], K, views[k + 1])
        if k == wrong:
            G = np.array([[1, 0, 120.0], [0, 1, 30.0], [0, 0, 1]]) @ G
        H = np.linalg.inv(K) @ G @ K
        pairs.append(PathPair(np.arange(20), np.arange(20), G, H / H[2, 2]))
    return ImagePath(images, pairs)


def test_path_check_blames_the_false_edge_and_passes_a_consistent_path(rng):
    views = [look_down_pose((-0.1 + 0.04 * k, 0.01 * k, 0.3), yaw_deg=2.0 * k) for k in range(6)]

    def corr(a, b):
        uv_b = _points(rng, 40)
        return apply_homography(plane_homography(K, views[a], K, views[b]), uv_b), uv_b

    ok = inconsistent_edge(_exact_path(views), corr, error_px=8.0, min_overlap=0.1)
    assert ok.blamed is None and len(ok.spans) >= 6 and all(s.consistent for s in ok.spans)
    bad = inconsistent_edge(_exact_path(views, wrong=2), corr, error_px=8.0, min_overlap=0.1)
    assert bad.blamed == 2
    assert any(not s.consistent for s in bad.spans)


# --- relations the overlap check refuted, as loop evidence --------------------------------------


def _relation(i, j, G, rng, n=60):
    """i – j with relation ``G`` (points of j into i) on points of j that land in i's frame."""
    from vismem.graph_checks import _Edge

    uv_j = _points(rng, n)
    uv_i = apply_homography(G, uv_j)
    inside = (uv_i[:, 0] > 0) & (uv_i[:, 0] < 639) & (uv_i[:, 1] > 0) & (uv_i[:, 1] < 479)
    return _Edge(i, j, G, uv_i[inside], uv_j[inside], 1.0 / max(inside.sum(), 1))


def test_refuted_relations_break_a_consistent_cluster_of_false_edges(rng):
    """A photo laid twice far apart: view b, over the right copy, matches the three views
    over the left one as if it stood there (false edges, consistent with each other: every
    short cycle through them closes). No true chain joins the two sides, so no cycle can
    contradict them; but b's true neighbours c, composed with them, give the left views the
    relations their own direct matches had (and the overlap check refuted): those false
    edges, and only they, are rejected."""
    from vismem.graph_checks import loop_consistency

    left = [
        look_down_pose(p, yaw_deg=y)
        for p, y in [
            ((-0.32, 0.0, 0.3), 2.0),
            ((-0.26, 0.03, 0.3), -3.0),
            ((-0.29, -0.04, 0.3), 1.0),
        ]
    ]
    right = [look_down_pose(p, yaw_deg=y) for p, y in
             [((0.28, 0.0, 0.3), 0.0), ((0.33, 0.02, 0.3), 4.0), ((0.30, -0.05, 0.3), -2.0),
              ((0.25, 0.04, 0.3), 3.0)]]  # fmt: skip
    views = left + right
    L, b, C = [0, 1, 2], 3, [4, 5, 6]
    shift = np.eye(4)
    shift[0, 3] = -0.58  # where the left copy lies, seen from the right one

    def ghost(k):  # view k as the repeated photo makes it look: moved onto the other copy
        return shift @ views[k]

    edges, truth = [], []
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            if (i in L) == (j in L):  # each side's true edges
                e = _relation(i, j, plane_homography(K, views[i], K, views[j]), rng)
                ok = True
            elif i in L and j == b:  # the false edges: b as if over the left copy
                e = _relation(i, j, plane_homography(K, views[i], K, ghost(j)), rng)
                ok = False
            else:
                continue
            if len(e.uv_i) >= 20:
                edges.append(e)
                truth.append(ok)
    truth = np.array(truth)
    assert (~truth).sum() == 3 and truth.sum() >= 6
    # the left views and b's neighbours matched directly through the copies: refuted
    refuted = [
        r for r in (_relation(i, c, plane_homography(K, views[i], K, ghost(c)), rng)
                    for i in L for c in C)
        if len(r.uv_i) >= 20
    ]  # fmt: skip
    assert len(refuted) >= 3
    cfg = _loops_only()
    sizes = [SIZE] * len(views)
    alone = loop_consistency(edges, sizes, cfg)
    assert alone.rejected == [] and (alone.contradicting[~truth] == 0).all()
    ev = loop_consistency(edges, sizes, cfg, refuted)
    assert sorted(ev.rejected) == sorted(np.flatnonzero(~truth).tolist())


def test_few_windows_outside_conflict_only_when_significant():
    """Below conflict_min_windows outside, the counts decide (Fisher's exact test against
    the inside's own windows): 4 of 5 windows disagreeing beside 20 agreeing inside is a
    conflict; 2 of 8 beside a single window inside, or anything without windows inside, is
    not; with conflict_alpha 0 so few windows give no verdict."""
    from vismem.graph_checks import Agreement

    cfg = GraphChecksConfig()
    assert cfg.conflict_min_windows > 8
    assert Agreement(inside=1.0, outside=0.2, n_inside=20, n_outside=5).conflicting(cfg)
    assert not Agreement(inside=1.0, outside=0.75, n_inside=1, n_outside=8).conflicting(cfg)
    assert not Agreement(inside=float("nan"), outside=0.0, n_inside=0, n_outside=8).conflicting(cfg)
    # as much disagreement inside as outside: the repeated photo's own region is as bad
    assert not Agreement(inside=0.2, outside=0.2, n_inside=20, n_outside=5).conflicting(cfg)
    off = GraphChecksConfig(conflict_alpha=0.0)
    assert not Agreement(inside=1.0, outside=0.2, n_inside=20, n_outside=5).conflicting(off)


def test_loops_judge_an_edge_only_where_its_inliers_are(rng):
    """A true edge that matched on one small patch (a thin overlap): its homography is right
    there (≤ 3 px) but, extrapolated across the frame, 40 px off. Cycles tested on other
    edges' points that cross the frame away from the patch are inconsistent, and would
    reject it; they are not held against it (its support is the hull of its inliers), so
    it stays, and so does every other edge."""
    views = _grid_views()
    pairs, kps = _exact_pairs(views, rng)
    r = next(k for k, p in enumerate(pairs) if p[1] == p[0] + 1)
    i, j, G = pairs[r][:3]
    c = np.array([320.0, 240.0])
    patch = c + rng.uniform(-50, 50, (30, 2))
    T = np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, 1.0]])
    G_patch = G @ np.linalg.inv(T) @ np.array([[1, 0, 0], [0, 1, 0], [4e-4, 4e-4, 1]]) @ T
    near = np.linalg.norm(apply_homography(G_patch, patch) - apply_homography(G, patch), axis=1)
    far = np.array([[570.0, 390.0]])
    off = np.linalg.norm(apply_homography(G_patch, far) - apply_homography(G, far))
    assert near.max() <= 3.0 and off > 5 * GraphChecksConfig().loop_error_px
    n_i, n_j = len(kps[i]), len(kps[j])
    kps[i] = np.vstack([kps[i], apply_homography(G_patch, patch)])
    kps[j] = np.vstack([kps[j], patch])
    idx = np.column_stack([np.arange(30) + n_i, np.arange(30) + n_j])
    pairs[r] = (i, j, G_patch, idx, True, "accepted")
    res = check_edges(pairs, None, lambda k: kps[k], [SIZE] * len(views), _loops_only())
    assert res.accepted.all()
    assert res.loops_consistent[r] > 0 and res.loops_contradicting[r] == 0


def test_window_statistics_equal_their_definition_at_the_window_centres():
    """The overlap check reads its windows from tile means and an integral image of the
    invalid pixels; both must equal the definition: box-filtered statistics and the eroded
    validity mask, sampled at the window centres (image sizes on and off the window grid)."""
    import cv2

    from vismem.graph_checks import _tile_stats, _window_clear

    r = np.random.default_rng(3)
    for h, w, win, reach in ((97, 130, 16, 15), (64, 80, 16, 9), (50, 61, 7, 5)):
        a = cv2.GaussianBlur(r.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 2.0)
        b = 0.5 * a + cv2.GaussianBlur(r.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 2)
        cu, cv_ = np.arange(win // 2, w - win // 2, win), np.arange(win // 2, h - win // 2, win)
        V, U = (x.ravel() for x in np.meshgrid(cv_, cu, indexing="ij"))

        def box(x, win=win, V=V, U=U):
            return cv2.boxFilter(x, cv2.CV_64F, (win, win), borderType=cv2.BORDER_REFLECT)[V, U]

        a64, b64 = a.astype(np.float64), b.astype(np.float64)
        sa = np.sqrt(np.maximum(box(a64 * a64) - box(a64) ** 2, 0))
        sb = np.sqrt(np.maximum(box(b64 * b64) - box(b64) ** 2, 0))
        ncc = (box(a64 * b64) - box(a64) * box(b64)) / np.maximum(sa * sb, 1e-6)
        got = [x.ravel() for x in _tile_stats(a, b, win, len(cv_), len(cu))]
        np.testing.assert_allclose(got[0], sa, rtol=1e-3, atol=1e-3)
        np.testing.assert_allclose(got[1], sb, rtol=1e-3, atol=1e-3)
        np.testing.assert_allclose(got[2], ncc, atol=1e-3)

        valid = np.zeros((h, w), np.uint8)
        quad = np.array([[3, 2], [w - 10, 8], [w - 4, h - 3], [12, h - 20]])
        cv2.fillConvexPoly(valid, quad, 255)
        eroded = cv2.erode(valid, np.ones((2 * reach + 1,) * 2, np.uint8), borderValue=0)
        clear = _window_clear(valid, V, U, reach)
        assert np.array_equal(clear, eroded[V, U] > 0) and 0 < clear.sum() < len(V)
