"""The loop check's array walk against its definition: one cycle at a time, as a list of
nodes, each step one homography and one hull test (the code it replaced). The evidence must
be the same, to the bit, on random graphs with false edges, ties of weight, points that
leave the frames and points sent to infinity."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

from vismem.geometry import apply_homography
from vismem.graph_checks import GraphChecksConfig
from vismem.graph_loops import _convex, _cycle_tests, _Edge, _median_rows, loop_consistency

SIZE = (640, 480)


def _in_convex(polygon, uv):
    if polygon is None:
        return np.zeros(len(uv), bool)
    hull, edge = polygon
    cross = edge[:, 0] * (uv[:, None, 1] - hull[:, 1]) - edge[:, 1] * (uv[:, None, 0] - hull[:, 0])
    return (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)


def _inside(uv, size):
    w, h = size
    return (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)


def _cycles(adj, i, j, max_len):
    out = [[i, k, j] for k in sorted(adj[i] & adj[j])]
    if max_len >= 4:
        for k in sorted(adj[i] - {j}):
            for l in sorted(adj[j] - {i, k}):
                if l in adj[k]:
                    out.append([i, k, l, j])
    return out


def _definition(edges, sizes, cfg):
    """The tests of every edge's lightest cycles, walked one cycle at a time."""
    where = {(min(e.i, e.j), max(e.i, e.j)): k for k, e in enumerate(edges)}
    adj: dict[int, set] = {}
    for e in edges:
        adj.setdefault(e.i, set()).add(e.j)
        adj.setdefault(e.j, set()).add(e.i)
    support = {}

    def supports(m, image, uv):
        if (m, image) not in support:
            e = edges[m]
            pts = e.uv_i if image == e.i else e.uv_j
            support[(m, image)] = _convex(cv2.convexHull(np.asarray(pts, np.float32)))
        return _in_convex(support[(m, image)], uv)

    @functools.cache
    def b_G_a(b, a):
        e = edges[where[(min(a, b), max(a, b))]]
        return e.G if (e.i, e.j) == (b, a) else np.linalg.inv(e.G)

    tests = {}
    for k, e in enumerate(edges):
        cycles = _cycles(adj, e.i, e.j, cfg.loop_max_length)
        weight = [
            sum(
                edges[where[(min(a, b), max(a, b))]].weight
                for a, b in zip(c[:-1], c[1:], strict=True)
            )
            for c in cycles
        ]
        walked = {(e.j,): (e.uv_j, np.ones(len(e.uv_j), bool), ())}
        for c in [cycles[t] for t in np.argsort(weight, kind="stable")[: cfg.loop_max_cycles]]:
            back = tuple(c[::-1])
            for t in range(1, len(back)):
                if back[: t + 1] in walked:
                    continue
                uv, seen, crossed = walked[back[:t]]
                a, b = back[t - 1], back[t]
                m = where[(min(a, b), max(a, b))]
                crossed = (*crossed, (m, supports(m, a, uv)))
                uv = apply_homography(b_G_a(b, a), uv)
                if b != e.i:
                    seen = seen & _inside(uv, sizes[b])
                walked[back[: t + 1]] = uv, seen, crossed
            uv, seen, crossed = walked[back]
            if seen.sum() < cfg.loop_min_points:
                continue
            err = np.linalg.norm(uv[seen] - e.uv_i[seen], axis=1)
            key = frozenset(m for m, _ in crossed) | {k}
            covered = frozenset(m for m, inside in crossed if inside[seen].mean() >= 0.5) | {k}
            tests.setdefault(key, []).append((covered, bool(np.median(err) <= cfg.loop_error_px)))
    return tests


