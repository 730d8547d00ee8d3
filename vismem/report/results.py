"""The results as HTML: the metrics table with each baseline's ratio to the proposed method,
the failed runs and where they stopped, experiment A's sentences and experiment B's table,
all read off the runs' summaries. Every text from an artefact is escaped."""

from __future__ import annotations

import html
import json

import numpy as np

from vismem.report.loading import PROPOSED, TaskData, plain_and_rotated
from vismem.report.metrics import METRIC_COLUMNS, RATIO_COLUMNS, comparison_b, fmt, num, ratios
from vismem.run_io import RunRecord


def esc(x) -> str:
    """``x`` as HTML text (attributes' quotes too)."""
    return html.escape(str(x), quote=True)


def metrics_table(td: TaskData, table_id: str) -> str:
    rows = [
        "<table class='metrics' id='"
        + esc(table_id)
        + "'><thead><tr><th class='text'>method</th>"
        + "".join(f"<th>{esc(h)}</th>" for h in METRIC_COLUMNS.values())
        + "</tr></thead><tbody>"
    ]
    for m, r in td.runs.items():
        cls = "proposed" if m == PROPOSED else ("failed" if not r.summary.get("converged") else "")
        cells = [f"<td class='text'>{esc(m)}</td>"]
        for key in METRIC_COLUMNS:
            v = r.summary.get(key)
            text = "text" if key in ("reason", "speed_profile") else ""
            data = "" if num(v) is None else f" data-value='{esc(repr(float(v)))}'"
            if isinstance(v, bool | np.bool_):
                data = f" data-value='{'true' if v else 'false'}'"
            cells.append(f"<td class='{text}' data-key='{esc(key)}'{data}>{esc(fmt(v))}</td>")
        rows.append(f"<tr class='{cls}' data-method='{esc(m)}'>" + "".join(cells) + "</tr>")
    rows.append("</tbody></table>")
    rat = ratios(td.runs)
    if rat:
        rows.append(
            f"<p>Each baseline divided by the proposed method ({esc(PROPOSED)}); above 1 means "
            "the baseline needed more.</p><table class='ratios' id='"
            + esc(table_id + "-ratios")
            + "'><thead><tr><th class='text'>baseline / proposed</th>"
            + "".join(f"<th>{esc(METRIC_COLUMNS[c])}</th>" for c in RATIO_COLUMNS)
            + "</tr></thead><tbody>"
        )
        for m, row in rat.items():
            failed = not td.runs[m].summary.get("converged")
            cells = [
                f"<td class='text'>{esc(m)}"
                + (" (failed: stopped early)" if failed else "")
                + "</td>"
            ]
            for c in RATIO_COLUMNS:
                v = row[c]
                data = "" if v is None else f" data-value='{esc(repr(v))}'"
                cells.append(f"<td data-key='{esc(c)}'{data}>{esc(fmt(v))}</td>")
            rows.append(
                f"<tr class='{'failed' if failed else ''}' data-method='{esc(m)}'>"
                + "".join(cells)
                + "</tr>"
            )
        rows.append("</tbody></table>")
    return "\n".join(rows)


def _where_stopped(r: RunRecord) -> str:
    s = r.steps
    T = int(r.summary.get("steps") or (len(s["t_s"]) if "t_s" in s else 0))
    parts = [f"after {T} steps"]
    if "t_s" in s and len(s["t_s"]):
        parts.append(f"t = {float(s['t_s'][-1]):.2f} s")
    if "phase" in s and len(s["phase"]):
        parts.append(
            "in the final 2.5D law" if int(s["phase"][-1]) == 1 else "in the potential phase"
        )
    if "i_star" in s and len(s["i_star"]) and int(s["i_star"][-1]) >= 0:
        parts.append(f"i* = {int(s['i_star'][-1])}")
    if "visible_selected" in s and len(s["visible_selected"]):
        parts.append(f"{int(s['visible_selected'][-1])} visible points of the selected set")
    if "pp_in_psi0" in s and len(s["pp_in_psi0"]):
        u, v = s["pp_in_psi0"][-1]
        if np.isfinite(u) and np.isfinite(v):
            parts.append(f"principal point at ({u:.0f}, {v:.0f}) px in ψ0")
    if r.w_T_c is not None and len(r.w_T_c):
        x, y, z = r.w_T_c[-1][:3, 3]
        parts.append(f"camera at ({x:.3f}, {y:.3f}, {z:.3f}) m (ground truth)")
    return ", ".join(parts)


