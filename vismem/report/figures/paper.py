"""The paper's figures, drawn from plain arrays: Fig. 3 (the potential), Fig. 4 (the path),
Fig. 5 (points and borders in ψ0), Fig. 6–7 (principal-point trajectories) and Fig. 8 (with
and without the rotated images). Each writes its PNG (``out``) and returns the written paths."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from vismem.report.figures.style import (
    MARKERS,
    closed,
    end_marker,
    image_axes,
    image_label,
    plt,
    save,
    style,
)


def fig3_potential(
    out: Path,
    *,
    k: float,
    t: float,
    C_free: tuple[float, float, float, float],
    size: tuple[int, int],
    grid: int = 61,
) -> list[Path]:
    """The potential V of one point over the image plane, and g(x) (paper Fig. 3).

    ``C_free = (u_m, u_M, v_m, v_M)`` in pixels, ``size = (width, height)``.
    V is evaluated with the controller's own :func:`vismem.control.visibility_potential`.
    """
    from vismem.control import g, visibility_potential

    w, h = size
    u_m, u_M, v_m, v_M = C_free
    pad_u, pad_v = 0.15 * w, 0.15 * h
    us = np.linspace(-pad_u, w - 1 + pad_u, grid)
    vs = np.linspace(-pad_v, h - 1 + pad_v, int(grid * h / w) + 1)
    U, Vg = np.meshgrid(us, vs)
    V = np.array(
        [
            visibility_potential(np.array([[u, v]]), C_free, k, t)[0]
            for u, v in zip(U.ravel(), Vg.ravel(), strict=True)
        ]
    ).reshape(U.shape)
    fig = plt.figure(figsize=(13, 4.2))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot_surface(U, Vg, V, cmap="viridis", linewidth=0, antialiased=False, rstride=1, cstride=1)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_zlabel("V")
    ax.invert_yaxis()
    ax.set_title("V for a single point")
    ax2 = fig.add_subplot(1, 3, 2)
    cs = ax2.contourf(U, Vg, V, levels=20, cmap="viridis")
    fig.colorbar(cs, ax=ax2, shrink=0.8)
    ax2.plot(
        *closed([[u_m, v_m], [u_M, v_m], [u_M, v_M], [u_m, v_M]]).T, "w--", lw=1.2, label="C_free"
    )
    ax2.plot(
        *closed([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]).T,
        "k-",
        lw=1.2,
        label="image border",
    )
    ax2.set_aspect("equal")
    ax2.invert_yaxis()
    ax2.set_xlabel("u (px)")
    ax2.set_ylabel("v (px)")
    ax2.legend(loc="lower right", fontsize=7)
    ax2.set_title("V over the image plane")
    ax3 = fig.add_subplot(1, 3, 3)
    x = np.linspace(-max(pad_u, 60), max(pad_u, 60), 400)
    ax3.plot(x, g(x, k, t), color="tab:red", label=f"g(x), k={k:g}, t={t:g}")
    ax3.plot(x, np.maximum(x, 0), color="0.6", ls=":", label="max(x, 0)")
    ax3.axvline(0, color="0.8", lw=0.8)
    ax3.set_xlabel("x (px beyond the C_free border)")
    ax3.set_ylabel("g(x)")
    ax3.legend(fontsize=8)
    ax3.set_title("g(x) = x (atan(kπx)/π + t)")
    fig.tight_layout()
    return save(fig, out, svg=False)


def fig4_path(
    out: Path,
    images: Sequence[np.ndarray],
    names: Sequence[str],
    *,
    notes: Mapping[int, str] | None = None,
    thumb_width: int = 200,
) -> list[Path]:
    """The path's images as thumbnails labelled a, b, c, … with their names (paper Fig. 4)."""
    import cv2

    notes = notes or {}
    n = len(images)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.3 * rows), squeeze=False)
    for i, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if i >= n:
            continue
        img = np.asarray(images[i])
        scale = thumb_width / img.shape[1]
        if scale < 1:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        title = f"{image_label(i)}: {names[i]}"
        if i in notes:
            title += f"\n{notes[i]}"
        ax.set_title(title, fontsize=8)
    fig.tight_layout()
    return save(fig, out, svg=False)


def fig5_points(
    out: Path,
    points_uv: np.ndarray,
    points_image: np.ndarray,
    borders_uv: np.ndarray,
    *,
    names: Sequence[str] | None = None,
) -> list[Path]:
    """Every point of every path image and every image border, projected onto ψ0 (Fig. 5)."""
    n = len(borders_uv)
    cmap = plt.get_cmap("tab10" if n <= 10 else "viridis")
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for k in range(n):
        colour = cmap(k % 10) if n <= 10 else cmap(k / max(n - 1, 1))
        sel = np.asarray(points_image) == k
        label = image_label(k) + (f": {names[k]}" if names else "")
        if sel.any():
            p = np.asarray(points_uv)[sel]
            # a point shared by consecutive images appears once per image: hollow markers
            # of different shapes keep both visible
            ax.scatter(
                p[:, 0],
                p[:, 1],
                s=16,
                marker=MARKERS[k % len(MARKERS)],
                facecolors="none",
                edgecolors=[colour],
                linewidths=0.8,
                label=label,
                zorder=3,
            )
        c = closed(borders_uv[k])
        ax.plot(c[:, 0], c[:, 1], color=colour, lw=0.9, zorder=2)
    image_axes(ax, None, borders_uv[0])
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), markerscale=2)
    ax.set_title("Points and image borders projected onto the first image plane ψ0")
    fig.tight_layout()
    return save(fig, out, svg=True)


