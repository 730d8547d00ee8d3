"""Candidate pairs found through verified neighbours (build-graph ``--pairs retrieval``).

Retrieval votes give each image a handful of candidates, a fixed number whatever the
density of the views; on a dense base most of an image's true neighbours are left out.
Verified edges say where the others are: if i – j and j – k are edges, the pixel
homographies compose, ``i_G_k = i_G_j · j_G_k`` (points of k into i, through j's view of
the plane), and carrying a grid over k's frame through it predicts how much of k the
image i sees before the two are ever matched. Pairs predicted to overlap are matched,
those predicted through the most images first, then the largest predicted overlaps; their
edges predict further pairs, round after round, until no new pair is predicted. This is
COLMAP's transitive matching (match i – k for verified i – j, j – k) with a geometric
prediction in front, and with a bound on the pairs any one image takes part in, so that
the pairs tested grow as the number of images for a bounded density of views, whatever
the base.

The result depends only on the verified pairs and the config (never on the order of
work): each round's candidates are ranked as said, ties by the pair.
"""

from __future__ import annotations

import numpy as np


def frame_overlap(
    G: np.ndarray, size_src: np.ndarray, size_dst: np.ndarray, grid: int = 8
) -> np.ndarray:
    """(P,) fraction of a ``grid`` × ``grid`` lattice over each source frame that ``G``
    (P, 3, 3), points of the source image into the destination image, carries inside the
    destination frame (and in front of it: a point mapped with w ≤ 0 counts as outside).
    ``size_src``, ``size_dst``: (P, 2) (width, height)."""
    G = np.asarray(G, np.float64).reshape(-1, 3, 3)
    if G.shape[0] == 0:
        return np.zeros(0)
    t = (np.arange(grid) + 0.5) / grid
    gu, gv = np.meshgrid(t, t)
    uv = np.stack([gu.ravel(), gv.ravel(), np.ones(grid * grid)])  # (3, g²) unit frame
    src = np.asarray(size_src, np.float64).reshape(-1, 2)
    dst = np.asarray(size_dst, np.float64).reshape(-1, 2)
    # the unit lattice scaled to each source frame: fold the scale into G
    S = np.zeros((len(G), 3, 3))
    S[:, 0, 0], S[:, 1, 1], S[:, 2, 2] = src[:, 0], src[:, 1], 1.0
    p = (G @ S) @ uv  # (P, 3, g²)
    w = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = p[:, 0] / w, p[:, 1] / w
    inside = (w > 0) & (x >= 0) & (y >= 0) & (x < dst[:, :1]) & (y < dst[:, 1:2])
    return inside.mean(axis=1)


def _normalised(G: np.ndarray) -> np.ndarray:
    """G scaled so that G[2, 2] = 1 (sign included): homographies from views of a plane
    that look at it from the same side, as a base's do, then give w > 0 to the points both
    images see, and products of them do too."""
    s = G[2, 2]
    return G / s if abs(s) > 1e-12 else G


