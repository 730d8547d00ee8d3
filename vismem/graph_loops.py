"""Loop consistency of the image graph: the second of :mod:`vismem.graph_checks`' checks.

Cycles of three or four accepted edges are tested on each edge's own inliers: the points of
image j carried back along the cycle into image i, through the composed homography, must
land on their matches in i. A consistent test counts for each edge of the cycle, an
inconsistent one against each edge whose inlier hull the points crossed. See
:mod:`vismem.graph_checks` for the rule that rejects an edge on this evidence.

The cost is in the cycles: an image with d neighbours gives each of its edges up to d²
four-cycles, of which the ``loop_max_cycles`` lightest are walked. Both the choice and the
walk are array operations per edge (the walk a level of the cycles' prefix tree at a time),
with the same arithmetic, element by element, as a walk of one cycle at a time, so the
evidence is the same (``tests/test_graph_checks.py`` compares the two on random graphs).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vismem.geometry import apply_homography
from vismem.progress import progress


@dataclass
class _Edge:
    i: int
    j: int
    #: i_G_j: points of j into i
    G: np.ndarray
    uv_i: np.ndarray
    uv_j: np.ndarray
    weight: float


def _G(edges: list[_Edge], where: dict, a: int, b: int) -> np.ndarray:
    """a_G_b from the edge joining a and b, whichever way it is stored."""
    e = edges[where[(min(a, b), max(a, b))]]
    return e.G if (e.i, e.j) == (a, b) else np.linalg.inv(e.G)


def _convex(hull: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A convex polygon (vertices in order, either way) as :func:`_in_convex` reads it: its
    vertices and edge vectors, as float64 (None when it has no area)."""
    hull = np.asarray(hull, np.float64).reshape(-1, 2)
    if len(hull) < 3:
        return None
    return hull, np.roll(hull, -1, axis=0) - hull


def _in_convex_rows(polygons: list, uv: np.ndarray) -> np.ndarray:
    """(P, N) which points of each row of ``uv`` (P, N, 2) lie in its own convex polygon of
    :func:`_convex` (border included; none for a polygon that is None): on the same side of
    every edge, by the sign of the cross product. The
    polygons are padded to one vertex count with copies of their last vertex: a zero edge
    vector gives a zero cross product (NaN for a point at infinity, as a real edge gives it),
    which passes both sign tests, so a padded polygon holds the same points."""
    P = len(polygons)
    H = max((len(p[0]) for p in polygons if p is not None), default=3)
    hull = np.zeros((P, H, 2))
    edge = np.zeros((P, H, 2))
    valid = np.zeros(P, bool)
    for r, p in enumerate(polygons):
        if p is not None:
            n = len(p[0])
            hull[r, :n], hull[r, n:] = p[0], p[0][-1]
            edge[r, :n] = p[1]
            valid[r] = True
    with np.errstate(invalid="ignore"):
        cross = edge[:, None, :, 0] * (uv[:, :, None, 1] - hull[:, None, :, 1]) - edge[
            :, None, :, 1
        ] * (uv[:, :, None, 0] - hull[:, None, :, 0])
    inside = (cross >= 0).all(axis=2) | (cross <= 0).all(axis=2)
    return inside & valid[:, None]