def _random_graph(rng, n=40, radius=0.33, false_share=0.15):
    """Views of a plane at random places (plane → image similarities), edges between views
    closer than ``radius``: exact homographies with pixel noise on the inliers, a share of
    them false (shifted, some with a perspective term that sends points to infinity), and
    inlier counts from a short list (many equal weights)."""
    pos = rng.uniform(0, 1, (n, 2))
    ang = rng.uniform(-0.4, 0.4, n)
    scale = rng.uniform(0.9, 1.1, n)

    def w_T_c(a):  # image pixels → plane
        c, s = np.cos(ang[a]) / (800 * scale[a]), np.sin(ang[a]) / (800 * scale[a])
        return np.array([[c, -s, pos[a, 0] - 0.4], [s, c, pos[a, 1] - 0.3], [0, 0, 1]])

    edges, false = [], set()
    for i in range(n):
        for j in range(i + 1, n):
            if np.linalg.norm(pos[i] - pos[j]) > radius:
                continue
            G = np.linalg.inv(w_T_c(i)) @ w_T_c(j)
            if rng.random() < false_share:
                shift = np.eye(3)
                shift[:2, 2] = rng.uniform(-60, 60, 2)
                if rng.random() < 0.5:
                    shift[2, :2] = rng.uniform(-2e-3, 2e-3, 2)
                G = shift @ G
                false.add(len(edges))
            count = int(rng.choice([20, 30, 40]))
            uv_j = np.column_stack([rng.uniform(-50, 690, count), rng.uniform(-50, 530, count)])
            with np.errstate(divide="ignore", invalid="ignore"):
                uv_i = apply_homography(G, uv_j) + rng.normal(0, 1.5, (count, 2))
            ok = np.all(np.isfinite(uv_i), axis=1)
            edges.append(_Edge(i, j, G, uv_i[ok], uv_j[ok].astype(np.float32), 1.0 / count))
    return edges, [SIZE] * n, false


@pytest.mark.parametrize(
    "seed,max_len,max_cycles", [(0, 4, 6), (1, 4, 6), (2, 4, 64), (0, 3, 4), (1, 3, 64)]
)
def test_array_walk_gives_the_definitions_tests(seed, max_len, max_cycles):
    rng = np.random.default_rng(seed)
    edges, sizes, _ = _random_graph(rng)
    cfg = GraphChecksConfig(loop_max_length=max_len, loop_max_cycles=max_cycles)
    want = _definition(edges, sizes, cfg)
    got = _cycle_tests(edges, sizes, cfg)
    # the edges a consistent test covers are not computed (it counts for all its edges)
    want = {
        k: [(cov if not good else frozenset(), good) for cov, good in v] for k, v in want.items()
    }
    # the definition's ties were exercised: cycles cut at max_cycles among equal weights
    assert len(want) > 50
    assert {k: sorted(v, key=repr) for k, v in got.items()} == {
        k: sorted(v, key=repr) for k, v in want.items()
    }
    goods = [g for v in want.values() for _, g in v]
    assert any(goods) and not all(goods)  # false edges made some cycles inconsistent


def test_loop_check_rejects_the_false_edges_of_a_random_graph():
    """Beyond agreeing with its definition: most edges the check rejects are false ones."""
    rng = np.random.default_rng(5)
    edges, sizes, false = _random_graph(rng, n=60, radius=0.28, false_share=0.1)
    ev = loop_consistency(edges, sizes, GraphChecksConfig())
    assert false and ev.rejected
    assert len(set(ev.rejected) & false) >= 0.9 * len(ev.rejected)
    assert len(set(ev.rejected) & false) >= 0.5 * len(false)


def test_row_median_is_numpys_median_of_the_seen_values():
    rng = np.random.default_rng(3)
    err = rng.choice([0.5, 1.0, 2.0, 7.9, 8.0, 8.1, np.inf, np.nan], size=(200, 9))
    seen = rng.random((200, 9)) < 0.6
    seen[:, 0] = True
    want = [np.median(err[r][seen[r]]) for r in range(200)]
    np.testing.assert_array_equal(_median_rows(err, seen), want)
