"""Figures of a floor robot's runs (docs/mobile.md): the trajectory on the floor and the
wheel commands over time. Plain arrays in, PNG (and SVG) out, as the report's other figures.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from vismem.report.figures.series import _time
from vismem.report.figures.style import closed, end_marker, plt, save, style


def floor_trajectories(
    out: Path,
    *,
    photos: Sequence[np.ndarray],
    runs: Mapping[str, Mapping[str, np.ndarray]],
    path_centres: np.ndarray | None = None,
    route: np.ndarray | None = None,
    stopped: Mapping[str, bool] | None = None,
) -> list[Path]:
    """The floor seen from above: the photos, the optical centres of the path images, an
    optional taught route, and per method the camera's and the axle centre's tracks.

    ``runs[method]`` holds ``camera_xy`` (T, 2) and ``axle_xy`` (T, 2) and ``heading`` (T,)
    (ground truth); the start and the end get an arrow along the heading.
    """
    fig, ax = plt.subplots(figsize=(8, 6.5))
    for i, P in enumerate(photos):
        c = closed(P)
        ax.fill(c[:, 0], c[:, 1], color="0.85", zorder=0, label="photos" if i == 0 else None)
    if route is not None:
        R = np.asarray(route, float)
        ax.plot(R[:, 0], R[:, 1], color="0.4", lw=3, alpha=0.5, zorder=1, label="taught route")
    if path_centres is not None and len(path_centres):
        C = np.asarray(path_centres, float)
        ax.plot(C[:, 0], C[:, 1], "k:", marker="o", ms=4, lw=0.8, zorder=2,
                label="path images (camera centres)")  # fmt: skip
    for z, (m, s) in enumerate(runs.items()):
        colour, label = style(m)
        cam, axle = np.asarray(s["camera_xy"], float), np.asarray(s["axle_xy"], float)
        ax.plot(cam[:, 0], cam[:, 1], color=colour, lw=1.6, zorder=3 + z, label=f"{label}: camera")
        ax.plot(axle[:, 0], axle[:, 1], color=colour, lw=0.9, ls="--", zorder=3 + z,
                label=f"{label}: axle centre")  # fmt: skip
        th = np.asarray(s["heading"], float)
        for k in (0, len(th) - 1):
            ax.arrow(axle[k, 0], axle[k, 1], 0.04 * np.cos(th[k]), 0.04 * np.sin(th[k]),
                     width=0.003, color=colour, zorder=10)  # fmt: skip
        end_marker(ax, cam[-1], bool((stopped or {}).get(m, False)), colour, 11)
    ax.set_aspect("equal")
    ax.set_xlabel("floor x (m)")
    ax.set_ylabel("floor y (m)")
    ax.set_title("the robot on the floor (arrows: heading at the start and the end)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save(fig, out, svg=True)


def wheel_commands(
    out: Path,
    runs: Mapping[str, Mapping[str, np.ndarray]],
    *,
    limits: tuple[float, float] | None = None,
) -> list[Path]:
    """The realised commands v (m/s) and ω (°/s) over time, one curve a method; ``limits``
    (v_max, ω_max in rad/s) drawn as dotted lines. The final phase starts at the dashed line."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for m, s in runs.items():
        if s.get("command") is None:
            continue
        colour, label = style(m)
        t, tlabel = _time(s)
        U = np.asarray(s["command"], float)
        ax1.plot(t, U[:, 0], color=colour, lw=1.2, label=label)
        ax2.plot(t, np.degrees(U[:, 1]), color=colour, lw=1.2, label=label)
        phase = s.get("phase")
        if phase is not None and np.any(np.asarray(phase) == 1):
            k = int(np.argmax(np.asarray(phase) == 1))
            for ax in (ax1, ax2):
                ax.axvline(t[k], color=colour, ls="--", lw=0.8)
        ax2.set_xlabel(tlabel)
    if limits is not None:
        for ax, lim in ((ax1, limits[0]), (ax2, np.degrees(limits[1]))):
            for sgn in (-1, 1):
                ax.axhline(sgn * lim, color="k", ls=":", lw=0.8)
    ax1.set_ylabel("v (m/s)")
    ax1.set_title("forward speed of the axle centre (dotted: limits; dashed: posture law)")
    ax2.set_ylabel("ω (°/s)")
    ax2.set_title("turn rate")
    for ax in (ax1, ax2):
        ax.axhline(0, color="0.8", lw=0.6)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, out, svg=True)