def _apply_rows(G: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """:func:`vismem.geometry.apply_homography` of each row of ``uv`` (P, N, 2) through its own
    ``G`` (P, 3, 3), with the same operations."""
    p = np.matmul(uv, np.transpose(G[:, :, :2], (0, 2, 1))) + G[:, None, :, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[..., :2] / p[..., 2:3]


def _median_rows(err: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Per row, ``np.median(err[r][seen[r]])``: the middle value, or the mean of the two
    middle ones, and NaN when a NaN is among them (rows have at least one value seen)."""
    ns = seen.sum(axis=1)
    s = np.sort(np.where(seen, err, np.inf), axis=1)
    rows = np.arange(len(s))
    hi = s[rows, ns // 2]
    lo = s[rows, np.maximum(ns // 2 - 1, 0)]
    med = np.where(ns % 2 == 1, hi, (lo + hi) / 2)
    return np.where((np.isnan(err) & seen).any(axis=1), np.nan, med)


class _Arrays:
    """The accepted edges as arrays: each node's neighbours (sorted) with the edges to them,
    the edge of any ordered pair, and each edge's homography both ways."""

    def __init__(self, edges: list[_Edge]):
        E = len(edges)
        ei = np.array([e.i for e in edges], np.int64).reshape(E)
        ej = np.array([e.j for e in edges], np.int64).reshape(E)
        self.n = n = int(max(ei.max(initial=-1), ej.max(initial=-1))) + 1
        self.weight = np.array([e.weight for e in edges], np.float64).reshape(E)
        src, dst = np.concatenate([ei, ej]), np.concatenate([ej, ei])
        order = np.argsort(src * n + dst, kind="stable")
        self.key = (src * n + dst)[order]
        self.dst = dst[order]
        self.edge = np.concatenate([np.arange(E), np.arange(E)])[order]
        self.ptr = np.searchsorted(src[order], np.arange(n + 1))
        G = np.array([e.G for e in edges], np.float64).reshape(E, 3, 3)
        #: b_G_a by the direction: [m, 0] = i_G_j, [m, 1] = j_G_i
        self.G = np.stack([G, np.linalg.inv(G) if E else G], axis=1)
        self.ei = ei

    def neighbours(self, a: int) -> tuple[np.ndarray, np.ndarray]:
        s, t = self.ptr[a], self.ptr[a + 1]
        return self.dst[s:t], self.edge[s:t]

    def edges_of(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The edge joining each a, b (−1 where there is none)."""
        key = a * self.n + b
        pos = np.minimum(np.searchsorted(self.key, key), max(len(self.key) - 1, 0))
        if not len(self.key):
            return np.full(key.shape, -1)
        return np.where(self.key[pos] == key, self.edge[pos], -1)

    def b_G_a(self, m: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(P, 3, 3) b_G_a of edges ``m`` into their nodes ``b``."""
        return self.G[m, (self.ei[m] != b).astype(np.int64)]


def _lightest_cycles(A: _Arrays, i: int, j: int, max_len: int, max_cycles: int) -> list:
    """The ``max_cycles`` lightest paths i → … → j of 2 or 3 edges avoiding the direct edge
    (with it, the cycles) as node lists, lightest first. A cycle's weight is the sum of its
    other edges' weights; ties go to the triangles first, then by the nodes in order."""
    Ni, Ei = A.neighbours(i)
    Nj, Ej = A.neighbours(j)
    common, ti, tj = np.intersect1d(Ni, Nj, assume_unique=True, return_indices=True)
    w = [A.weight[Ei[ti]] + A.weight[Ej[tj]]]
    # the cycle i – k (– l) – j as (k, l), l = -1 for a triangle
    mids = [np.column_stack([common, np.full(len(common), -1)])]
    if max_len >= 4:
        ki, li = Ni != j, Nj != i
        K, EK, L, EL = Ni[ki], Ei[ki], Nj[li], Ej[li]
        k, l_ = np.repeat(K, len(L)), np.tile(L, len(K))
        m = A.edges_of(k, l_)
        ok = (m >= 0) & (k != l_)
        wk, wl = np.repeat(A.weight[EK], len(L)), np.tile(A.weight[EL], len(K))
        w.append(wk[ok] + A.weight[m[ok]] + wl[ok])
        mids.append(np.column_stack([k[ok], l_[ok]]))
    order = np.argsort(np.concatenate(w), kind="stable")[:max_cycles]
    chosen = np.concatenate(mids)[order].tolist()
    return [[i, k, j] if l_ < 0 else [i, k, l_, j] for k, l_ in chosen]


def _walk(A: _Arrays, hull, sizes: np.ndarray, e: _Edge, cycles: list, min_points: int,
          error_px: float) -> list[tuple[list[int], list[int], bool]]:  # fmt: skip
    """Edge e's points of j carried back along each cycle (j → … → i), a level of the
    cycles' prefix tree at a time (cycles that start along the same nodes share those
    steps). Per cycle tested (one whose images all see at least ``min_points`` of them):
    the edges crossed; for an inconsistent one, those whose support (inlier hull, in the
    image the points were in when they crossed it) holds at least half of the points seen
    (empty for a consistent one: it counts for every edge of its cycle, so the hulls are not
    needed); and whether the median error in image i is within ``error_px``."""
    backs = [tuple(c[::-1]) for c in cycles]
    uv_j = np.asarray(e.uv_j, np.float64).reshape(-1, 2)
    # per level: {prefix: row}, the points, seen by every image so far, the edges crossed,
    # each row's parent in the level before, and the image its points came from
    root = np.zeros(1, np.int64)
    levels = [({(e.j,): 0}, uv_j[None], np.ones((1, len(uv_j)), bool),
               np.zeros((1, 0), np.int64), root, root)]  # fmt: skip
    for t in range(1, max((len(b) for b in backs), default=1)):
        rows, uv, seen, cm, *_ = levels[-1]
        pre = list(dict.fromkeys(b[: t + 1] for b in backs if len(b) > t))
        parent = np.array([rows[p[:-1]] for p in pre], np.int64)
        a = np.array([p[-2] for p in pre], np.int64)
        b = np.array([p[-1] for p in pre], np.int64)
        m = A.edges_of(a, b)
        after = _apply_rows(A.b_G_a(m, b), uv[parent])
        w, h = sizes[b, 0][:, None], sizes[b, 1][:, None]
        inside = (
            (after[..., 0] >= 0)
            & (after[..., 0] <= w - 1)
            & (after[..., 1] >= 0)
            & (after[..., 1] <= h - 1)
        )
        keep = seen[parent] & np.where((b != e.i)[:, None], inside, True)
        levels.append(({p: r for r, p in enumerate(pre)}, after, keep,
                       np.column_stack([cm[parent], m]), parent, a))  # fmt: skip
    uv_i = np.asarray(e.uv_i, np.float64).reshape(-1, 2)
    verdicts = {}
    for t in range(2, len(levels)):
        rows, uv, seen, cm, *_ = levels[t]
        ends = [(p, r) for p, r in rows.items() if p[-1] == e.i]
        if not ends:
            continue
        sel = np.array([r for _, r in ends], np.int64)
        ns = seen[sel].sum(axis=1)
        dx, dy = uv[sel, :, 0] - uv_i[:, 0], uv[sel, :, 1] - uv_i[:, 1]
        with np.errstate(invalid="ignore"):
            good = _median_rows(np.sqrt(dx * dx + dy * dy), seen[sel]) <= error_px
        bad = np.flatnonzero((ns >= min_points) & ~good)
        held = _held(levels, t, sel[bad], hull) if len(bad) else None
        for r, (p, _) in enumerate(ends):
            if ns[r] >= min_points:
                covered = [] if good[r] else cm[sel[r]][held[np.searchsorted(bad, r)]].tolist()
                verdicts[p] = (cm[sel[r]].tolist(), covered, bool(good[r]))
    return [verdicts[b] for b in backs if b in verdicts]


def _held(levels: list, t: int, rows: np.ndarray, hull) -> np.ndarray:
    """(R, t) for rows of level t: whether the support of the edge crossed at each step holds
    at least half of the points the whole cycle sees, taken where they were before it."""
    _, _, seen, cm, *_ = levels[t]
    seen = seen[rows]
    ns = seen.sum(axis=1)
    out = np.zeros((len(rows), t), bool)
    chain = rows
    for s in range(t, 0, -1):  # step s: from level s - 1 to level s
        parent = levels[s][4][chain]
        before = levels[s - 1][1][parent]
        a = levels[s][5][chain]
        polygons = [hull(int(cm[r, s - 1]), int(a[c])) for c, r in enumerate(rows)]
        inside = _in_convex_rows(polygons, before) & seen
        out[:, s - 1] = inside.sum(axis=1) / ns >= 0.5
        chain = parent
    return out


def _cycle_tests(edges: list[_Edge], sizes, cfg) -> dict[frozenset, list[tuple[frozenset, bool]]]:
    """tests[a cycle's edges] = [(the edges whose support the tested points crossed,
    consistent)]: each of an edge's ``loop_max_cycles`` lightest cycles, tested on that
    edge's points that every image of the cycle sees."""
    # each edge's support in each of its images: the convex hull of its inliers there
    support: dict[tuple[int, int], tuple | None] = {}

    def hull(m: int, image: int):
        if (m, image) not in support:
            e = edges[m]
            pts = e.uv_i if image == e.i else e.uv_j
            support[(m, image)] = _convex(cv2.convexHull(np.asarray(pts, np.float32)))
        return support[(m, image)]

    A = _Arrays(edges)
    S = np.array(sizes, np.int64).reshape(-1, 2)
    tests: dict[frozenset, list[tuple[frozenset, bool]]] = {}
    for k, e in enumerate(progress(edges, "check loops")):
        cycles = _lightest_cycles(A, e.i, e.j, cfg.loop_max_length, cfg.loop_max_cycles)
        for crossed, covered, good in _walk(
            A, hull, S, e, cycles, cfg.loop_min_points, cfg.loop_error_px
        ):
            covers = frozenset() if good else frozenset(covered) | {k}
            tests.setdefault(frozenset(crossed) | {k}, []).append((covers, good))
    return tests


@dataclass
class LoopEvidence:
    """Per edge: cycles tested, consistent, inconsistent with confirmed other edges; and the
    edges rejected, in the order they were."""

    tested: np.ndarray
    consistent: np.ndarray
    contradicting: np.ndarray
    rejected: list[int]


def loop_consistency(
    edges: list[_Edge],
    sizes: list[tuple[int, int]],
    cfg,
    refuted: list[_Edge] = (),
) -> LoopEvidence:
    """Test every edge's cycles and reject, one at a time, the edges strongly contradicted.

    ``refuted``: relations of pairs that the conflicting-observation check rejected (i_G_j
    on their own inliers): two accepted edges i – k – j whose composition reproduces one
    carry a relation the images showed false, as an inconsistent cycle would."""
    E = len(edges)
    where = {(min(e.i, e.j), max(e.i, e.j)): k for k, e in enumerate(edges)}
    adj: dict[int, set] = {}
    for e in edges:
        adj.setdefault(e.i, set()).add(e.j)
        adj.setdefault(e.j, set()).add(e.i)
    tests = _cycle_tests(edges, sizes, cfg)
    # a pair the conflicting-observation check refuted is evidence against the paths of two
    # accepted edges whose composition reproduces its relation (on its own inliers, which
    # both of its images see): such a path says what the images showed false
    for r in refuted:
        for k in sorted(adj.get(r.i, set()) & adj.get(r.j, set())):
            uv = apply_homography(_G(edges, where, r.i, k) @ _G(edges, where, k, r.j), r.uv_j)
            if np.median(np.linalg.norm(uv - r.uv_i, axis=1)) <= cfg.loop_error_px:
                pair = frozenset(
                    {where[(min(r.i, k), max(r.i, k))], where[(min(k, r.j), max(k, r.j))]}
                )
                tests.setdefault(pair, []).append((pair, False))
    # a cycle's composition is the identity or it is not, whichever edge's points show it (an
    # edge's points often leave the frames of a cycle that another edge's stay in): a
    # consistent test counts for each of its edges, an inconsistent one against each edge
    # whose support (inlier hull) its points crossed; elsewhere a true homography is only
    # extrapolated, and a thin overlap's may be off by more than loop_error_px there.
    # records[e] = [(the cycle's other edges, consistent)]
    records: list[list[tuple[frozenset, bool]]] = [[] for _ in range(E)]
    for key, results in tests.items():
        for m in sorted(key):
            if any(not good and m in cov for cov, good in results):
                records[m].append((key - {m}, False))
            elif any(good for _, good in results):
                records[m].append((key - {m}, True))
    tested = np.array([len(r) for r in records], np.int64)
    active = np.ones(E, bool)
    rejected: list[int] = []
    # the records as flat arrays: owner edge, the cycle's other edges (-1 padded), verdict
    owner = np.array([k for k in range(E) for _ in records[k]], np.int64)
    others = np.full((len(owner), 3), -1, np.int64)
    ok = np.zeros(len(owner), bool)
    r = 0
    for k in range(E):
        for o, good in records[k]:
            others[r, : len(o)] = sorted(o)
            ok[r] = good
            r += 1
    pad = others < 0
    safe = np.where(pad, 0, others)

    def counts() -> tuple[np.ndarray, np.ndarray]:
        """Per edge: its live consistent cycles, and its live inconsistent cycles whose other
        edges are each confirmed by a live consistent cycle that avoids it."""
        live = active[owner] & (active[safe] | pad).all(axis=1)
        n_cons = np.bincount(owner[live & ok], minlength=E)
        # through(f, k): live consistent cycles of f that pass through k
        cons = live & ok
        keys = (owner[cons, None] * E + safe[cons])[~pad[cons]]
        uniq, cnt = np.unique(keys, return_counts=True)
        bad = np.flatnonzero(live & ~ok)
        f = safe[bad]
        look = f * E + owner[bad, None]
        through = np.zeros(look.shape, np.int64)
        if len(uniq):
            pos = np.minimum(np.searchsorted(uniq, look), len(uniq) - 1)
            through = np.where(uniq[pos] == look, cnt[pos], 0)
        confirmed = (n_cons[f] - through > 0) | pad[bad]
        contra = np.bincount(owner[bad[confirmed.all(axis=1)]], minlength=E)
        return n_cons, contra

    at_rejection: dict[int, tuple[int, int]] = {}
    while True:
        n_cons, contra = counts()
        margin = contra - cfg.loop_ratio * n_cons
        bad = active & (contra >= cfg.loop_min_cycles) & (margin >= 0)
        if not bad.any():
            break
        worst = int(np.flatnonzero(bad)[np.argmax(margin[bad])])
        active[worst] = False
        rejected.append(worst)
        at_rejection[worst] = int(n_cons[worst]), int(contra[worst])
    for k, (c, x) in at_rejection.items():  # a rejected edge keeps the evidence that did it
        n_cons[k], contra[k] = c, x
    return LoopEvidence(
        tested=tested,
        consistent=n_cons,
        contradicting=contra,
        rejected=rejected,
    )
