"""Prototype variants of the potential's attraction, to test experiment A's mechanism
(docs/EXPERIMENT-A.md): the potential is zero only once *all* of M_{i*} is inside C_free,
which may pin the camera near each view.

- ``core``: attract only a core of each set — the points of M_i nearest the set's centroid
  in ψ_{i+1} whose bounding box covers at most ``fraction`` of C_free's area (the whole set
  when it is smaller; at least N_h points). The stall fix then attracts the next sets as
  soon as the core is in.
- ``lookahead``: the outside points of M_{i*+1} are attracted together with M_{i*}'s, a
  share ``beta`` of them (evenly spread; ``beta = 1``: all), so that the camera heads for
  the next set before the current one is all in C_free.

Everything else (perception, i*, the visibility rule, the final law) is the potential's.
These live outside ``vismem/servo/`` while the controller is being split into parts; they
read the controller's own bookkeeping (``in_M``, ``G``, ``tracked_flag``) and are to become
options of its potential law.
"""

from __future__ import annotations

import numpy as np

from vismem.servo.controller import PotentialController
from vismem.tracking import homography_jacobians


def core_sets(ctrl: PotentialController, fraction: float) -> np.ndarray:
    """(N, U) membership of each set's core (see the module docstring)."""
    cfg = ctrl.cfg
    ml, mr, mt, mb = cfg.c_free_margin_px
    core = np.zeros_like(ctrl.in_M)
    for j in range(ctrl.N):
        g = np.flatnonzero(ctrl.in_M[j])
        if not len(g):
            continue
        w, h = ctrl.path.images[j + 1].size
        budget = fraction * (w - ml - mr) * (h - mt - mb)
        uv = ctrl.path.images[j + 1].points_uv[ctrl.pos[j + 1, g]]
        order = np.argsort(np.linalg.norm(uv - uv.mean(axis=0), axis=1), kind="stable")
        # bounding-box area of the k nearest points, for every k
        lo = np.minimum.accumulate(uv[order], axis=0)
        hi = np.maximum.accumulate(uv[order], axis=0)
        area = np.prod(hi - lo, axis=1)
        k = max(int(np.sum(area <= budget)), min(len(g), cfg.n_h))
        core[j, g[order[:k]]] = True
    return core


class CoreController(PotentialController):
    """The potential attracting only the core of each set (``core_sets``)."""

    method = "potential"

    def __init__(self, path, K_camera, cfg, fraction: float):
        super().__init__(path, K_camera, cfg)
        self.fraction = fraction
        self._core = core_sets(self, fraction)

    def _attracted(self, escalate: bool = False):
        # the sets' membership is read by the attraction alone here; the i* rule and the
        # visibility counts keep the whole sets
        whole, self.in_M = self.in_M, self._core
        try:
            return super()._attracted(escalate)
        finally:
            self.in_M = whole


class LookaheadController(PotentialController):
    """The potential attracting a share of M_{i*+1}'s outside points with M_{i*}'s."""

    method = "potential"

    def __init__(self, path, K_camera, cfg, beta: float):
        super().__init__(path, K_camera, cfg)
        self.beta = beta

    def _attracted(self, escalate: bool = False):
        uv, sets = super()._attracted(escalate)
        j = self.i_star + 1
        if j > self.N - 1 or j in sets or self.G[j + 1] is None or self.beta <= 0:
            return uv, sets
        g = np.flatnonzero(self.in_M[j] & ~self.tracked_flag)
        if not len(g):
            return uv, sets
        nxt, _, w = homography_jacobians(self.G[j + 1], self._path_uv(j + 1, g))
        nxt = nxt[(w > 0) & ~self._in_C_free(nxt)]
        k = int(round(self.beta * len(nxt)))
        if k == 0:
            return uv, sets
        pick = np.unique(np.linspace(0, len(nxt) - 1, k).round().astype(int))
        return np.concatenate([uv, nxt[pick]]), [*sets, j]


#: variant kind → controller class
LAWS = {"core": CoreController, "lookahead": LookaheadController}


def make_law_controller(kind: str, value: float, path, K, cfg):
    """The prototype controller of ``kind`` with its parameter ``value``."""
    return LAWS[kind](path, K, cfg, value)
