"""The report's section "Experiment A over the batches" (``vismem report --study CSV``): the
study ``make compare`` ran, every method and variant on batches of tasks, computed from its
CSV (``docs/EXPERIMENT-A.csv``) by the same analysis (:mod:`vismem.study`) and drawn by the
same figures (:mod:`vismem.report.figures.study`) as ``make compare``'s docs.

Like the rest of the report it recomputes no run: the numbers are medians and paired
ratios of the CSV's rows. The CSV is read and analysed before anything is written, so a bad
file leaves the workspace and any previous report as they were; a copy of it goes into the
report folder, so that the page's numbers travel with their source.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path

from vismem.report.figures.figure import Figure
from vismem.report.figures.study import RATIOS_PNG, SWEEP_PNG, study_figures
from vismem.report.results import esc
from vismem.study.analysis import BATCH_TITLES, REFERENCE, Analysis, analyse
from vismem.study.rows import read_csv
from vismem.study.stats import LEVEL, N_BOOT, Estimate, format_ci

#: the copy of the CSV in the report folder
COPY = "study.csv"
#: the compact table's paired ratios: measure → column title
TABLE_RATIOS = {"pp_path_px": "pp path in ψ0", "path_3d_m": "3D path", "time_s": "time"}


@dataclass
class Study:
    """The study's CSV and its analysis."""

    source: Path
    sha256: str
    modified: str
    analysis: Analysis


def load(csv_path: Path) -> Study:
    """Read and analyse ``csv_path`` (:class:`~vismem.errors.BadInput` if it is not the
    study's CSV)."""
    csv_path = Path(csv_path)
    rows = read_csv(csv_path)
    mtime = _dt.datetime.fromtimestamp(csv_path.stat().st_mtime, _dt.UTC)
    return Study(
        csv_path,
        hashlib.sha256(csv_path.read_bytes()).hexdigest(),
        mtime.isoformat(timespec="seconds"),
        analyse(rows),
    )


def figures(folder: Path, st: Study) -> list[Figure]:
    """Draw the study's figures into ``folder``, copy its CSV there; the page's figures."""
    shutil.copyfile(st.source, folder / COPY)
    a = st.analysis
    files = {p.name: p for p in study_figures(folder, a.sweeps, a.aggs)}
    out = []
    if RATIOS_PNG in files:
        out.append(
            Figure(
                "study-ratios",
                "Experiment A over the batches — paired ratios to the potential",
                "Per batch and speed profile, each method's and variant's principal-point path "
                "in ψ0 (red) and 3D camera path (blue) divided by the potential's on the same "
                "task, over the tasks where both converged: median and "
                f"{100 * LEVEL:.0f} % percentile-bootstrap interval ({N_BOOT} resamples). "
                "Left of 1: shorter than the potential.",
                [files[RATIOS_PNG]],
            )
        )
    if SWEEP_PNG in files:
        out.append(
            Figure(
                "study-sweep",
                "Experiment A over the batches — threshold sweeps",
                "The same threshold N for the potential's N_M and the switching baseline's "
                "rule (ibvs_switching.switch_min_points), over the tasks run at every "
                "threshold: top, the median principal-point path in ψ0 of the converged "
                f"tasks with its {100 * LEVEL:.0f} % bootstrap interval; bottom, the failure "
                "rate.",
                [files[SWEEP_PNG]],
            )
        )
    return out


def _ratio_cell(key: str, e: Estimate) -> str:
    data = f" data-value='{esc(repr(e.median))}'" if e.finite() else ""
    return f"<td data-key='{esc(key)}'{data}>{esc(format_ci(e))}</td>"


def section(st: Study, figs: list[Figure], figure_html) -> list[str]:
    """The section's HTML: what was read, one compact table per batch and profile (success
    and paired ratios, median [CI]), the sweeps' ratios and the figures (each drawn by
    ``figure_html``)."""
    a = st.analysis
    n_tasks = {b: len({r["task"] for r in a.rows if r["batch"] == b}) for b in a.sweeps}
    h = ["<h2 id='study'>Experiment A over the batches</h2>"]
    h.append(
        f"<p>Computed from <code>{esc(st.source)}</code> ({len(a.rows)} runs; sha256 "
        f"<code>{esc(st.sha256[:16])}</code>…, modified {esc(st.modified)}; copied as "
        f"<a href='{COPY}'>{COPY}</a>) by the analysis <code>make compare</code> uses "
        "(<code>vismem.study</code>). Each method and variant ran on the same path, scene and "
        "start as the potential on every task; a paired ratio is its value over the "
        "potential's on the same task and profile, over the tasks where both converged: "
        f"median [{100 * LEVEL:.0f} % percentile-bootstrap interval]. Not one of this "
        "workspace's runs.</p>"
    )
    if not a.aggs:
        h.append("<p class='note'>The CSV has no batch of tasks (only the paper task).</p>")
    for key, A in a.aggs.items():
        batch, profile = key.split(", ")
        tid = f"study-{batch}-{profile}"
        h.append(
            f"<h3>{esc(BATCH_TITLES.get(batch, batch).capitalize())}, speed profile "
            f"<code>{esc(profile)}</code></h3>"
        )
        h.append(
            f"<table class='study' id='{esc(tid)}'><thead><tr><th class='text'>method</th>"
            "<th>converged</th>"
            + "".join(f"<th>ratio {esc(t)}</th>" for t in TABLE_RATIOS.values())
            + "</tr></thead><tbody>"
        )
        for ag in A:
            cls = "proposed" if ag.label == REFERENCE else ""
            cells = [
                f"<td class='text'>{esc(ag.label)}</td>",
                f"<td data-key='converged' data-value='{ag.converged}/{ag.n}'>"
                f"{ag.converged}/{ag.n}</td>",
                *(_ratio_cell(f"ratio_{m}", ag.ratios[m]) for m in TABLE_RATIOS),
            ]
            h.append(f"<tr class='{cls}' data-method='{esc(ag.label)}'>" + "".join(cells) + "</tr>")
        h.append("</tbody></table>")
    for b, sw in a.sweeps.items():
        ratios = ", ".join(f"N = {s['N']}: {format_ci(s['ratio'], 2)}" for s in sw)
        h.append(
            f"<p>Threshold sweep, {esc(BATCH_TITLES.get(b, b))} ({sw[0]['potential n']} of "
            f"its {n_tasks[b]} tasks run at every threshold): paired ratio of the "
            f"potential's pp path to ibvs-switching's at the same N: {esc(ratios)}; the "
            "switching baseline's shortest converging threshold (fewest failures, then "
            f"shortest median): N = {esc(a.n_star[b])}.</p>"
        )
    h += [figure_html(f) for f in figs]
    return h
