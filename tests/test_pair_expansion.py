"""Candidate pairs through verified neighbours (vismem.pair_expansion): the predicted
overlap against known homographies, and the rounds on a strip of views whose true overlaps
are known."""

from __future__ import annotations

import numpy as np

from vismem.pair_expansion import Expansion, frame_overlap

W, H = 640, 480


def _shift(dx: float, dy: float = 0.0) -> np.ndarray:
    """Points of the source at (u, v) are at (u + dx, v + dy) in the destination."""
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def test_frame_overlap_of_known_homographies():
    sizes = np.array([[W, H]] * 5)
    behind = -np.eye(3)  # every point mapped with w < 0: not seen
    G = np.stack([np.eye(3), _shift(W / 2), _shift(W / 2, H / 2), _shift(2 * W), behind])
    ov = frame_overlap(G, sizes, sizes)
    assert np.allclose(ov, [1.0, 0.5, 0.25, 0.0, 0.0])
    # a smaller destination frame sees a smaller share of the source
    assert np.isclose(frame_overlap(np.eye(3)[None], sizes[:1], [[W / 2, H]])[0], 0.5)
    # a scale is seen through the lattice of the source: doubled, a quarter falls inside
    assert np.isclose(frame_overlap(np.diag([2.0, 2.0, 1.0])[None], sizes[:1], sizes[:1])[0], 0.25)


def _strip(n: int, step: float):
    """n views along a line, each ``step`` px from the last: the true i_G_j and overlaps."""

    def G(i, j):  # points of j into i
        return _shift((j - i) * step)

    true_overlap = {(i, j): max(0.0, 1.0 - (j - i) * step / W) for i in range(n)
                    for j in range(i + 1, n)}  # fmt: skip
    return G, true_overlap


def _verify(G, pairs, true_overlap, min_share=0.2):
    """A stand-in matcher: a pair is an edge with inliers in proportion to its overlap."""
    out = []
    for i, j in pairs:
        ov = true_overlap[(i, j)]
        ok = ov >= min_share
        out.append((i, j, G(i, j), np.zeros((int(400 * ov) if ok else 0, 2)), 0, ok, ""))
    return out


def _run(exp: Expansion, seeds, G, true_overlap, rounds=20):
    pairs, done = seeds, []
    for _ in range(rounds):
        exp.add(_verify(G, pairs, true_overlap))
        done.append(len(pairs))
        pairs = [tuple(p) for p in exp.next_pairs().tolist()]
        if not pairs:
            break
    return done


def test_expansion_from_neighbours_finds_every_overlapping_pair_and_only_them():
    n, step = 30, 80.0  # a view overlaps the 7 next ones
    G, truth = _strip(n, step)
    exp = Expansion(np.array([[W, H]] * n), min_inliers=15, min_overlap=0.05,
                    max_pairs_per_image=100, pairs_per_round=5)  # fmt: skip
    rounds = _run(exp, [(i, i + 1) for i in range(n - 1)], G, truth)
    overlapping = {p for p, ov in truth.items() if ov >= 0.05}
    assert overlapping <= exp.tested  # every pair overlapping by 5 % is matched ...
    assert exp.tested <= overlapping | {p for p, ov in truth.items() if ov > 0}  # ... no other
    assert len(rounds) >= 3  # reached through edges found by the expansion itself
    # the same pairs, whatever the order the results come back in
    again = Expansion(np.array([[W, H]] * n), min_inliers=15, min_overlap=0.05,
                      max_pairs_per_image=100, pairs_per_round=5)  # fmt: skip
    seeds = [(i, i + 1) for i in range(n - 1)][::-1]
    _run(again, seeds, G, truth)
    assert again.tested == exp.tested


