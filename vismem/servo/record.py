"""One step of any servo controller, as it is recorded (:class:`StepOutput`).

The same fields for the three methods, each meaning what its name says: a field that
does not apply to a method holds -1 or NaN (the potential has no segment, a baseline no
i* and no potential V).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vismem.servo.perception import H_SOURCE_NAMES


@dataclass
class StepOutput:
    """What one controller step decided, and why."""

    #: commanded camera twist (v [m/s] = d̂ · v/d, ω [rad/s]) in the camera frame
    twist: np.ndarray
    #: the same as computed, (v/d [1/s], ω [rad/s])
    twist_scaled: np.ndarray
    phase: str  # "potential" | "ibvs" | "final"
    status: str  # "running" | "converged" | "failed"
    reason: str
    #: the potential's selected matching set M_{i*}; -1 for the baselines
    i_star: int
    #: a baseline's segment i (servoing M_i towards ψ{i+1}); -1 for the potential
    segment: int
    #: the path image the law drives towards: ψ{i*+1} or ψ{i+1}, ψN in the final phase
    target: int
    n_tracked: int
    #: |V_i| for each path image i (N+1,)
    V_sizes: np.ndarray
    #: how each t_H_i was obtained: 0 none, 1 direct, 2 composed (N+1,)
    H_source: np.ndarray
    #: the visibility potential V of the attracted points (NaN for the baselines)
    potential: float
    #: visible points of the set the law drives: M_{i*} (potential), M_i's points servoed
    #: (baselines), ψN's (final phase)
    n_visible_selected: int
    #: points attracted by the potential (outside C_free); 0 for the baselines
    n_attracted: int
    #: |X_t| of the 2.5D law (t/d and θu stacked); NaN before the final phase
    final_error: float
    #: principal point of ψt in ψ0's pixels, via 0_G_i inv(t_G_i) (NaN if unknown)
    pp_in_psi0: np.ndarray
    #: estimated tilt of the optical axis from the plane normal, degrees (NaN if unknown)
    tilt_deg: float
    #: fraction of ψN's predicted border area inside the image
    overlap_N: float
    #: ms per part: track, homographies, control
    timings: dict[str, float] = field(default_factory=dict)
    #: tracked positions (n, 2)
    tracked_uv: np.ndarray | None = None
    #: where the law drives points to (m, 2): the predicted positions of the attracted
    #: points (potential) or the desired positions s* (IBVS)
    target_uv: np.ndarray | None = None
    #: RMS distance of the servoed points to their desired positions s*, px (IBVS only)
    ibvs_error_px: float = math.nan
    #: planned fraction σ of the current segment (ibvs-sequential only)
    plan_sigma: float = math.nan
    #: the robot command u the twist came from (= the twist for a 6-DOF camera)
    command: np.ndarray | None = None

    @property
    def H_source_names(self) -> list[str]:
        return [H_SOURCE_NAMES[int(s)] for s in self.H_source]