class Expansion:
    """The state of the expansion over rounds: the verified edges usable for prediction,
    the pairs already tested, how many each image takes part in, and the support of the
    pairs predicted but not yet tested."""

    def __init__(
        self,
        sizes: np.ndarray,
        *,
        min_inliers: int,
        min_overlap: float,
        max_pairs_per_image: int,
        pairs_per_round: int,
        grid: int = 8,
    ):
        self.sizes = np.asarray(sizes, np.float64).reshape(-1, 2)
        n = len(self.sizes)
        self.min_inliers = min_inliers
        self.min_overlap = min_overlap
        self.max_pairs = max_pairs_per_image
        self.per_round = pairs_per_round
        self.grid = grid
        #: adj[a][b] = a_G_b, points of b into a, for every usable edge (both directions)
        self.adj: list[dict[int, np.ndarray]] = [{} for _ in range(n)]
        self.tested: set[tuple[int, int]] = set()
        #: pairs dropped because one of their images reached the per-image bound
        self.closed: set[tuple[int, int]] = set()
        self.count = np.zeros(n, np.int64)
        #: untested predicted pairs (i < k): [images j predicting them, largest overlap]
        self.support: dict[tuple[int, int], list] = {}
        #: the usable edges of each image verified since the last prediction
        self._new: dict[int, list[int]] = {}

    def add(self, results) -> None:
        """Record verified pairs: build-graph's records (i, j, i_G_j, inliers, tentative,
        accepted, ...)."""
        for r in results:
            i, j = int(r[0]), int(r[1])
            if (i, j) in self.tested:
                continue
            self.tested.add((i, j))
            self.support.pop((i, j), None)
            self.count[[i, j]] += 1
            if not r[5] or len(r[3]) < self.min_inliers:
                continue
            G = np.asarray(r[2], np.float64)
            if not np.all(np.isfinite(G)) or abs(np.linalg.det(G)) < 1e-12:
                continue
            self.adj[i][j] = _normalised(G)
            self.adj[j][i] = _normalised(np.linalg.inv(G))
            self._new.setdefault(i, []).append(j)
            self._new.setdefault(j, []).append(i)

    def _predict(self) -> None:
        """Add to the support of the untested pairs (i < k) the images j through which
        they became two usable edges away since the last call. A path i – j – k is new
        when one of its two edges is: the new edges of j with each other and with j's
        older ones, each path once, so the support counts distinct images j."""
        for j in sorted(self._new):
            new = set(self._new[j])
            N = sorted(new)
            O = sorted(k for k in self.adj[j] if k not in new)
            a, b = np.triu_indices(len(N), 1)
            pa, pb = np.meshgrid(np.arange(len(N)), np.arange(len(O)), indexing="ij")
            x = np.concatenate([np.array(N, np.int64)[a], np.array(N, np.int64)[pa.ravel()]])
            y = np.concatenate([np.array(N, np.int64)[b], np.array(O, np.int64)[pb.ravel()]])
            Li, Lk = np.minimum(x, y), np.maximum(x, y)
            keep = np.array(
                [(i, k) not in self.tested and (i, k) not in self.closed
                 for i, k in zip(Li.tolist(), Lk.tolist(), strict=True)],
                bool,
            ).reshape(-1)  # fmt: skip
            if not keep.any():
                continue
            Li, Lk = Li[keep], Lk[keep]
            i_G_j = np.stack([self.adj[i][j] for i in Li.tolist()])
            j_G_k = np.stack([self.adj[j][k] for k in Lk.tolist()])
            ov = frame_overlap(i_G_j @ j_G_k, self.sizes[Lk], self.sizes[Li], self.grid)
            for i, k, o in zip(Li.tolist(), Lk.tolist(), ov.tolist(), strict=True):
                if o >= self.min_overlap:
                    s = self.support.setdefault((i, k), [0, 0.0])
                    s[0] += 1
                    s[1] = max(s[1], o)
        self._new = {}

    def next_pairs(self) -> np.ndarray:
        """(P, 2) the next round's pairs, sorted: the predicted pairs by support (then
        predicted overlap, then the pair), each taken while both its images have taken
        fewer than ``pairs_per_round`` pairs this round; the others wait, except those
        whose image reached ``max_pairs_per_image``, which are closed (a true neighbour
        shares many neighbours with the image and rises to the top; a copy of its place
        elsewhere, seen through a false edge from repeated content, has few of them until
        its own neighbourhood is matched)."""
        self._predict()
        ranked = sorted(self.support.items(), key=lambda kv: (-kv[1][0], -kv[1][1], kv[0]))
        count = self.count.copy()
        taken = np.zeros_like(count)
        out = []
        for (i, k), _ in ranked:
            if count[i] >= self.max_pairs or count[k] >= self.max_pairs:
                self.closed.add((i, k))
                del self.support[(i, k)]
            elif taken[i] < self.per_round and taken[k] < self.per_round:
                out.append((i, k))
                count[[i, k]] += 1
                taken[[i, k]] += 1
        return np.array(sorted(out), np.int64).reshape(-1, 2)