def test_per_image_bound_keeps_the_largest_predicted_overlaps():
    n, step, cap = 30, 40.0, 8  # a view overlaps the 15 next ones, 30 in all
    G, truth = _strip(n, step)
    exp = Expansion(np.array([[W, H]] * n), min_inliers=15, min_overlap=0.05,
                    max_pairs_per_image=cap, pairs_per_round=5)  # fmt: skip
    _run(exp, [(i, i + 1) for i in range(n - 1)], G, truth)
    per_image = np.bincount(np.array(sorted(exp.tested)).ravel(), minlength=n)
    assert per_image.max() <= cap
    # the bound took the nearest views (largest overlaps): no pair beyond cap / 2 + 1 apart
    assert max(j - i for i, j in exp.tested) <= cap // 2 + 1
    # an edge below expand_min_inliers predicts nothing
    weak = Expansion(np.array([[W, H]] * n), min_inliers=10_000, min_overlap=0.05,
                     max_pairs_per_image=100, pairs_per_round=5)  # fmt: skip
    _run(weak, [(i, i + 1) for i in range(n - 1)], G, truth)
    assert len(weak.tested) == n - 1


def test_best_first_tests_true_neighbours_before_a_copys_neighbourhood():
    """Two 6 × 6 grids of views, B a copy of A's place elsewhere (repeated content), joined
    by four false edges between copies (a_t – b_t, matched on the repeated photo alone). The
    copies' other pairs are predicted as well as true ones, and tested, but rejected (they
    see different surroundings). Under a bound of three pairs more than a view's true
    neighbours, the best-first rounds, ranked by the verified common neighbours a pair has
    over all the rounds, test every true overlapping pair; taking every predicted pair at
    once (a per-round cap as large as the bound) spends the bound on copies."""
    side, step = 6, np.array([160.0, 120.0])  # a view overlaps 3 steps away each way
    n = side * side
    pos = np.array([(c, r) for r in range(side) for c in range(side)]) * step

    def overlap(a, b):
        d = np.abs(pos[b % n] - pos[a % n])
        return max(0.0, 1 - d[0] / W) * max(0.0, 1 - d[1] / H)

    false = {(t, n + t) for t in (7, 16, 22, 28)}

    def verify(pairs):
        out = []
        for x, y in pairs:
            if (x < n) == (y < n):  # same grid: the true geometry
                ov = overlap(x, y)
                ok = ov >= 0.2
            else:  # copies: an edge only where seeded
                ov, ok = 1.0, (x, y) in false
            G = _shift(*(pos[y % n] - pos[x % n]))
            out.append((x, y, G, np.zeros((int(400 * ov) if ok else 0, 2)), 0, ok, ""))
        return out

    grid = {(a, a + 1) for a in range(n) if a % side < side - 1} | {
        (a, a + side) for a in range(n - side)
    }
    seeds = sorted({(c * n + a, c * n + b) for c in (0, 1) for a, b in grid} | false)
    overlapping = {(c * n + a, c * n + b) for a in range(n) for b in range(a + 1, n)
                   if overlap(a, b) >= 0.05 for c in (0, 1)}  # fmt: skip
    bound = np.bincount(np.array(sorted(overlapping)).ravel()).max() + 3

    def run(per_round, reverse=False):
        exp = Expansion(np.array([[W, H]] * 2 * n), min_inliers=15, min_overlap=0.05,
                        max_pairs_per_image=bound, pairs_per_round=per_round)  # fmt: skip
        pairs = seeds
        for _ in range(100):
            found = verify(pairs)
            exp.add(found[::-1] if reverse else found)
            pairs = [tuple(p) for p in exp.next_pairs().tolist()]
            if not pairs:
                break
        assert np.bincount(np.array(sorted(exp.tested)).ravel()).max() <= bound
        return exp

    best_first = run(per_round=3)
    assert overlapping <= best_first.tested
    all_at_once = run(per_round=bound)
    assert len(overlapping - all_at_once.tested) >= 10
    # the support counts distinct images, whatever the order the results come back in
    assert run(per_round=3, reverse=True).tested == best_first.tested
