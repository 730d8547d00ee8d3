"""The report's figures (paper Fig. 3–8 and the ones beyond the paper), with matplotlib (Agg).

Each function takes plain arrays and an output path ``out`` (the PNG), draws one
figure, writes it (and an SVG beside it where that is cheap: line plots, not
images or surfaces) and returns the written paths. Nothing here reads an
artefact or computes a result of the method: :mod:`vismem.stages.report` reads
the artefacts and hands the arrays over.

Image-plane plots use pixel coordinates with v growing downwards, as in the
images themselves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: method → (colour, legend label); other methods get the next colours of the cycle
METHOD_STYLE: dict[str, tuple[str, str]] = {
    "potential": ("tab:red", "potential (proposed)"),
    "ibvs-sequential": ("tab:blue", "ibvs-sequential [18]"),
    "ibvs-switching": ("tab:green", "ibvs-switching"),
}
_EXTRA_COLOURS = ["tab:purple", "tab:orange", "tab:brown", "tab:pink", "tab:olive"]
DPI = 100
_MARKERS = ("o", "s", "^", "D", "v", "P", "<", ">", "h", "*")


def style(method: str) -> tuple[str, str]:
    """(colour, label) of a method."""
    if method in METHOD_STYLE:
        return METHOD_STYLE[method]
    return _EXTRA_COLOURS[hash(method) % len(_EXTRA_COLOURS)], method


def image_label(i: int) -> str:
    """The paper's image labels: a, b, c, …, z, aa, ab, …"""
    s = ""
    i += 1
    while i > 0:
        i, r = divmod(i - 1, 26)
        s = chr(ord("a") + r) + s
    return s


def _save(fig, out: Path, svg: bool) -> list[Path]:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    written = [out]
    if svg:
        fig.savefig(out.with_suffix(".svg"))
        written.append(out.with_suffix(".svg"))
    plt.close(fig)
    return written


def _closed(poly: np.ndarray) -> np.ndarray:
    poly = np.asarray(poly, float).reshape(-1, 2)
    return np.vstack([poly, poly[:1]])


def _end_marker(ax, xy, stopped: bool, colour, zorder: int) -> None:
    """Where a run ended: a star, or a cross if it failed there."""
    ax.plot(*xy, "X" if stopped else "*", color=colour, ms=10, zorder=zorder,
            markeredgecolor="k", markeredgewidth=0.5)  # fmt: skip


def _image_axes(ax, borders: np.ndarray | None, psi0_border: np.ndarray | None) -> None:
    """Draw the path images' borders (grey) and ψ0's frame (black) on an image-plane axis."""
    if borders is not None:
        for b in borders:
            c = _closed(b)
            ax.plot(c[:, 0], c[:, 1], color="0.75", lw=0.8, zorder=1)
    if psi0_border is not None:
        c = _closed(psi0_border)
        ax.plot(c[:, 0], c[:, 1], color="k", lw=1.8, zorder=2, label="ψ0 frame")
    ax.set_aspect("equal")
    if not ax.yaxis_inverted():
        ax.invert_yaxis()
    ax.set_xlabel("u in ψ0 (px)")
    ax.set_ylabel("v in ψ0 (px)")


# ----------------------------------------------------------------------------- Fig. 3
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
        *_closed([[u_m, v_m], [u_M, v_m], [u_M, v_M], [u_m, v_M]]).T, "w--", lw=1.2, label="C_free"
    )
    ax2.plot(
        *_closed([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]).T,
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
    return _save(fig, out, svg=False)


# ----------------------------------------------------------------------------- Fig. 4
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
    return _save(fig, out, svg=False)


# ----------------------------------------------------------------------------- Fig. 5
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
                marker=_MARKERS[k % len(_MARKERS)],
                facecolors="none",
                edgecolors=[colour],
                linewidths=0.8,
                label=label,
                zorder=3,
            )
        c = _closed(borders_uv[k])
        ax.plot(c[:, 0], c[:, 1], color=colour, lw=0.9, zorder=2)
    _image_axes(ax, None, borders_uv[0])
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), markerscale=2)
    ax.set_title("Points and image borders projected onto the first image plane ψ0")
    fig.tight_layout()
    return _save(fig, out, svg=True)


# ----------------------------------------------------------------------------- Fig. 6 / 7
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
    _image_axes(ax, borders_uv, borders_uv[0] if len(borders_uv) else None)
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
            _end_marker(ax, pp[ok[-1]], method in stopped, colour, zorder=5)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, out, svg=True)


# ----------------------------------------------------------------------------- Fig. 8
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
                _image_axes(ax, borders_uv, borders_uv[0])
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
    return _save(fig, out, svg=True)


