"""``runs/<task>/<method>.h5``: one closed-loop run of servo-sim, read by report.

Layout::

    / attrs        the run's summary (SUMMARY_KEYS) + task, method, robot, config
    /steps/<key>   one row per control step (STEP_KEYS; missing ones are simply absent)
    /anim/...      a subsample of the steps for the animation: the step indices, and
                   for each kept step the tracked and predicted points (ragged, with
                   offsets) — the camera image is re-rendered from the ground truth
    /ground_truth/w_T_c (T, 4, 4), w_T_c_desired (4, 4)    evaluation only

The per-step arrays are what the controller saw and did (from images alone); the
ground-truth group is the simulator's, for scoring and figures only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vismem.artefacts import open_artefact, read_attrs

SCHEMA = "vismem.run"

#: per-step datasets: name → meaning (T = number of steps, N + 1 = path images)
STEP_KEYS: dict[str, str] = {
    "t_s": "(T,) time since the start, s",
    "phase": "(T,) int8: 0 the method's own law (potential §III-B.1–6, or IBVS), 1 final "
    "2.5D law (§III-B.7)",
    "i_star": "(T,) int: the potential's selected matching set M_{i*} (-1 in the final phase "
    "and for the baselines)",
    "segment": "(T,) int: a baseline's segment i, servoing M_i towards ψ{i+1} (-1 in the final "
    "phase and for the potential)",
    "target": "(T,) int: the path image the law drives towards (ψ{i*+1}, ψ{i+1}; N in the "
    "final phase)",
    "n_tracked": "(T,) int: tracked points in the image",
    "visible_per_image": "(T, N+1) int: |V_i|, visible points of each path image",
    "H_source": "(T, N+1) int8: how t_H_i was obtained: 0 none, 1 direct, 2 composed",
    "visible_selected": "(T,) int: visible points of the set the law drives: M_{i*}, a "
    "baseline's servoed points of M_i, M_{N-1}'s points in ψN in the final phase",
    "potential": "(T,) the visibility potential V (pixels); NaN for the baselines",
    "final_error": "(T,) |X_t| of the 2.5D law (t/d and θu stacked), NaN before the switch",
    "twist": "(T, 6) commanded camera twist (v [m/s], ω [rad/s]) in the camera frame",
    "pp_in_psi0": "(T, 2) principal point of ψt in ψ0's pixels via estimated homographies",
    "q": "(T, 6) joint positions, rad (ur5 only)",
    "command": "(T, 2) the wheels' realised command (v m/s, ω rad/s) after the robot's limits "
    "(unicycle only)",
    "timing_ms": "(T, K) time of each part of the step, ms (names in attr timing_parts)",
    "tilt_est_deg": "(T,) tilt of the optical axis from the plane normal, from t_H_i (images)",
    "n_attracted": "(T,) points attracted by the potential (outside C_free); 0 for the baselines",
}

#: summary attributes every run carries (the ``--json`` run record)
SUMMARY_KEYS = (
    "method",
    "robot",
    "converged",
    "reason",
    "steps",
    "final_error_mm",
    "final_error_deg",
    "path_length_m",
    "pp_path_length_px",
    "rotation_deg",
    "max_tilt_deg",
    "min_visible",
    "blind_steps",
    "median_step_ms",
    "speed_profile",
)


@dataclass
class RunRecord:
    """A run in memory: the summary, the per-step arrays, the animation, the ground truth."""

    summary: dict
    steps: dict[str, np.ndarray]
    timing_parts: list[str] = field(default_factory=list)
    #: step indices kept for the animation and, for each, tracked/predicted points (n, 2)
    anim_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    anim_tracked_uv: list[np.ndarray] = field(default_factory=list)
    anim_predicted_uv: list[np.ndarray] = field(default_factory=list)
    w_T_c: np.ndarray | None = None
    w_T_c_desired: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _ragged(arrays: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(arrays) + 1, np.int64)
    offsets[1:] = np.cumsum([len(a) for a in arrays])
    data = (
        np.concatenate([np.asarray(a, float).reshape(-1, 2) for a in arrays])
        if arrays
        else (np.zeros((0, 2)))
    )
    return data, offsets


def _unragged(data: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    return [data[offsets[i] : offsets[i + 1]] for i in range(len(offsets) - 1)]


def write_run(f, run: RunRecord) -> None:
    """Write ``run`` into the open artefact ``f``."""
    for key, value in {**run.summary, **run.extra}.items():
        f.attrs[key] = (
            json.dumps(value) if isinstance(value, list | dict) or value is None else value
        )
    steps = f.create_group("steps")
    steps.attrs["timing_parts"] = json.dumps(run.timing_parts)
    for key, value in run.steps.items():
        steps.create_dataset(key, data=np.asarray(value), compression="gzip", compression_opts=1)
    anim = f.create_group("anim")
    anim.create_dataset("steps", data=np.asarray(run.anim_steps, np.int64))
    for name, arrays in (("tracked", run.anim_tracked_uv), ("predicted", run.anim_predicted_uv)):
        data, offsets = _ragged(arrays)
        anim.create_dataset(f"{name}_uv", data=data)
        anim.create_dataset(f"{name}_offsets", data=offsets)
    if run.w_T_c is not None:
        gt = f.create_group("ground_truth")
        gt.attrs["note"] = "simulator ground truth: for evaluation only, never for control"
        gt.create_dataset("w_T_c", data=run.w_T_c, compression="gzip", compression_opts=1)
        if run.w_T_c_desired is not None:
            gt.create_dataset("w_T_c_desired", data=run.w_T_c_desired)


def read_run(file: Path) -> RunRecord:
    with open_artefact(file, SCHEMA) as f:
        attrs = read_attrs(f)
        summary = {k: attrs.pop(k) for k in SUMMARY_KEYS if k in attrs}
        steps = {k: f["steps"][k][()] for k in f["steps"]}
        anim = f["anim"]
        record = RunRecord(
            summary=summary,
            steps=steps,
            timing_parts=json.loads(f["steps"].attrs.get("timing_parts", "[]")),
            anim_steps=anim["steps"][()],
            anim_tracked_uv=_unragged(anim["tracked_uv"][()], anim["tracked_offsets"][()]),
            anim_predicted_uv=_unragged(anim["predicted_uv"][()], anim["predicted_offsets"][()]),
            extra=attrs,
        )
        if "ground_truth" in f:
            record.w_T_c = f["ground_truth"]["w_T_c"][()]
            if "w_T_c_desired" in f["ground_truth"]:
                record.w_T_c_desired = f["ground_truth"]["w_T_c_desired"][()]
        return record
