"""Speed profiles of the closed loop: the methods' own speeds, or one speed for all.

``native``: the commanded twist is sent as the controller computed it (then saturated).
Each method then moves at the speed its gains happen to give — before the final law
``ibvs-switching`` at the saturation, ``ibvs-sequential`` at its plan's pace, the
potential well below the limit — so the steps and seconds of two methods compare their
gains as much as their paths.

``equal``: every non-zero twist is rescaled, up or down, along its own direction to the
same camera speed, so that steps and seconds compare paths. The speed of a twist
(v, ω) is measured against the configured pair (v_eq, ω_eq) as

    σ(v, ω) = max(|v| / v_eq, |ω| / ω_eq),

and the twist is multiplied by r / σ: the camera moves at v_eq, or at ω_eq when its
rotation is the larger part (ω_eq ≈ v_eq / d̂ gives both the same image speed). The
ramp r is 1 while the camera travels and falls near a view the controller converges
onto, from the error the controller itself measures (never ground truth):

- in the final phase, on the final law's |X_t| (the norm of (t/d, θu) from ``t_H_N``);
- while ``ibvs-sequential`` holds ψ_{i+1} after its segment's plan has run out (until
  its points are within ``reach_tol_px``), on its RMS image error in normalised units
  (pixels / f): at a constant speed it would step over the view forever.

There r = min(1, e / x_ramp): the camera slows in proportion to the error, as the
2.5D law does, at a rate of about v_eq / (d̂ x_ramp) — 2 /s with the defaults (0.03 m/s,
0.05, d̂ = 0.3 m), the final law's default gain. A zero twist (the controller stopping:
view lost, converged, failed) stays zero, and the loop's saturation still applies.

``ibvs-sequential`` tracks a plan in time, so under ``equal`` its plan is made at the
same speeds with a constant-speed time law (:func:`method_options`); otherwise the loop
would push the camera ahead of the plan and its feedback back, every step.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

SpeedProfile = Literal["native", "equal"]
SPEED_PROFILES: tuple[str, ...] = ("native", "equal")


def twist_speed(twist: np.ndarray, v_ref: float, w_ref: float) -> float:
    """σ = max(|v| / v_ref, |ω| / w_ref) of a twist (v m/s, ω rad/s)."""
    twist = np.asarray(twist, float)
    return max(float(np.linalg.norm(twist[:3])) / v_ref, float(np.linalg.norm(twist[3:])) / w_ref)


def ramp(error: float, ramp_error: float) -> float:
    """r = min(1, e / x_ramp) (1 if the error is unknown or there is no ramp)."""
    if not math.isfinite(error) or ramp_error <= 0:
        return 1.0
    return min(1.0, max(error, 0.0) / ramp_error)


def settle_error(out, f_px: float) -> float:
    """The error to the view the controller is converging onto this step, or NaN.

    ``out`` is the controller's step record: |X_t| in the final phase; for a baseline
    whose segment plan has run out (``plan_sigma`` ≥ 1: ibvs-sequential holding ψ_{i+1})
    its RMS image error over the focal length ``f_px``.
    """
    if out.phase == "final":
        return float(out.final_error)
    sigma = float(getattr(out, "plan_sigma", math.nan))
    err_px = float(getattr(out, "ibvs_error_px", math.nan))
    if sigma >= 1.0 and math.isfinite(err_px):
        return err_px / f_px
    return math.nan


def equal_speed(
    twist: np.ndarray, v_eq: float, w_eq: float, error: float, ramp_error: float
) -> np.ndarray:
    """The twist rescaled along its direction to σ = r; see the module docstring.

    ``v_eq`` in m/s, ``w_eq`` in rad/s; ``error`` is :func:`settle_error` of the step
    (NaN while travelling).
    """
    twist = np.asarray(twist, float)
    s = twist_speed(twist, v_eq, w_eq)
    if not s > 0 or not math.isfinite(s):
        return twist.copy()
    return twist * (ramp(error, ramp_error) / s)


def method_options(method: str, section, loop_cfg):
    """The options of ``method`` under ``loop_cfg.speed_profile`` (``section`` unchanged if native).

    Under ``equal``, ``ibvs-sequential`` plans its segments at the equal speeds with a
    constant-speed time law and no minimum duration, so that its plan moves as the camera
    does.
    """
    if loop_cfg.speed_profile != "equal" or method != "ibvs-sequential":
        return section
    return dataclasses.replace(
        section,
        linear_speed_mps=loop_cfg.equal_linear_speed_mps,
        angular_speed_deg_s=loop_cfg.equal_angular_speed_deg_s,
        profile="linear",
        min_duration_s=0.0,
    )
