"""Experiment A's analysis, from the rows of its runs (one per task, method and speed
profile): aggregates per batch and profile (success rates, medians, paired ratios to the
potential with bootstrap intervals), the threshold sweeps, and the verdict on each variant
of the potential. ``make compare`` (``benchmarks/compare_methods.py``) computes it from the
runs it just made, ``vismem report --study`` from the CSV those runs were written to; both
call :func:`analyse`.

A row is a dict with the keys of :data:`vismem.study.rows.COLUMNS`; the paper task's rows
(batch ``paper``) are shown on their own, not aggregated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vismem.study.stats import NAN_ESTIMATE, Estimate, median_ci, paired_ratios

REFERENCE = "potential"
#: the threshold the sweep's two knobs have by default (servo N_M, switch_min_points)
DEFAULT_N = 20
#: the two methods whose common threshold N the sweep varies
SWEPT = ("potential", "ibvs-switching")
#: measures compared as paired ratios to the potential
RATIO_MEASURES = ("pp_path_px", "path_3d_m", "rotation_deg", "time_s")
BATCH_TITLES = {"batch": "the 20-task batch", "crossing": "the crossing batch"}


def study_profile_of(profiles) -> str:
    """The speed profile the variants and the sweep run at: ``equal`` when it was run (every
    method at one speed, so that times compare), else the first."""
    profiles = tuple(profiles)
    return "equal" if "equal" in profiles else profiles[0]


def threshold(row: dict) -> int | None:
    """The sweep threshold a row was run at, or None (the CSV's empty cell, or "")."""
    t = row["threshold"]
    return None if t is None or t == "" else int(t)


@dataclass(frozen=True)
class Design:
    """What the study ran, by label: the methods, the variants of the potential, the sweep's
    thresholds (:data:`DEFAULT_N` among them: the methods' own runs) and batches, the speed
    profiles and the one of the variants and the sweep."""

    methods: tuple[str, ...]
    variants: tuple[str, ...]
    thresholds: tuple[int, ...]
    profiles: tuple[str, ...]
    study_profile: str
    sweep_batches: tuple[str, ...]

    @classmethod
    def from_rows(cls, rows: list[dict]) -> Design:
        """The design the rows were made with, in their order. A run at a sweep threshold has
        one (``threshold``); the default threshold's runs are the methods' own, so
        :data:`DEFAULT_N` is a threshold of every sweep that ran (a sweep run at the default
        alone, ``--sweep 20``, leaves no trace in the rows and is not found)."""
        plain = [r for r in rows if threshold(r) is None]
        methods = tuple(dict.fromkeys(r["label"] for r in plain if r["label"] == r["method"]))
        variants = tuple(dict.fromkeys(r["label"] for r in plain if r["label"] != r["method"]))
        swept = [r for r in rows if threshold(r) is not None]
        thresholds = tuple(sorted({threshold(r) for r in swept} | {DEFAULT_N}))
        profiles = tuple(dict.fromkeys(r["profile"] for r in rows))
        return cls(
            methods=methods,
            variants=variants,
            thresholds=thresholds if swept else (),
            profiles=profiles,
            study_profile=study_profile_of(profiles) if profiles else "native",
            sweep_batches=tuple(dict.fromkeys(r["batch"] for r in swept)),
        )


# --- aggregates ----------------------------------------------------------------------------


@dataclass
class Aggregate:
    """One label's figures over one batch at one profile."""

    label: str
    n: int
    converged: int
    medians: dict[str, float] = field(default_factory=dict)
    ratios: dict[str, Estimate] = field(default_factory=dict)
    min_visible: int = 0
    blind_steps: int = 0
    max_tilt_deg: float = math.nan

    @property
    def rate(self) -> float:
        return self.converged / self.n if self.n else math.nan


def by(rows: list[dict], **match) -> list[dict]:
    """The rows whose values are those of ``match``."""
    return [r for r in rows if all(r[k] == v for k, v in match.items())]


def _values(rows: list[dict], tasks: list[str], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(values, converged) of ``key`` in task order (NaN, False for a missing task)."""
    at = {r["task"]: r for r in rows}
    v = np.array([at[t][key] if t in at else math.nan for t in tasks], float)
    ok = np.array([bool(at[t]["converged"]) if t in at else False for t in tasks], bool)
    return v, ok


def _paired(mine: list[dict], ref: list[dict], tasks: list[str], key: str) -> Estimate:
    """Median [CI] of ``mine``'s ``key`` over ``ref``'s, task by task where both converged."""
    v, ok_v = _values(mine, tasks, key)
    r, ok_r = _values(ref, tasks, key)
    x = paired_ratios(v, r, ok_v & ok_r)
    return median_ci(x) if len(x) else NAN_ESTIMATE


def aggregate(rows: list[dict], label: str, reference: str = REFERENCE) -> Aggregate:
    """``label``'s aggregate among ``rows`` (one batch, one profile), ratios to ``reference``."""
    mine = by(rows, label=label)
    ref = by(rows, label=reference)
    tasks = sorted({r["task"] for r in mine})
    a = Aggregate(label, len(mine), sum(bool(r["converged"]) for r in mine))
    conv = [r for r in mine if r["converged"]]
    for k in (*RATIO_MEASURES, "pp_true_px", "handover_mm", "to_views_px"):
        x = np.array([r[k] for r in conv], float)
        x = x[np.isfinite(x)]
        a.medians[k] = float(np.median(x)) if len(x) else math.nan
    for k in RATIO_MEASURES:
        a.ratios[k] = _paired(mine, ref, tasks, k)
    a.min_visible = min((int(r["min_visible"]) for r in mine), default=0)
    a.blind_steps = sum(int(r["blind_steps"]) for r in mine)
    a.max_tilt_deg = max((float(r["max_tilt_deg"]) for r in mine), default=math.nan)
    return a


def sweep_label(method: str, N: int) -> str:
    """The label of ``method``'s run at threshold ``N`` (its own label at the default)."""
    return method if N == DEFAULT_N else f"{method} N={N}"


def sweep_table(rows: list[dict], thresholds) -> list[dict]:
    """Per threshold N: each method's median pp path (CI), failure rate, and the paired
    ratio potential(N) / switching(N), over the tasks run at every threshold by both methods
    (so that the curves compare the same tasks)."""
    labels = [sweep_label(m, N) for N in thresholds for m in SWEPT]
    common = set.intersection(*({r["task"] for r in by(rows, label=L)} for L in labels))
    rows = [r for r in rows if r["task"] in common]
    tasks = sorted(common)
    out = []
    for N in thresholds:
        lab = {m: sweep_label(m, N) for m in SWEPT}
        rec: dict = {"N": N}
        for m, L in lab.items():
            mine = by(rows, label=L)
            conv = [r["pp_path_px"] for r in mine if r["converged"]]
            rec[m] = median_ci(np.array(conv)) if conv else NAN_ESTIMATE
            rec[f"{m} fail"] = (
                1.0 - sum(bool(r["converged"]) for r in mine) / len(mine) if mine else math.nan
            )
            rec[f"{m} n"] = len(mine)
        pot, sw = (by(rows, label=lab[m]) for m in SWEPT)
        rec["ratio"] = _paired(pot, sw, tasks, "pp_path_px")
        out.append(rec)
    return out


def shortest_switching(sweep: list[dict]) -> int | None:
    """The switching baseline's shortest converging threshold: among the thresholds where it
    fails least, the one with the shortest median pp path."""
    ok = [s for s in sweep if math.isfinite(s["ibvs-switching"].median)]
    if not ok:
        return None
    least = min(s["ibvs-switching fail"] for s in ok)
    best = min(
        (s for s in ok if s["ibvs-switching fail"] == least),
        key=lambda s: s["ibvs-switching"].median,
    )
    return int(best["N"])


def verdict(rows: list[dict], label: str, N_star: int | None) -> dict:
    """Issue 11's test of a variant on one batch: the visibility constraint (≥ N_M points of
    M_{i*} visible every step, or no fewer than the potential on a set smaller than that), no
    blind step, success no lower than the potential's, and the paired pp-path ratio to the
    switching baseline at ``N_star`` (CI entirely below 1)."""
    mine = {r["task"]: r for r in by(rows, label=label)}
    pot = {r["task"]: r for r in by(rows, label=REFERENCE)}
    tasks = sorted(mine)
    vis_ok = all(
        mine[t]["min_visible"] >= min(DEFAULT_N, pot[t]["min_visible"]) for t in tasks if t in pot
    )
    blind_ok = all(mine[t]["blind_steps"] == 0 for t in tasks)
    rate = sum(bool(mine[t]["converged"]) for t in tasks) / max(len(tasks), 1)
    rate_pot = sum(bool(pot[t]["converged"]) for t in tasks if t in pot) / max(len(tasks), 1)
    sw_label = sweep_label("ibvs-switching", DEFAULT_N if N_star is None else N_star)
    est = _paired(list(mine.values()), by(rows, label=sw_label), tasks, "pp_path_px")
    return {
        "label": label,
        "visibility": vis_ok,
        "no_blind": blind_ok,
        "rate": rate,
        "rate_ok": rate >= rate_pot,
        "vs_switching": est,
        "switching": sw_label,
        "ships": vis_ok and blind_ok and rate >= rate_pot and est.below(1.0),
    }


# --- the whole study ---------------------------------------------------------------------------


@dataclass
class Analysis:
    """The study's figures from its rows: per ``"batch, profile"`` the aggregates (methods,
    then variants at the study profile), per batch the sweep, the variants' verdicts and the
    switching baseline's shortest converging threshold."""

    rows: list[dict]
    design: Design
    aggs: dict[str, list[Aggregate]]
    sweeps: dict[str, list[dict]]
    verdicts: dict[str, list[dict]]
    n_star: dict[str, int | None]


def analyse(rows: list[dict], design: Design | None = None) -> Analysis:
    """The analysis of ``rows`` run as ``design`` (default: as the rows say)."""
    design = design or Design.from_rows(rows)
    aggs, sweeps, verdicts, n_star = {}, {}, {}, {}
    batches = [b for b in dict.fromkeys(r["batch"] for r in rows) if b != "paper"]
    for b in batches:
        for p in design.profiles:
            R = by(rows, batch=b, profile=p)
            labels = list(design.methods)
            if p == design.study_profile:
                labels += design.variants
            aggs[f"{b}, {p}"] = [aggregate(R, lab) for lab in labels]
        R = by(rows, batch=b, profile=design.study_profile)
        if design.thresholds and b in design.sweep_batches:
            sweeps[b] = sweep_table(R, design.thresholds)
            n_star[b] = shortest_switching(sweeps[b])
    for b in batches:
        # a batch without its own sweep is compared with the switching baseline's default
        N = n_star.setdefault(b, None)
        R = by(rows, batch=b, profile=design.study_profile)
        verdicts[b] = [verdict(R, v, N) for v in design.variants]
    return Analysis(rows, design, aggs, sweeps, verdicts, n_star)
