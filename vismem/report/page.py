"""The report's HTML page: results, the paper's figures, experiment B, the figures beyond
the paper and what was run. One self-contained file that opens from disk, with the figures
beside it; every text from an artefact is escaped."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from vismem import __version__
from vismem.report.figures.figure import Figure
from vismem.report.loading import TaskData
from vismem.report.results import esc as _e
from vismem.report.results import experiment_a, experiment_b, failures, metrics_table
from vismem.report.study import Study, section

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0;
 color:#222;background:#fafafa;line-height:1.45}
main{max-width:1100px;margin:0 auto;padding:1em 2em 3em}
h1{font-size:1.6em;margin-bottom:.2em} h2{margin-top:2em;border-bottom:1px solid #ccc}
nav{font-size:.9em;background:#fff;border:1px solid #ddd;padding:.5em 1em}
nav a{margin-right:1em}
table{border-collapse:collapse;margin:.8em 0;font-size:.88em;background:#fff}
th,td{border:1px solid #ccc;padding:.25em .55em;text-align:right;vertical-align:top}
th{background:#eee} td.text,th.text{text-align:left}
tr.failed td{background:#fdecea} tr.proposed td{background:#eef6ee}
figure{margin:1.2em 0;background:#fff;border:1px solid #ddd;padding:.6em}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{font-size:.9em;color:#444;margin-top:.4em}
.note{color:#8a4b00;font-size:.9em} .small{font-size:.85em;color:#555}
code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.85em}
pre{background:#f3f3f3;padding:.5em;overflow-x:auto}
td.hash{word-break:break-all;max-width:16em;font-size:.8em}
.bad{color:#b00020;font-weight:600} .good{color:#1b6e20;font-weight:600}
"""


def _rel(folder: Path, p: Path) -> str:
    return p.relative_to(folder).as_posix()


def _figure_html(folder: Path, fig: Figure) -> str:
    parts = [f"<figure id='{_e(fig.key)}'>"]
    pngs = [p for p in fig.files if p.suffix in (".png", ".gif")]
    if pngs and len(fig.files) <= 2:
        src = _rel(folder, pngs[0])
        parts.append(f"<img src='{_e(src)}' alt='{_e(fig.title)}'>")
    elif fig.files:  # PNG frames: show the first, link the folder's frames
        parts.append(f"<img src='{_e(_rel(folder, fig.files[0]))}' alt='{_e(fig.title)}'>")
        parts.append(
            "<p class='small'>Frames: "
            + " ".join(f"<a href='{_e(_rel(folder, p))}'>{i}</a>" for i, p in enumerate(fig.files))
            + "</p>"
        )
    cap = f"<b>{_e(fig.title)}.</b> {_e(fig.caption)}"
    links = [
        f"<a href='{_e(_rel(folder, p))}'>{_e(p.suffix[1:].upper())}</a>"
        for p in fig.files[:2]
        if p.suffix in (".png", ".svg", ".gif")
    ]
    if links:
        cap += " <span class='small'>[" + " · ".join(links) + "]</span>"
    parts.append(f"<figcaption>{cap}</figcaption>")
    if fig.note:
        parts.append(f"<p class='note'>{_e(fig.note)}</p>")
    parts.append("</figure>")
    return "\n".join(parts)


def render_html(
    folder: Path,
    td: TaskData,
    partner: TaskData | None,
    figs: list[Figure],
    prov: list[dict],
    env: dict,
    extra_files: list[Path],
    study: Study | None = None,
) -> str:
    """The page of ``td`` (experiment B against ``partner``) with ``figs`` drawn in ``folder``,
    the artefacts' provenance ``prov``, the environment ``env``, links to ``extra_files``
    and, with ``study``, experiment A over the batches."""
    by = {f.key: f for f in figs}
    h = _head(td, partner, study is not None)
    h.append("<h2 id='results'>Results (experiment A)</h2>")
    h.append(
        f"<p>Path: {len(td.path.images)} images ("
        + _e(" → ".join(im.name for im in td.path.images))
        + ").</p>"
    )
    h.append(experiment_a(td))
    h.append(metrics_table(td, "metrics"))
    h.append(failures(td))
    if study is not None:
        study_figs = [by[k] for k in ("study-ratios", "study-sweep") if k in by]
        h += section(study, study_figs, lambda f: _figure_html(folder, f))

    h.append("<h2 id='paper'>The paper's figures</h2>")
    h += _figures(folder, by, ("fig3", "fig4", "fig5", "fig6", "fig7"))
    if partner is not None:
        h.append("<h2 id='expb'>Experiment B: rotated intermediate images (Fig. 8)</h2>")
        h.append(experiment_b(td, partner))
        h += _figures(folder, by, ("fig8",))
        h.append(f"<h3>Metrics of task <code>{_e(partner.name)}</code></h3>")
        h.append(metrics_table(partner, "metrics-partner"))
        h.append(failures(partner))
    else:
        h.append(
            "<p class='note'>Fig. 8 needs a task whose path has rotated images (e.g. "
            f"<code>{_e(td.name)}-rotated</code>, made by plan-path with --rotate-image) "
            "and its runs; none was found.</p>"
        )

    h.append("<h2 id='beyond'>Beyond the paper</h2>")
    h += _figures(folder, by, ("traj3d", "visible", "twist", "potential", "anim"))
    h += _what_was_run(folder, td, prov, env, extra_files)
    h.append("</main></body></html>")
    return "\n".join(h)


