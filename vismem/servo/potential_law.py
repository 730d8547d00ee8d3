"""The visibility-potential law (paper §III-B steps 4–6, :class:`PotentialLaw`).

4. i* = the largest i whose M_i has ≥ N_M visible points;
5. the potential V (paper eq. 6) on the points of M_{i*} *outside* C_free
   (predicted through ``t_H_{i*+1}``); when M_{i*} has (almost) none left
   outside, the next sets' points are attracted too (predicted by composed
   homographies), which removes the stall of DESIGN.md §3 ("next sets"); after
   ``progress.stall_s / 2`` without progress the next set replaces M_{i*}
   ("escalation"); with ``attract: all`` every point of M_{i*} is in the sum, as in
   the paper's eq. 6;
6. the force (v/d, ω) = −ε L⁺ ∇V with L = [S Q], ρ from the decomposition of
   ``t_H_{i*+1}`` (eq. 1) and a damped, weighted pseudo-inverse, plus an appearance
   term in two parts: the distance to the plane back to ψ_{i*+1}'s, the optical axis
   onto the estimated plane normal; the translation is scaled by the configured plane
   distance d̂ (it is only known up to d).

Each safeguard that the paper's text does not have is one switch of
:class:`PotentialLawConfig` (``damped``, ``attract``, ``weighted``, ``appearance``,
``next_sets``, ``escalation``); with all of them off (``configs/paper-law.yaml``, with
the final law's ``hold`` and perception's ``visibility_rule``) the law is the paper's:
−ε L⁺ ∇V on every point of M_{i*}.

The law takes the :class:`~vismem.servo.perception.PerceptionRecord` of the step
and an optional robot Jacobian J_s (scaled camera twist = J_s u, see
:func:`vismem.control.scaled_jacobian`): it then returns the robot command
u = -ε (L J_s)⁺ ∇V (+ J_s⁺ of the appearance term) with the same damping.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from vismem.control import (
    appearance_twist,
    grad_uv_to_xy,
    potential_force,
    through_robot,
    visibility_potential,
)
from vismem.geometry import apply_homography, rho_ratios
from vismem.options import option
from vismem.servo.perception import PerceptionRecord, plane_tilt_deg
from vismem.tracking import homography_jacobians


@dataclass(frozen=True)
class PotentialLawConfig:
    """i*, the attracted points, the force -ε L⁺ ∇V and the terms added to it."""

    k: float = option(0.05, doc="k of g(x) = x (atan(kπx)/π + t): ramp sharpness", unit="1/px")
    t: float = option(0.5, doc="t of g(x): 0.5 makes g a smooth ramp (0 inside, x outside)")
    gain: float = option(
        3e-4,
        doc="ε of the potential force -ε L⁺ ∇V (∇V in normalised units, ≈ f per point outside)",
        unit="1/s",
        min=0.0,
    )
    damping: float = option(
        0.05,
        doc="μ of the damped pseudo-inverse (LᵀL + μ' I)⁻¹Lᵀ, relative: μ' = μ trace(LᵀL)/6; "
        "0 = plain pseudo-inverse",
        min=0.0,
    )
    dof_weights: tuple[float, float, float, float, float, float] = option(
        (1.0, 1.0, 10.0, 10.0, 10.0, 1.0),
        doc="relative cost of (v_x, v_y, v_z, ω_x, ω_y, ω_z) in the damped inverse "
        "(W of (LᵀL + μ' W)⁻¹Lᵀ); >1 makes a motion costlier",
        min=0.0,
    )
    distance_gain: float = option(
        1.0,
        doc="appearance term, distance part: rate pulling the camera's distance to the plane "
        "back to ψ_{i*+1}'s (ties the path to the views' heights)",
        unit="1/s",
        min=0.0,
    )
    tilt_gain: float = option(
        1.0,
        doc="appearance term, tilt part: rate turning the optical axis onto the estimated "
        "plane normal (the camera's tilt from the plane, not the view's)",
        unit="1/s",
        min=0.0,
    )
    next_set_min_outside: int = option(
        10,
        doc="stall fix: when fewer points of M_{i*} than this are outside C_free, attract "
        "the next sets' points too",
        min=1,
    )
    # the safeguards, one switch each (configs/paper-law.yaml turns them all off)
    damped: bool = option(
        True, doc="safeguard: the damped pseudo-inverse (damping); off: the plain L⁺"
    )
    attract: Literal["outside", "all"] = option(
        "outside",
        doc="safeguard: attract the points of M_{i*} outside C_free only; all: every point "
        "of M_{i*} in the sum (the visible ones at their tracked positions too)",
    )
    weighted: bool = option(
        True, doc="safeguard: dof_weights in the damped inverse; off: uniform weights"
    )
    appearance: bool = option(
        True, doc="safeguard: the appearance term (distance and tilt parts) added to the force"
    )
    next_sets: bool = option(
        True,
        doc="safeguard (stall fix): attract the next sets' points when M_{i*} has fewer "
        "than next_set_min_outside outside C_free",
    )
    escalation: bool = option(
        True,
        doc="safeguard: after progress.stall_s/2 without progress the next set "
        "replaces M_{i*} (a local minimum)",
    )

    core_fraction: float = option(
        1.0,
        doc="vismem's variant, not the paper's (docs/EXPERIMENT-A.md): attract only each "
        "set's core, the points of M_i nearest its centroid in ψ_{i+1} whose bounding box "
        "covers at most this fraction of C_free (at least N_h of them); ≥ 1: the whole set",
        min=0.0,
    )
    lookahead: float = option(
        0.0,
        doc="vismem's variant, not the paper's (docs/EXPERIMENT-A.md): this share of "
        "M_{i*+1}'s points outside C_free (evenly spread) is attracted with M_{i*}'s; 0: none",
        min=0.0,
        max=1.0,
    )

    MOVED_KEYS: ClassVar[dict[str, str]] = {
        "appearance_gain": "servo.potential.distance_gain and servo.potential.tilt_gain",
    }


def core_sets(pts, margins, n_min: int, fraction: float) -> np.ndarray:
    """(N, U) membership of each set's core: the points of M_i nearest the set's centroid in
    ψ_{i+1} whose bounding box covers at most ``fraction`` of C_free (the image of ψ_{i+1}
    less ``margins`` (left, right, top, bottom)), and at least ``n_min`` of them."""
    ml, mr, mt, mb = margins
    core = np.zeros_like(pts.in_M)
    for j in range(pts.N):
        g = np.flatnonzero(pts.in_M[j])
        if not len(g):
            continue
        w, h = pts.path.images[j + 1].size
        uv = pts.uv(j + 1, g)
        order = np.argsort(np.linalg.norm(uv - uv.mean(axis=0), axis=1), kind="stable")
        # bounding-box area of the k points nearest the centroid, for every k
        lo = np.minimum.accumulate(uv[order], axis=0)
        hi = np.maximum.accumulate(uv[order], axis=0)
        area = np.prod(hi - lo, axis=1)
        budget = fraction * (w - ml - mr) * (h - mt - mb)
        k = max(int(np.sum(area <= budget)), min(len(g), n_min))
        core[j, g[order[:k]]] = True
    return core


@dataclass
class PotentialStep:
    """What the law commanded at one step, and the quantities it was computed from."""

    #: robot command u (the scaled twist (v/d, ω) for a 6-DOF camera)
    u: np.ndarray
    #: the scaled camera twist (v/d, ω) it makes
    twist_scaled: np.ndarray
    #: the potential V of the attracted points
    V: float
    #: estimated tilt of the optical axis from the plane, via t_H_{i*+1} (°)
    tilt_deg: float


class PotentialLaw:
    """i* and the force; see the module docstring.

    Parameters
    ----------
    cfg
        :class:`PotentialLawConfig`.
    n_m_eff
        (N,) visible points of each M_i for it to be selectable (``PathPoints.n_m_eff``).
    """

    def __init__(self, cfg: PotentialLawConfig, n_m_eff: np.ndarray):
        self.cfg = cfg
        self.n_m_eff = n_m_eff
        #: the selected matching set M_{i*}
        self.i_star = 0
        #: i* at which the next set replaced M_{i*} (a local minimum), -1 if none
        self.escalated_at = -1
        #: (N, U) membership of the attracted part of each set (``core_fraction``)
        self._attract_M: np.ndarray | None = None

    def seen(self, rec: PerceptionRecord) -> np.ndarray:
        """Indices of the sets with N_M visible points (the selectable M_i)."""
        return np.flatnonzero(rec.visible_in_M >= self.n_m_eff)

    def select(self, rec: PerceptionRecord) -> int:
        """Step 4: i* = the largest i whose M_i has N_M visible points (else the most seen)."""
        good = self.seen(rec)
        counts = rec.visible_in_M
        if len(good):
            self.i_star = int(good[-1])
        elif counts.max(initial=0) > 0:
            self.i_star = int(np.argmax(counts))
        if self.i_star != self.escalated_at:
            self.escalated_at = -1
        return self.i_star

    def escalate(self) -> bool:
        """A local minimum at i* (no progress for a while): attract the next set from now on,
        until i* changes. Returns False if the rule is off or already escalated here."""
        if not self.cfg.escalation or self.escalated_at >= 0:
            return False
        self.escalated_at = self.i_star
        return True

    @property
    def stuck(self) -> bool:
        """The next set replaces M_{i*} (escalated at this i*)."""
        return self.escalated_at >= 0

    def attracted(self, rec: PerceptionRecord) -> tuple[np.ndarray, list[int]]:
        """Positions of the points to attract and the sets used: the untracked points of
        M_{i*} predicted outside C_free (and the next sets' while too few), or with
        ``attract: all`` every point of M_{i*} (tracked ones where they are tracked)."""
        cfg, per = self.cfg, rec.source
        N, pts = per.N, per.pts
        out, sets = [], []
        total = 0
        # without progress for a while (a local minimum: M_{i*} cannot all be brought into
        # C_free from here), the next set is attracted instead of it
        j = min(self.i_star + 1, N - 1) if self.stuck else self.i_star
        every = cfg.attract == "all"
        in_M = self._attracted_sets(per)
        while j <= N - 1:
            g = np.flatnonzero(in_M[j] & ~per.tracked_flag)
            if per.G[j + 1] is not None and len(g):
                uv, _, w = homography_jacobians(per.G[j + 1], pts.uv(j + 1, g))
                ok = (w > 0) if every else (w > 0) & ~per.in_C_free(uv)
                if ok.any():
                    out.append(uv[ok])
                    total += int(ok.sum())
            if every:
                out.append(per.trk_uv[in_M[j, per.trk_g]])
            sets.append(j)
            if not cfg.next_sets or total >= cfg.next_set_min_outside:
                break
            j += 1
        nxt = self._look_ahead(per, sets)
        if len(nxt):
            out.append(nxt)
            sets.append(self.i_star + 1)
        uv = np.concatenate(out) if out else np.zeros((0, 2))
        return uv, sets

    def _attracted_sets(self, per) -> np.ndarray:
        """Each set's attracted part: the whole M_i, or its core (``core_fraction``)."""
        if self.cfg.core_fraction >= 1.0:
            return per.pts.in_M
        if self._attract_M is None:
            self._attract_M = core_sets(
                per.pts, per.cfg.c_free_margin_px, per.cfg.n_h, self.cfg.core_fraction
            )
        return self._attract_M

    def _look_ahead(self, per, sets: list[int]) -> np.ndarray:
        """``lookahead``'s share of M_{i*+1}'s points predicted outside C_free, evenly spread
        (none when that set is attracted already)."""
        j = self.i_star + 1
        if self.cfg.lookahead <= 0 or j > per.N - 1 or j in sets or per.G[j + 1] is None:
            return np.zeros((0, 2))
        g = np.flatnonzero(per.pts.in_M[j] & ~per.tracked_flag)
        if not len(g):
            return np.zeros((0, 2))
        uv, _, w = homography_jacobians(per.G[j + 1], per.pts.uv(j + 1, g))
        uv = uv[(w > 0) & ~per.in_C_free(uv)]
        k = int(round(self.cfg.lookahead * len(uv)))
        if k == 0:
            return np.zeros((0, 2))
        return uv[np.unique(np.linspace(0, len(uv) - 1, k).round().astype(int))]

    def done(self, rec: PerceptionRecord, att_uv: np.ndarray) -> bool:
        """Nothing left to do before the final law: the last set has nothing to attract, or
        cannot be brought further in."""
        return self.i_star == rec.source.N - 1 and (len(att_uv) == 0 or self.stuck)

    def step(
        self, rec: PerceptionRecord, att_uv: np.ndarray, J_s: np.ndarray | None = None
    ) -> PotentialStep:
        """Steps 5-6: V on ``att_uv`` and the force, plus the appearance term."""
        cfg, per = self.cfg, rec.source
        j = min(self.i_star + 1, per.N)
        dec = per.decompose(j)
        tilt = plane_tilt_deg(dec)
        V = 0.0
        u = np.zeros(6 if J_s is None else J_s.shape[1])
        if len(att_uv):
            V, grad = visibility_potential(att_uv, per.C_free, cfg.k, cfg.t)
            xy = apply_homography(per._K_inv, att_uv)  # pixel_to_normalised
            rho = rho_ratios(dec, xy)
            ok = np.isfinite(rho) & (rho > 0)
            if ok.any():
                six = J_s is None or J_s.shape[1] == 6
                w = cfg.dof_weights if cfg.weighted and six else None
                u = potential_force(
                    xy[ok],
                    rho[ok],
                    grad_uv_to_xy(grad[ok], per.K),
                    cfg.gain,
                    cfg.damping if cfg.damped else 0.0,
                    weights=w,
                    J=J_s,
                )
        if cfg.appearance and (cfg.distance_gain > 0 or cfg.tilt_gain > 0):
            app = appearance_twist(dec.R, dec.t_over_d, dec.n, cfg.distance_gain, cfg.tilt_gain)
            u = u + through_robot(app, J_s)
        twist_s = u if J_s is None else J_s @ u
        return PotentialStep(u, twist_s, V, tilt)

    def ahead(self, rec: PerceptionRecord) -> int:
        """Visible points of the sets beyond M_{i*}: they grow as the camera advances."""
        per = rec.source
        return int(np.sum(rec.visible.any(axis=1) & (per.pts.latest[per.trk_g] > self.i_star)))
