"""The report's numbers: how a metric is shown, each baseline's ratio to the proposed method,
experiment B's comparison, and the metrics files (``metrics.json``, ``metrics.csv``).

The metrics are the runs' own summaries; the only numbers computed here compare artefacts:
ratios of each baseline to the proposed method, and the mean distance between the
trajectories with and without the rotated images.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from vismem.report.loading import PROPOSED, TaskData, plain_and_rotated
from vismem.run_io import SUMMARY_KEYS, RunRecord

#: the summary columns of the metrics table, with their headings
METRIC_COLUMNS = {
    "converged": "converged",
    "reason": "reason",
    "steps": "steps",
    # steps and seconds compare methods only at one speed (loop.speed_profile: equal)
    "speed_profile": "speed profile",
    "final_error_mm": "final error (mm)",
    "final_error_deg": "final error (°)",
    "path_length_m": "3D path (m)",
    "pp_path_length_px": "principal point path in ψ0 (px)",
    "rotation_deg": "rotation traversed (°)",
    "max_tilt_deg": "max tilt (°)",
    "min_visible": "min visible of M_i*",
    "blind_steps": "blind steps (no direct t_H_i)",
    "median_step_ms": "median step (ms)",
}
#: columns where "baseline / proposed" is meaningful
RATIO_COLUMNS = ("steps", "path_length_m", "pp_path_length_px", "rotation_deg", "median_step_ms")


def num(v) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, int | float | np.integer | np.floating):
        return float(v)
    return None


def fmt(value) -> str:
    """How a metric is shown: yes/no, integers as such, floats to 4 significant digits."""
    if value is None:
        return "—"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        if not math.isfinite(v):
            return "—"
        return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.4g}"
    return str(value)


def ratios(runs: dict[str, RunRecord]) -> dict[str, dict[str, float | None]]:
    """baseline → column → baseline value / proposed value (None when undefined)."""
    if PROPOSED not in runs:
        return {}
    ref = runs[PROPOSED].summary
    out = {}
    for m, r in runs.items():
        if m == PROPOSED:
            continue
        row = {}
        for c in RATIO_COLUMNS:
            a, b = num(r.summary.get(c)), num(ref.get(c))
            row[c] = a / b if a is not None and b not in (None, 0.0) else None
        out[m] = row
    return out


def _point_to_polyline(points: np.ndarray, line: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance of each of ``points`` (n, d) to the polyline through ``line`` (m, d)."""
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    a, b = line[:-1], line[1:]
    ab = b - a
    ab2 = np.maximum((ab * ab).sum(axis=1), 1e-300)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk, None, :]
        tau = np.clip(((p - a) * ab).sum(axis=2) / ab2, 0.0, 1.0)
        d = np.linalg.norm(p - (a + tau[..., None] * ab), axis=2)
        out[s : s + chunk] = d.min(axis=1)
    return out


def trajectory_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance between two trajectories: the symmetric mean of point-to-polyline
    distances (each sample of one to the other's polyline)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a, b = a[np.isfinite(a).all(axis=1)], b[np.isfinite(b).all(axis=1)]
    if not len(a) or not len(b):
        return float("nan")
    return 0.5 * float(_point_to_polyline(a, b).mean() + _point_to_polyline(b, a).mean())


def rotation_over_time(run: RunRecord) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(time, rotation traversed so far in degrees) of a run: the cumulated angle between
    consecutive ground-truth orientations, else the integral of the commanded |ω|."""
    t = run.steps.get("t_s")
    if run.w_T_c is not None and len(run.w_T_c) > 1:
        R = run.w_T_c[:, :3, :3]
        c = (np.einsum("tji,tji->t", R[:-1], R[1:]) - 1.0) / 2.0
        ang = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
        cum = np.concatenate([[0.0], np.cumsum(ang)])
    elif "twist" in run.steps and t is not None and len(t) > 1:
        w = np.linalg.norm(np.asarray(run.steps["twist"], float)[:, 3:], axis=1)
        cum = np.degrees(np.concatenate([[0.0], np.cumsum(w[:-1] * np.diff(t))]))
    else:
        return None, None
    if t is None or len(t) != len(cum):
        t = np.arange(len(cum), dtype=float)
    return np.asarray(t, float), cum


def comparison_b(td: TaskData, partner: TaskData) -> dict[str, dict]:
    """Per method run in both tasks: the numbers of experiment B."""
    plain, rot = plain_and_rotated(td, partner)
    out = {}
    for m in plain.runs:
        if m not in rot.runs:
            continue
        a, b = plain.runs[m], rot.runs[m]
        row = {
            "converged": (a.summary.get("converged"), b.summary.get("converged")),
            "rotation_deg": (a.summary.get("rotation_deg"), b.summary.get("rotation_deg")),
            "path_length_m": (a.summary.get("path_length_m"), b.summary.get("path_length_m")),
            "pp_path_length_px": (
                a.summary.get("pp_path_length_px"),
                b.summary.get("pp_path_length_px"),
            ),
            "mean_distance_mm": None,
            "mean_distance_pct": None,
        }
        if a.w_T_c is not None and b.w_T_c is not None:
            d = trajectory_distance(a.w_T_c[:, :3, 3], b.w_T_c[:, :3, 3])
            row["mean_distance_mm"] = 1000.0 * d
            L = num(a.summary.get("path_length_m"))
            row["mean_distance_pct"] = 100.0 * d / L if L else None
        out[m] = row
    return out


def metrics_json(td: TaskData, partner: TaskData | None) -> dict:
    def plain(v):
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    def task_block(t: TaskData) -> dict:
        return {
            "task": t.name,
            "rotations": t.rotations,
            "runs": {
                m: {k: plain(r.summary.get(k)) for k in SUMMARY_KEYS if k in r.summary}
                for m, r in t.runs.items()
            },
            "ratios_to_proposed": {
                m: {k: plain(v) for k, v in row.items()} for m, row in ratios(t.runs).items()
            },
        }

    out = task_block(td)
    if partner is not None:
        out["partner"] = task_block(partner)
        out["experiment_b"] = {
            m: {
                k: [plain(x) for x in v] if isinstance(v, tuple) else plain(v)
                for k, v in row.items()
            }
            for m, row in comparison_b(td, partner).items()
        }
    return out


def write_csv(file: Path, td: TaskData) -> None:
    with open(file, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["task", "method", *METRIC_COLUMNS])
        for m, r in td.runs.items():
            w.writerow([td.name, m, *(r.summary.get(k, "") for k in METRIC_COLUMNS)])