def _head(td: TaskData, partner: TaskData | None, study: bool) -> list[str]:
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    h = [
        "<!DOCTYPE html>",
        "<html lang='en'><head><meta charset='utf-8'>",
        "<meta name='generator' content='vismem report'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>vismem report — {_e(td.name)}</title><style>{CSS}</style></head><body><main>",
    ]
    h.append(f"<h1>vismem report — task <code>{_e(td.name)}</code></h1>")
    h.append(
        "<p class='small'>Robot motion control from a visual memory (Remazeilles, "
        "Chaumette, Gros, ICRA 2004), reproduced on this workspace's artefacts. Built "
        f"{_e(now)} by vismem {_e(__version__)}.</p>"
    )
    nav = [
        ("results", "Results"),
        ("paper", "Paper figures"),
        ("beyond", "Beyond the paper"),
        ("run", "What was run"),
    ]
    if partner is not None:
        nav.insert(2, ("expb", "Experiment B"))
    if study:
        nav.insert(1, ("study", "Experiment A over the batches"))
    h.append("<nav>" + "".join(f"<a href='#{a}'>{_e(b)}</a>" for a, b in nav) + "</nav>")
    return h


def _figures(folder: Path, by: dict[str, Figure], keys: tuple[str, ...]) -> list[str]:
    return [_figure_html(folder, by[key]) for key in keys if key in by]


def _what_was_run(
    folder: Path, td: TaskData, prov: list[dict], env: dict, extra_files: list[Path]
) -> list[str]:
    h = ["<h2 id='run'>What was run</h2>"]
    h.append(
        "<p class='small'>Commands marked * are reconstructed from the artefacts (they do "
        "not store their command line); CONFIG stands for the config file used, whose "
        "resolved content the artefact stores with its sha256.</p>"
    )
    h.append(
        "<table class='provenance'><thead><tr><th class='text'>artefact</th>"
        "<th class='text'>command</th><th class='text'>config sha256</th>"
        "<th class='text'>created</th><th class='text'>vismem</th></tr></thead><tbody>"
    )
    for row in prov:
        star = " *" if row["reconstructed"] else ""
        err = f"<br><span class='note'>{_e(row['error'])}</span>" if row["error"] else ""
        h.append(
            f"<tr><td class='text'><code>{_e(row['file'])}</code>{err}</td>"
            f"<td class='text'><code>{_e(row['command'])}</code>{star}</td>"
            f"<td class='text hash'><code>{_e(row['config_sha256'])}</code></td>"
            f"<td class='text'>{_e(row['created'])}</td>"
            f"<td class='text'>{_e(row['vismem_version'])}</td></tr>"
        )
    h.append("</tbody></table>")
    h.append("<p>Environment of this report:</p><table class='env'><tbody>")
    for k_, v in env.items():
        h.append(f"<tr><th class='text'>{_e(k_)}</th><td class='text'>{_e(v)}</td></tr>")
    h.append("</tbody></table>")
    machines = {str(r.extra.get("machine")) for r in td.runs.values() if r.extra.get("machine")}
    if machines:
        h.append("<p class='small'>Runs' machine: " + _e("; ".join(sorted(machines))) + "</p>")
    h.append(
        "<p class='small'>Files: "
        + " · ".join(f"<a href='{_e(_rel(folder, p))}'>{_e(p.name)}</a>" for p in extra_files)
        + "</p>"
    )
    return h
