"""The report's figures assembled from a task's artefacts, in page order: the paper's
Fig. 3–8 here, the ones beyond the paper in :mod:`~vismem.report.figures.build_beyond`. Each
is drawn by the plotting modules of this package into the report folder and returned with its
title, caption and notes."""

from __future__ import annotations

import time
from pathlib import Path

from vismem.log import logger
from vismem.report.figures import build_beyond, paper
from vismem.report.figures.figure import Drawing, Figure
from vismem.report.figures.style import image_label
from vismem.report.loading import METHODS, PROPOSED, TaskData, plain_and_rotated
from vismem.report.metrics import comparison_b, fmt, rotation_over_time


def build_figures(folder: Path, td: TaskData, partner: TaskData | None, base) -> list[Figure]:
    """Draw every figure of ``td`` (Fig. 8 against ``partner``, the 3D plot and the animation
    over ``base``'s scene when it has one) into ``folder``; return them in page order."""
    d = Drawing.of(folder, td)
    t0 = time.perf_counter()
    figs = [_fig3(d), _fig4(d), _fig5(d), _fig6(d), _fig7(d)]
    if partner is not None:
        figs.append(_fig8(d, partner))
    logger.debug("paper figures: %.2f s", time.perf_counter() - t0)
    return figs + build_beyond.figures(d, base)


def _fig3(d: Drawing) -> Figure:
    k, t, C = d.k, d.t, d.C_free
    return Figure(
        "fig3",
        "Fig. 3 — the visibility potential for a single point",
        f"V = Σ g(u−u_M) + g(v−v_M) + g(u_m−u) + g(v_m−v), g(x) = x (atan(kπx)/π + t), for one "
        f"point over the image plane; k = {k:g}, t = {t:g}, C_free = [{C[0]:g}, "
        f"{C[1]:g}] × [{C[2]:g}, {C[3]:g}] px ({d.params_source}). V is flat inside C_free "
        "and grows about linearly outside it.",
        paper.fig3_potential(d.out("fig3"), k=k, t=t, C_free=C, size=d.size),
    )


def _fig4(d: Drawing) -> Figure:
    path = d.td.path
    names = [im.name for im in path.images]
    notes = {int(i): f"rotated {float(a):g}°" for i, a in d.td.rotations.items()}
    return Figure(
        "fig4",
        "Fig. 4 — the image path",
        f"The {len(names)} images ψ0 … ψ{path.N} of the path extracted by plan-path, labelled "
        "a, b, c, … (ψ0 = initial view, last = desired view).",
        paper.fig4_path(d.out("fig4"), [im.image for im in path.images], names, notes=notes),
    )


def _fig5(d: Drawing) -> Figure:
    fig5 = d.td.fig5
    return Figure(
        "fig5",
        "Fig. 5 — points and image borders projected onto ψ0",
        f"All {len(fig5['points_uv_in_psi0'])} points of all path images and every image "
        "border, predicted into the first image plane by the path's composed homographies "
        "(0_H_k, paper eq. 2); ψ0's own frame in black. Most points are not visible in ψ0.",
        paper.fig5_points(
            d.out("fig5"),
            fig5["points_uv_in_psi0"],
            fig5["points_image"],
            d.borders,
            names=[im.name for im in d.td.path.images],
        ),
    )


def _fig6(d: Drawing) -> Figure:
    proposed = d.td.runs[PROPOSED]
    pp = proposed.steps.get("pp_in_psi0")
    if pp is None:
        return Figure(
            "fig6",
            "Fig. 6 — principal point trajectory",
            "",
            [],
            note="The proposed run has no pp_in_psi0 record.",
        )
    return Figure(
        "fig6",
        "Fig. 6 — principal point trajectory of the proposed method",
        "The principal point of the current image ψt projected onto ψ0 through the "
        "homographies the controller estimated (from images alone), over the path images' "
        "borders; squares: the path images' principal points. "
        f"Length {fmt(proposed.summary.get('pp_path_length_px'))} px.",
        paper.pp_trajectories(
            d.out("fig6"),
            {PROPOSED: pp},
            d.borders,
            title="Principal point trajectory projected onto ψ0",
            path_centres_uv=d.centres,
            stopped=d.stopped,
        ),
    )


def _fig7(d: Drawing) -> Figure:
    runs = d.td.runs
    trajs = {m: r.steps["pp_in_psi0"] for m, r in runs.items() if "pp_in_psi0" in r.steps}
    missing = [m for m in METHODS if m not in runs]
    return Figure(
        "fig7",
        "Fig. 7 — the three methods compared",
        "Principal point trajectories in ψ0 of the methods that were run; ✗ marks where a "
        "failed run stopped." + (f" Not run: {', '.join(missing)}." if missing else ""),
        paper.pp_trajectories(
            d.out("fig7"),
            trajs,
            d.borders,
            title="2D trajectories for the path of Fig. 4",
            path_centres_uv=d.centres,
            stopped=d.stopped,
        ),
    )


def _fig8(d: Drawing, partner: TaskData) -> Figure:
    plain, rot = plain_and_rotated(d.td, partner)
    comp = comparison_b(d.td, partner)
    data, captions = {}, {}
    for m in comp:
        a, b = plain.runs[m], rot.runs[m]
        data[m] = {}
        for suffix, r in (("", a), ("_rotated", b)):
            data[m]["pp" + suffix] = r.steps.get("pp_in_psi0")
            data[m]["xyz" + suffix] = None if r.w_T_c is None else r.w_T_c[:, :3, 3]
            data[m]["rot_t" + suffix], data[m]["rot_deg" + suffix] = rotation_over_time(r)
        c = comp[m]
        caption = f"rotation {fmt(c['rotation_deg'][0])}° → {fmt(c['rotation_deg'][1])}°"
        if c["mean_distance_mm"] is not None:
            caption += (
                f", mean distance {fmt(c['mean_distance_mm'])} mm "
                f"({fmt(c['mean_distance_pct'])} % of the path)"
            )
        failed = [w for w, r in (("plain", a), ("rotated", b)) if not r.summary.get("converged")]
        if failed:
            caption += f"\n{' and '.join(failed)} run failed"
        captions[m] = caption
    rot_txt = ", ".join(
        f"{image_label(int(i))} by {float(a):g}°"
        for i, a in sorted(rot.rotations.items(), key=lambda kv: int(kv[0]))
    )
    files = (
        paper.fig8_rotated(
            d.out("fig8"),
            data,
            d.borders,
            captions=captions,
            labels=(f"{plain.name}", f"{rot.name} ({rot_txt})"),
        )
        if data
        else []
    )
    return Figure(
        "fig8",
        "Fig. 8 — trajectories with and without the rotated images",
        f"Task {plain.name} (solid) against task {rot.name} (dashed), whose path images "
        f"{rot_txt or '(none)'} are rotated about their optical axis. Mean distance: symmetric "
        "mean of the distances from each camera position of one run to the other run's "
        "trajectory (ground truth).",
        files,
        note="" if data else "No method was run on both tasks.",
    )
