"""Experiment A's study as figures (:mod:`vismem.study`): the threshold sweeps as curves and
the paired ratios to the potential, drawn from the analysis of the study's rows. The same
drawings go to docs/figures/ (``make compare``) and into the report (``--study``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vismem.report.figures.style import plt, save, style
from vismem.study.analysis import BATCH_TITLES, REFERENCE, SWEPT, Aggregate

#: stable file names
SWEEP_PNG = "compare_sweep.png"
RATIOS_PNG = "compare_ratios.png"


def sweep_figure(out: Path, sweeps: dict[str, list[dict]]) -> list[Path]:
    """Per batch (a column): median pp path with its CI, and the failure rate, against the
    threshold N, for both swept methods."""
    fig, axes = plt.subplots(2, len(sweeps), figsize=(5.2 * len(sweeps), 6.4), squeeze=False)
    for c, (batch, sw) in enumerate(sweeps.items()):
        N = np.array([s["N"] for s in sw], float)
        for k, m in enumerate(SWEPT):
            colour, name = style(m)
            med = np.array([s[m].median for s in sw])
            lo = np.array([s[m].lo for s in sw])
            hi = np.array([s[m].hi for s in sw])
            # side by side, so that overlapping intervals stay readable
            x = N + (k - 0.5) * 0.4
            axes[0, c].errorbar(x, med, yerr=[med - lo, hi - med], color=colour, marker="o",
                                capsize=3, label=name)  # fmt: skip
            axes[1, c].plot(N, [100 * s[f"{m} fail"] for s in sw], color=colour, marker="o",
                            label=name)  # fmt: skip
        axes[0, c].set_title(f"{BATCH_TITLES.get(batch, batch)}: {sw[0]['potential n']} tasks")
        axes[0, c].set_ylabel("median pp path in ψ0 (px), 95 % CI")
        axes[1, c].set_ylabel("failures (%)")
        axes[1, c].set_xlabel("threshold N (potential's N_M, switching's rule)")
        axes[1, c].set_ylim(-3, 103)
        for ax in axes[:, c]:
            ax.set_xticks(N)
            ax.grid(alpha=0.3)
        axes[0, c].legend(fontsize=8)
    fig.tight_layout()
    return save(fig, out, svg=False)


def ratios_figure(out: Path, aggs: dict[str, list[Aggregate]]) -> list[Path]:
    """Per ``"batch, profile"`` (a panel): each label's paired ratios of the pp path and the
    3D path to the potential, median and 95 % CI."""
    fig, axes = plt.subplots(1, len(aggs), figsize=(5.6 * len(aggs), 4.2), squeeze=False)
    for c, (key, A) in enumerate(aggs.items()):
        A = [a for a in A if a.label != REFERENCE]
        ax = axes[0, c]
        for k, a in enumerate(A):
            for j, meas in enumerate(("pp_path_px", "path_3d_m")):
                e = a.ratios[meas]
                if not e.finite():
                    continue
                y = k + (j - 0.5) * 0.3
                name = ("pp path in ψ0", "3D path")[j]
                ax.errorbar(e.median, y, xerr=[[e.median - e.lo], [e.hi - e.median]],
                            color=("tab:red", "tab:blue")[j], marker="os"[j], capsize=3,
                            label=name if k == 0 else None)  # fmt: skip
        ax.axvline(1.0, color="k", lw=0.8)
        ax.set_yticks(range(len(A)))
        ax.set_yticklabels([a.label for a in A], fontsize=8)
        ax.set_xlabel("paired ratio to the potential (median, 95 % CI)")
        ax.set_title(key)
        ax.grid(alpha=0.3, axis="x")
        if A:
            ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, out, svg=False)


def study_figures(
    out_dir: Path, sweeps: dict[str, list[dict]], aggs: dict[str, list[Aggregate]]
) -> list[Path]:
    """The sweep curves (if a sweep ran) and the paired-ratio plot (if a batch ran) in
    ``out_dir``; the written PNGs."""
    written = []
    if sweeps:
        written += sweep_figure(Path(out_dir) / SWEEP_PNG, sweeps)
    if aggs:
        written += ratios_figure(Path(out_dir) / RATIOS_PNG, aggs)
    return written