# ----------------------------------------------------------------------------- beyond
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
        _end_marker(ax2, xyz[-1, :2], m in stopped, colour, zorder=6)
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
    return _save(fig, out, svg=False)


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
            ax2.step(t, s["i_star"], where="post", color=colour, lw=1.4, label=label)
        k = _final_phase_start(s)
        if k is not None:
            for ax in (ax1, ax2):
                ax.axvline(t[k], color=colour, ls="--", lw=0.8)
    if N_M is not None:
        ax1.axhline(N_M, color="k", lw=0.8, ls="-.", label=f"N_M = {N_M}")
    ax1.set_ylabel("points")
    ax1.legend(fontsize=7, ncol=2, loc="best")
    ax1.set_title("visible points (dashed vertical: switch to the final 2.5D law)")
    ax2.set_ylabel("i* (−1: final law)")
    ax2.set_xlabel(tlabel if runs else "step")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out, svg=False)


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
    return _save(fig, out, svg=False)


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
    return _save(fig, out, svg=False)


# ----------------------------------------------------------------------------- animation
def gif_backend() -> str:
    """'pillow', 'imageio', or 'png' (numbered frames only): what writes the animation."""
    try:
        import PIL  # noqa: F401

        return "pillow"
    except ImportError:
        pass
    try:
        import imageio  # noqa: F401

        return "imageio"
    except ImportError:
        return "png"


def _draw_frame(
    frame: np.ndarray | None,
    tracked: np.ndarray,
    predicted: np.ndarray,
    C_free: tuple[float, float, float, float],
    size: tuple[int, int],
    title: str,
    scale: float,
) -> np.ndarray:
    """One RGB animation frame drawn with OpenCV (a few ms, against ~50 ms with matplotlib)."""
    import cv2

    w, h = size
    img = np.full((h, w), 200, np.uint8) if frame is None else np.asarray(frame, np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    sw, sh = max(1, round(w * scale)), max(1, round(h * scale))
    img = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
    s = 16  # sub-pixel drawing: coordinates in 1/16 px

    def px(uv):
        # pixel centres at integers in the source; the resized image's centres move by scale
        q = (np.asarray(uv, float).reshape(-1, 2) + 0.5) * scale - 0.5
        return np.round(q * s).astype(np.int32)

    u_m, u_M, v_m, v_M = C_free
    c = px([[u_m, v_m], [u_M, v_M]])
    cv2.rectangle(img, tuple(c[0]), tuple(c[1]), (255, 220, 0), 1, cv2.LINE_AA, 4)
    r = max(2, round(3 * scale * 2))
    for q in px(predicted):
        x, y = q
        d = r * s
        cv2.line(img, (x - d, y - d), (x + d, y + d), (255, 140, 0), 1, cv2.LINE_AA, 4)
        cv2.line(img, (x - d, y + d), (x + d, y - d), (255, 140, 0), 1, cv2.LINE_AA, 4)
    for q in px(tracked):
        cv2.circle(img, tuple(q), r * s, (0, 230, 0), -1, cv2.LINE_AA, 4)
        cv2.circle(img, tuple(q), r * s, (0, 0, 0), 1, cv2.LINE_AA, 4)
    band = np.full((18, sw, 3), 255, np.uint8)
    cv2.putText(band, title, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    legend = "green: tracked  orange x: predicted  yellow: C_free"
    cv2.putText(img, legend, (4, sh - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (255, 255, 255), 1,
                cv2.LINE_AA)  # fmt: skip
    return np.vstack([band, img])


def animation(
    out: Path,
    frames: Sequence[np.ndarray | None],
    *,
    tracked_uv: Sequence[np.ndarray],
    predicted_uv: Sequence[np.ndarray],
    C_free: tuple[float, float, float, float],
    size: tuple[int, int],
    titles: Sequence[str],
    fps: float = 8.0,
    width_px: int = 320,
    backend: str | None = None,
) -> list[Path]:
    """The camera view with the tracked points, the predicted points and C_free drawn on it.

    ``frames`` are grey images of ``size`` (or None: a blank frame), drawn ``width_px``
    wide. Writes ``out`` (a GIF) with the available backend (:func:`gif_backend`:
    pillow, else imageio); without either, numbered PNG frames in the folder ``out``
    without its suffix. Returns the written paths.
    """
    import cv2

    backend = backend or gif_backend()
    scale = min(1.0, width_px / size[0])
    images = [
        _draw_frame(frames[i], tracked_uv[i], predicted_uv[i], C_free, size, titles[i], scale)
        for i in range(len(frames))
    ]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    duration_ms = int(round(1000.0 / fps))
    if backend == "pillow":
        from PIL import Image

        pil = [Image.fromarray(im).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
               for im in images]  # fmt: skip
        pil[0].save(out, save_all=True, append_images=pil[1:], duration=duration_ms, loop=0)
        return [out]
    if backend == "imageio":
        import imageio

        imageio.mimsave(out, images, duration=duration_ms / 1000.0, loop=0)
        return [out]
    folder = out.with_suffix("")
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for i, im in enumerate(images):
        p = folder / f"frame_{i:03d}.png"
        cv2.imwrite(str(p), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
        written.append(p)
    return written