def failures(td: TaskData) -> str:
    items = []
    for m, r in td.runs.items():
        if not r.summary.get("converged", False):
            items.append(
                f"<li><b>{esc(m)}</b> did not converge: <i>{esc(r.summary.get('reason', ''))}"
                f"</i>. It stopped {esc(_where_stopped(r))}.</li>"
            )
    if not items:
        return "<p>Every run converged.</p>"
    return (
        "<p>Failed runs are results: they are in the table and the figures, marked ✗ "
        "where they stopped.</p><ul>" + "".join(items) + "</ul>"
    )


def experiment_a(td: TaskData) -> str:
    """Plain sentences of experiment A, read off the summaries."""
    runs = td.runs
    if PROPOSED not in runs:
        return ""
    p = runs[PROPOSED].summary
    out = []
    n = fmt(p.get("steps"))
    conv = (
        f"converged in {n} steps"
        if p.get("converged")
        else f"did not converge: it stopped after {n} steps ({p.get('reason', '')})"
    )
    out.append(
        f"The proposed method {conv}, final error "
        f"{fmt(p.get('final_error_mm'))} mm / {fmt(p.get('final_error_deg'))}°."
    )
    pp0, L0 = num(p.get("pp_path_length_px")), num(p.get("path_length_m"))

    def cmp(a, b):
        return "shorter than" if a < b else "longer than" if a > b else "as long as"

    for m, r in runs.items():
        if m == PROPOSED:
            continue
        s = r.summary
        pp1, L1 = num(s.get("pp_path_length_px")), num(s.get("path_length_m"))
        bits = []
        if pp0 is not None and pp1 is not None:
            bits.append(
                f"the proposed principal-point path in ψ0 is {cmp(pp0, pp1)} {m}'s "
                f"({fmt(pp0)} px against {fmt(pp1)} px)"
            )
        if L0 is not None and L1 is not None:
            bit = f"its 3D camera path is {cmp(L0, L1)} {m}'s ({fmt(L0)} m against {fmt(L1)} m)"
            if L0 > L1 and pp0 is not None and pp1 is not None and pp0 < pp1:
                bit += ": the potential lengthens the 3D path while it shortens the projected one"
            bits.append(bit)
        if not s.get("converged"):
            out.append(
                f"{m} failed ({s.get('reason', '')}), so its lengths only cover the way to "
                "where it stopped" + (": " + "; ".join(bits) if bits else "") + "."
            )
        elif bits:
            out.append(f"Against {m}: " + "; ".join(bits) + ".")
    return "<p>" + esc(" ".join(out)) + "</p>"


def experiment_b(td: TaskData, partner: TaskData) -> str:
    comp = comparison_b(td, partner)
    if not comp:
        return "<p class='note'>No method was run on both tasks.</p>"
    plain, rot = plain_and_rotated(td, partner)
    head = [
        "method",
        "converged (plain / rotated)",
        "rotation traversed (°)",
        "3D path (m)",
        "principal point path in ψ0 (px)",
        "mean distance between the 3D trajectories (mm)",
        "… in % of the plain 3D path",
    ]
    rows = [
        "<table class='expb' id='expb'><thead><tr>"
        + "".join(
            f"<th class='text'>{esc(h)}</th>" if i == 0 else f"<th>{esc(h)}</th>"
            for i, h in enumerate(head)
        )
        + "</tr></thead><tbody>"
    ]
    for m, c in comp.items():

        def pair(key, c=c):
            a, b = c[key]
            return f"{fmt(a)} / {fmt(b)}"

        rows.append(
            f"<tr data-method='{esc(m)}'><td class='text'>{esc(m)}</td><td>{esc(pair('converged'))}"
            f"</td><td>{esc(pair('rotation_deg'))}</td><td>{esc(pair('path_length_m'))}</td>"
            f"<td>{esc(pair('pp_path_length_px'))}</td><td>{esc(fmt(c['mean_distance_mm']))}</td>"
            f"<td>{esc(fmt(c['mean_distance_pct']))}</td></tr>"
        )
    rows.append("</tbody></table>")
    text = (
        f"<p>Task <code>{esc(plain.name)}</code> against <code>{esc(rot.name)}</code> "
        f"(rotations {esc(json.dumps(rot.rotations))}). Expected, as in the paper: the "
        "proposed trajectory stays nearly the same (mean distance ≤ 1 % of the path "
        "length), while the baselines make the useless rotations.</p>"
    )
    if PROPOSED in comp and comp[PROPOSED]["mean_distance_pct"] is not None:
        pct = comp[PROPOSED]["mean_distance_pct"]
        ok = pct <= 1.0
        text += (
            f"<p>Measured for the proposed method: <span class='{'good' if ok else 'bad'}'>"
            f"{esc(fmt(pct))} %</span> ({'within' if ok else 'outside'} the 1 % bound).</p>"
        )
    return text + "\n".join(rows)
