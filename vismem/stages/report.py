"""Stage ``report``: one HTML page with the paper's Fig. 3–8 regenerated from this workspace's
artefacts, the figures beyond the paper, the metrics table and what was run.

``run(workspace, task)`` reads only artefacts (``paths/<task>.h5``,
``runs/<task>/<method>.h5``, ``base.h5`` for the scene's texture and the
animation's frames, and the other artefacts' attributes for provenance; with ``study``, the
CSV of experiment A's study, :mod:`vismem.report.study`) and writes ``report/index.html``
with the figures beside it under stable names
(:data:`vismem.report.figures.build.FIGURES`), plus ``metrics.json`` and ``metrics.csv``.
It never recomputes the method's results (see :mod:`vismem.report.metrics`). The
report has no config section: what it shows is read from the artefacts.

The sections live in :mod:`vismem.report`; this module composes them.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from vismem.lock import claim, locks_workspace
from vismem.log import logger
from vismem.report import loading, metrics, page, provenance, publish
from vismem.report import study as study_section
from vismem.report.figures.build import build_figures
from vismem.workspace import Workspace


@locks_workspace(shared=True)
def run(
    workspace: Path,
    task: str | None = None,
    out: Path | None = None,
    *,
    rotated_task: str | None = None,
    study: Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Build the report of ``task`` into ``out`` (default ``WS/report``); return its
    ``index.html``. Experiment B's task is found as :mod:`vismem.report.loading` says, an
    existing report in ``out`` is replaced only with ``overwrite``, and ``study`` (the CSV of
    ``make compare``) adds experiment A over the batches."""
    ws = Workspace(workspace)
    out = Path(out) if out is not None else ws.report
    publish.check_out(out, overwrite)
    # read before anything is written: a bad CSV leaves everything as it was
    st = study_section.load(study) if study is not None else None
    claim(ws.root, out)
    task = loading.resolve_task(ws, task)
    t0 = time.perf_counter()
    td = loading.load_task(ws, task)
    partner = None
    pair = loading.find_partner(ws, task, rotated_task)
    if pair is not None:
        other = pair[1] if pair[0] == task else pair[0]
        partner = loading.load_task(ws, other, require_proposed=False)
        logger.info("experiment B: %s against %s", *pair)
    base = loading.load_base(ws)
    logger.debug("read artefacts: %.2f s", time.perf_counter() - t0)

    with publish.building(out) as tmp:
        figs = build_figures(tmp, td, partner, base)
        if st is not None:
            figs += study_section.figures(tmp, st)
        (tmp / "metrics.json").write_text(json.dumps(metrics.metrics_json(td, partner), indent=2))
        metrics.write_csv(tmp / "metrics.csv", td)
        extra = [tmp / "metrics.json", tmp / "metrics.csv"]
        if st is not None:
            extra.append(tmp / study_section.COPY)
        prov = provenance.provenance(ws, [td] + ([partner] if partner else []))
        html = page.render_html(
            tmp, td, partner, figs, prov, provenance.environment(), extra, study=st
        )
        (tmp / "index.html").write_text(html, encoding="utf-8")
    logger.info("report of task %s written to %s (%.1f s)", task, out, time.perf_counter() - t0)
    return out / "index.html"


def summary(index: Path) -> dict:
    """The ``--json`` summary of a written report."""
    return {"stage": "report", "report": str(index)}
