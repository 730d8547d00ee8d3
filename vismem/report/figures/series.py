"""The figures beyond the paper, drawn from plain arrays: the 3D trajectories over the scene,
visible points and i* over time, the commanded twist and the potential. Each writes its PNG
(``out``) and returns the written paths."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from vismem.report.figures.style import end_marker, image_label, plt, save, style


def traj3d(
    out: Path,
    trajectories: Mapping[str, np.ndarray],
    *,
    texture: np.ndarray | None = None,
    extent: tuple[float, float, float, float] | None = None,
    path_xyz: np.ndarray | None = None,
    stopped: Sequence[str] = (),
    texture_cells: int = 90,
) -> list[Path]:
    """3D camera trajectories (T, 3) over the scene plane, and the same seen from above.

    ``texture`` (grey, row 0 at world y_max) covers ``extent = (x_min, y_min, x_max,
    y_max)`` in metres on the plane z = 0; it is drawn under the curves.
    """
    import cv2

    fig = plt.figure(figsize=(13, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    if texture is not None and extent is not None:
        x0, y0, x1, y1 = extent
        h, w = texture.shape[:2]
        nx = texture_cells
        ny = max(2, int(round(nx * h / w)))
        small = cv2.resize(texture, (nx, ny), interpolation=cv2.INTER_AREA).astype(float) / 255
        X, Y = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y1, y0, ny))
        colours = plt.get_cmap("gray")(small)
        ax.plot_surface(
            X,
            Y,
            np.zeros_like(X),
            facecolors=colours,
            rstride=1,
            cstride=1,
            shade=False,
            linewidth=0,
            antialiased=False,
        )
        ax2.imshow(
            texture,
            cmap="gray",
            vmin=0,
            vmax=255,
            extent=(x0, x1, y0, y1),
            origin="upper",
            interpolation="bilinear",
        )
    if path_xyz is not None:
        p = np.asarray(path_xyz, float)
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], marker="s", color="0.3", s=14)
        ax2.scatter(
            p[:, 0], p[:, 1], marker="s", color="0.2", s=14, zorder=4, label="path images' cameras"
        )
        for i, q in enumerate(p):
            ax.text(q[0], q[1], q[2] + 0.01, image_label(i), fontsize=8)
            ax2.annotate(
                image_label(i),
                q[:2],
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=8,
                color="yellow",
            )
    for m, xyz in trajectories.items():
        xyz = np.asarray(xyz, float)
        if not len(xyz):
            continue
        colour, label = style(m)
        if m in stopped:
            label += " — failed"
        ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], color=colour, lw=1.6, label=label)
        ax2.plot(xyz[:, 0], xyz[:, 1], color=colour, lw=1.6, label=label, zorder=5)
        end_marker(ax2, xyz[-1, :2], m in stopped, colour, zorder=6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_zlim(0, None)
    ax.set_title("camera trajectories over the scene (ground truth)")
    ax.legend(fontsize=7, loc="upper left")
    ax2.set_aspect("equal")
    ax2.set_xlabel("world x (m)")
    ax2.set_ylabel("world y (m)")
    ax2.set_title("seen from above")
    ax2.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save(fig, out, svg=False)


def _time(series: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str]:
    t = series.get("t_s")
    n = next((len(v) for v in series.values() if v is not None), 0)
    if t is None or len(t) != n:
        return np.arange(n), "step"
    return np.asarray(t, float), "time (s)"


def _final_phase_start(series: Mapping[str, np.ndarray]) -> int | None:
    phase = series.get("phase")
    if phase is None:
        return None
    idx = np.flatnonzero(np.asarray(phase) == 1)
    return int(idx[0]) if len(idx) else None


def visible_istar(
    out: Path, runs: Mapping[str, Mapping[str, np.ndarray]], *, N_M: int | None = None
) -> list[Path]:
    """Visible points of the selected set M_{i*} (and tracked points) and i* over time.

    ``runs[method]`` may hold ``t_s``, ``visible_selected``, ``n_tracked``, ``n_attracted``,
    ``i_star``, ``phase``; missing ones are skipped. The final phase starts at the dotted line.
    """
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for m, s in runs.items():
        colour, label = style(m)
        t, tlabel = _time(s)
        if s.get("visible_selected") is not None:
            ax1.plot(
                t, s["visible_selected"], color=colour, lw=1.4, label=f"{label}: |M_i* visible|"
            )
        if s.get("n_tracked") is not None:
            ax1.plot(t, s["n_tracked"], color=colour, lw=0.8, ls=":", label=f"{label}: tracked")
        if s.get("n_attracted") is not None:
            ax1.plot(t, s["n_attracted"], color=colour, lw=0.8, ls="--",
                     label=f"{label}: attracted")  # fmt: skip
        if s.get("i_star") is not None:
            # the potential's i*, or a baseline's segment i (its own record: i* is -1)
            sel = np.asarray(s["i_star"])
            if s.get("segment") is not None:
                sel = np.where(np.asarray(s["segment"]) >= 0, s["segment"], sel)
            ax2.step(t, sel, where="post", color=colour, lw=1.4, label=label)
        k = _final_phase_start(s)
        if k is not None:
            for ax in (ax1, ax2):
                ax.axvline(t[k], color=colour, ls="--", lw=0.8)
    if N_M is not None:
        ax1.axhline(N_M, color="k", lw=0.8, ls="-.", label=f"N_M = {N_M}")
    ax1.set_ylabel("points")
    ax1.legend(fontsize=7, ncol=2, loc="best")
    ax1.set_title("visible points (dashed vertical: switch to the final 2.5D law)")
    ax2.set_ylabel("i* or segment i (−1: final law)")
    ax2.set_xlabel(tlabel if runs else "step")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, out, svg=False)


def twist_plot(out: Path, runs: Mapping[str, Mapping[str, np.ndarray]]) -> list[Path]:
    """Commanded camera twist (v in m/s, ω in rad/s, camera frame) over time, one row a method."""
    names = [m for m in runs if runs[m].get("twist") is not None]
    fig, axes = plt.subplots(
        max(len(names), 1), 2, figsize=(11, 2.6 * max(len(names), 1)), squeeze=False, sharex="row"
    )
    comps = ("x", "y", "z")
    for r, m in enumerate(names):
        s = runs[m]
        t, tlabel = _time(s)
        tw = np.asarray(s["twist"], float)
        _, label = style(m)
        for c in range(3):
            axes[r, 0].plot(t, tw[:, c], lw=1.0, label=f"v{comps[c]}")
            axes[r, 1].plot(t, tw[:, 3 + c], lw=1.0, label=f"ω{comps[c]}")
        axes[r, 0].set_ylabel(f"{label}\nv (m/s)", fontsize=8)
        axes[r, 1].set_ylabel("ω (rad/s)")
        for ax in axes[r]:
            ax.axhline(0, color="0.8", lw=0.6)
            ax.legend(fontsize=7, ncol=3)
            ax.set_xlabel(tlabel)
    axes[0, 0].set_title("translation velocity (camera frame)")
    axes[0, 1].set_title("rotation velocity (camera frame)")
    fig.tight_layout()
    return save(fig, out, svg=False)


def potential_plot(out: Path, runs: Mapping[str, Mapping[str, np.ndarray]]) -> list[Path]:
    """The visibility potential V and the final law's error |X_t| over time."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for m, s in runs.items():
        colour, label = style(m)
        t, tlabel = _time(s)
        if s.get("potential") is not None:
            ax1.plot(t, s["potential"], color=colour, lw=1.3, label=label)
        if s.get("final_error") is not None:
            fe = np.asarray(s["final_error"], float)
            if np.isfinite(fe).any():
                ax2.plot(t, fe, color=colour, lw=1.3, label=label)
        ax2.set_xlabel(tlabel)
    ax1.set_yscale("symlog", linthresh=1.0)
    ax1.set_ylabel("V (px)")
    ax1.set_title("visibility potential V (paper eq. 6)")
    ax1.legend(fontsize=7)
    ax2.set_yscale("log")
    ax2.set_ylabel("|X_t|")
    ax2.set_title("error of the final 2.5D law (t/d and θu stacked)")
    if ax2.lines:
        ax2.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, out, svg=False)
