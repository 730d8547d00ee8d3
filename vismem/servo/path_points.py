"""The image path's points as the servo sees them (:class:`PathPoints`).

Built once from the :class:`~vismem.path.ImagePath`: every point gets a global index
(its identity across path images), the matching sets M_i become a membership table,
each set is subsampled to at most ``max_points_per_set`` points spread over its image,
the path's pixel homographies ``l_G_k`` are composed for every pair of images, and the
plane normal in each path image's frame is decomposed from the path's own homographies.
Nothing here changes while the camera moves.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from vismem.errors import BadInput
from vismem.geometry import decompose_homography, pixel_to_normalised
from vismem.path import ImagePath


@lru_cache(maxsize=512)
def spread(n: int, k: int) -> np.ndarray:
    """k indices spread evenly over range(n), first and last included (read-only, cached)."""
    idx = np.linspace(0, n - 1, k).round().astype(np.int64)
    idx.setflags(write=False)
    return idx


class PathPoints:
    """ψ0 … ψN's points with identities, the sets M_i, composed homographies, plane normals.

    Parameters
    ----------
    path
        The image path.
    max_points_per_set
        Points of each M_i kept at most (spread over ψ_i).
    normal_hint
        First guess of the plane normal in a path image's frame.
    n_m, small_set_fraction
        N_M, and the fraction of a smaller set that is enough (see :attr:`n_m_eff`).
    final_min_points
        Visible points of ψN the final law needs (see :attr:`n_final_eff`).
    """

    def __init__(
        self,
        path: ImagePath,
        max_points_per_set: int,
        normal_hint,
        n_m: int,
        small_set_fraction: float,
        final_min_points: int,
    ):
        self.path = path
        self.N = N = path.N
        if N < 1:
            raise BadInput("image path: at least two images (ψ0 and ψN) are needed.")
        if len(path.pairs) != N:
            raise BadInput(f"image path: {N + 1} images need {N} pairs, got {len(path.pairs)}.")
        ids = np.concatenate([np.asarray(im.point_ids, np.int64) for im in path.images])
        uniq, inv = np.unique(ids, return_inverse=True)
        self.U = U = len(uniq)
        offs = np.cumsum([0] + [len(im.point_ids) for im in path.images])
        #: global point index of each point of each path image
        self.img_g = [inv[offs[i] : offs[i + 1]] for i in range(N + 1)]
        #: row of global point g in image i, or -1
        self.pos = np.full((N + 1, U), -1, np.int64)
        for i, g in enumerate(self.img_g):
            self.pos[i, g] = np.arange(len(g))
        #: membership of global point g in M_i
        self.in_M = np.zeros((N, U), bool)
        for i, pr in enumerate(path.pairs):
            gi = self.img_g[i][np.asarray(pr.idx_i, np.int64)]
            gj = self.img_g[i + 1][np.asarray(pr.idx_ip1, np.int64)]
            if not np.array_equal(gi, gj):
                raise BadInput(
                    f"image path: pair {i}: idx_i and idx_ip1 do not name the same point ids."
                )
            self.in_M[i, gi] = True
        self._subsample_sets(max_points_per_set)
        # a set smaller than N_M (a weak last pair, say) must still be selectable: then a
        # fraction of it is enough
        sizes = self.in_M.sum(axis=1)
        frac = small_set_fraction
        #: visible points of M_i for it to count as seen (N_M, or a fraction of a small set)
        self.n_m_eff = np.minimum(n_m, np.maximum(4, np.floor(frac * sizes))).astype(int)
        n_N = int(np.sum(self.pos[N] >= 0))
        #: visible points of ψN for the final law (its minimum, or a fraction of a small ψN)
        self.n_final_eff = int(min(final_min_points, max(4, np.floor(frac * n_N))))
        #: last path image holding each point (for the order of entries)
        self.latest = np.max(np.where(self.pos >= 0, np.arange(N + 1)[:, None], -1), axis=0)
        # pixel homographies between path images, l_G_k for all l, k
        Hs = [np.eye(3)] + [pr.i_H_ip1 / pr.i_H_ip1[2, 2] for pr in path.pairs]
        zero_H = [np.eye(3)]
        for i in range(1, N + 1):
            zero_H.append(zero_H[-1] @ Hs[i])
        self.G_path = np.empty((N + 1, N + 1, 3, 3))
        Ks = [np.asarray(im.K, float) for im in path.images]
        for a in range(N + 1):
            for b in range(N + 1):
                H = np.linalg.solve(zero_H[a], zero_H[b])
                G = Ks[a] @ H @ np.linalg.inv(Ks[b])
                self.G_path[a, b] = G / G[2, 2]
        self.K_path = Ks
        self.K_path_inv = [np.linalg.inv(K) for K in Ks]
        hint = np.asarray(normal_hint, float)
        #: the normal hint, unit length
        self.normal_hint = hint / np.linalg.norm(hint)
        #: the plane normal in each path image's frame, from the path's homographies
        self.normal_ref = self._path_normals()

    def _subsample_sets(self, cap: int) -> None:
        """Keep at most ``cap`` points of each M_i, spread over ψ_i.

        A base image can hold a thousand matched points; a few dozen well spread per set
        are what the potential and the homographies need, and every tracked point costs
        KLT time. Points are taken round-robin from the cells of a grid over ψ_i, in the
        path's order within a cell (deterministic).
        """
        keep = np.zeros(self.U, bool)
        for i in range(self.N):
            g = np.flatnonzero(self.in_M[i])
            if len(g) <= cap:
                keep[g] = True
                continue
            uv = self.path.images[i].points_uv[self.pos[i, g]]
            w, h = self.path.images[i].size
            cell = np.floor(uv[:, 0] * 8 / max(w, 1)).clip(0, 7) * 8 + np.floor(
                uv[:, 1] * 8 / max(h, 1)
            ).clip(0, 7)
            order = np.lexsort((np.arange(len(g)), cell))
            rank = np.empty(len(g), np.int64)
            c_sorted = cell[order]
            start = np.r_[0, np.flatnonzero(np.diff(c_sorted)) + 1]
            within = np.arange(len(g)) - np.repeat(start, np.diff(np.r_[start, len(g)]))
            rank[order] = within
            pick = np.lexsort((cell, rank))[:cap]
            keep[g[pick]] = True
        self.in_M &= keep[None, :]
        self.pos[:, ~keep] = -1
        self.img_g = [g[keep[g]] for g in self.img_g]
        self.rows_kept = [np.sort(self.pos[i, g]) for i, g in enumerate(self.img_g)]
        #: the kept points of every path image as (u, v, 1) rows, image after image
        self.kept_off = np.cumsum([0] + [len(r) for r in self.rows_kept])
        self.kept_p = np.ones((int(self.kept_off[-1]), 3))
        #: row of global point g of ψ_i among all images' kept points, or -1
        self.kept_row = np.full((self.N + 1, self.U), -1, np.int64)
        for i, rows in enumerate(self.rows_kept):
            o = self.kept_off[i]
            self.kept_p[o : o + len(rows), :2] = self.path.images[i].points_uv[rows]
            at = np.full(len(self.path.images[i].points_uv), -1, np.int64)
            at[rows] = np.arange(o, o + len(rows))
            g = self.img_g[i]
            self.kept_row[i, g] = at[self.pos[i, g]]

    def _path_normals(self) -> list[np.ndarray]:
        """The plane normal in each path image's frame, from the path's homographies.

        ``i-1_H_i`` decomposes into ``n_i`` (frame i); ψ0's normal is ``R n_1`` from
        ``0_H_1``. The visibility test uses the pair's matched points; among the remaining
        solutions the one nearest ``normal_hint`` is kept.
        """
        hint = self.normal_hint
        out = [hint.copy() for _ in range(self.N + 1)]
        for i, pr in enumerate(self.path.pairs):
            xy_b = pixel_to_normalised(
                self.K_path[i + 1], self.path.images[i + 1].points_uv[pr.idx_ip1]
            )
            xy_a = pixel_to_normalised(self.K_path[i], self.path.images[i].points_uv[pr.idx_i])
            dec = decompose_homography(pr.i_H_ip1, xy_b, hint, xy_a)
            if dec.pure_rotation:
                continue
            out[i + 1] = dec.n / np.linalg.norm(dec.n)
            if i == 0:
                n0 = dec.R @ dec.n
                out[0] = n0 / np.linalg.norm(n0)
        return out

    def uv(self, i: int, g: np.ndarray) -> np.ndarray:
        """Pixel positions in ψ_i of global points ``g`` (which must belong to ψ_i)."""
        return self.path.images[i].points_uv[self.pos[i, g]]