def pp_trajectories(
    out: Path,
    trajectories: Mapping[str, np.ndarray],
    borders_uv: np.ndarray,
    *,
    title: str,
    path_centres_uv: np.ndarray | None = None,
    stopped: Mapping[str, str] | None = None,
) -> list[Path]:
    """Principal-point trajectories (T, 2) in ψ0 pixels over the path's borders (Fig. 6, 7).

    ``path_centres_uv``: the path images' principal points in ψ0 (labelled a, b, …).
    ``stopped``: method → reason, for runs that did not converge (their end is marked ✗).
    """
    stopped = stopped or {}
    fig, ax = plt.subplots(figsize=(8, 5.5))
    image_axes(ax, borders_uv, borders_uv[0] if len(borders_uv) else None)
    if path_centres_uv is not None:
        pc = np.asarray(path_centres_uv)
        ax.scatter(
            pc[:, 0],
            pc[:, 1],
            marker="s",
            s=18,
            color="0.35",
            zorder=3,
            label="path images' principal points",
        )
        for i, (u, v) in enumerate(pc):
            ax.annotate(
                image_label(i),
                (u, v),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=8,
                color="0.25",
            )
    for method, pp in trajectories.items():
        pp = np.asarray(pp, float).reshape(-1, 2)
        if not len(pp):
            continue
        colour, label = style(method)
        if method in stopped:
            label += " — failed"
        ax.plot(pp[:, 0], pp[:, 1], color=colour, lw=1.6, label=label, zorder=4)
        ok = np.flatnonzero(np.isfinite(pp).all(axis=1))
        if len(ok):
            ax.plot(*pp[ok[0]], "o", color=colour, ms=5, zorder=5)
            end_marker(ax, pp[ok[-1]], method in stopped, colour, zorder=5)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title)
    fig.tight_layout()
    return save(fig, out, svg=True)


def fig8_rotated(
    out: Path,
    runs: Mapping[str, Mapping[str, np.ndarray | None]],
    borders_uv: np.ndarray,
    *,
    captions: Mapping[str, str] | None = None,
    labels: tuple[str, str] = ("path of Fig. 4", "rotated images"),
) -> list[Path]:
    """Per method (one column each): trajectories with and without the rotated images (Fig. 8).

    ``runs[method]`` holds, for the plain run and the rotated one (suffix ``_rotated``):
    ``pp`` ((T, 2) principal point in ψ0), optionally ``xyz`` ((T, 3) ground-truth camera
    centres) and ``rot_t``, ``rot_deg`` ((T,) time and rotation traversed so far). Rows:
    the principal point in ψ0; the camera centre seen from above; the rotation over time
    (which shows the useless rotations of the baselines).
    """
    captions = captions or {}
    methods = list(runs)
    panels = [("pp", "image")]
    if any(runs[m].get("xyz") is not None for m in methods):
        panels.append(("xyz", "world"))
    if any(runs[m].get("rot_deg") is not None for m in methods):
        panels.append(("rot_deg", "rotation"))
    heights = [4.0 if kind != "rotation" else 2.6 for _, kind in panels]
    fig, axes = plt.subplots(
        len(panels),
        len(methods),
        figsize=(4.8 * len(methods), sum(heights)),
        squeeze=False,
        gridspec_kw={"height_ratios": heights},
    )
    for j, m in enumerate(methods):
        colour, name = style(m)
        for r, (key, kind) in enumerate(panels):
            ax = axes[r, j]
            if kind == "image":
                image_axes(ax, borders_uv, borders_uv[0])
            for suffix, ls, what in (("", "-", labels[0]), ("_rotated", "--", labels[1])):
                y = runs[m].get(key + suffix)
                if y is None or not len(y):
                    continue
                y = np.asarray(y, float)
                c = colour if ls == "-" else "k"
                if kind == "rotation":
                    t = runs[m].get("rot_t" + suffix)
                    t = np.arange(len(y)) if t is None or len(t) != len(y) else np.asarray(t)
                    ax.plot(t, y, ls, color=c, lw=1.4, label=what)
                else:
                    ax.plot(y[:, 0], y[:, 1], ls, color=c, lw=1.4, label=what)
            if kind == "image":
                ax.set_title(f"{name}\n{captions.get(m, '')}", fontsize=8)
            elif kind == "world":
                ax.set_aspect("equal")
                ax.set_xlabel("world x (m)")
                ax.set_ylabel("world y (m)")
                ax.set_title("camera centre seen from above (ground truth)", fontsize=8)
            else:
                ax.set_xlabel("time (s)")
                ax.set_ylabel("rotation (°)")
                ax.set_title("rotation traversed so far", fontsize=8)
            if ax.lines:
                ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, out, svg=True)
