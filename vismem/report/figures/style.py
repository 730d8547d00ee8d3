"""What every plot of the report shares: matplotlib (Agg), the methods' colours, the paper's
image labels, saving (PNG, and an SVG beside it where that is cheap: line plots, not images or
surfaces) and the image-plane axes.

Image-plane plots use pixel coordinates with v growing downwards, as in the images themselves.
"""

from __future__ import annotations

import zlib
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
MARKERS = ("o", "s", "^", "D", "v", "P", "<", ">", "h", "*")


def style(method: str) -> tuple[str, str]:
    """(colour, label) of a method."""
    if method in METHOD_STYLE:
        return METHOD_STYLE[method]
    # crc32, not hash(): str hashes change between processes, and so would the report
    return _EXTRA_COLOURS[zlib.crc32(method.encode()) % len(_EXTRA_COLOURS)], method


def image_label(i: int) -> str:
    """The paper's image labels: a, b, c, …, z, aa, ab, …"""
    s = ""
    i += 1
    while i > 0:
        i, r = divmod(i - 1, 26)
        s = chr(ord("a") + r) + s
    return s


def save(fig, out: Path, svg: bool) -> list[Path]:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    written = [out]
    if svg:
        fig.savefig(out.with_suffix(".svg"))
        written.append(out.with_suffix(".svg"))
    plt.close(fig)
    return written


def closed(poly: np.ndarray) -> np.ndarray:
    poly = np.asarray(poly, float).reshape(-1, 2)
    return np.vstack([poly, poly[:1]])


def end_marker(ax, xy, stopped: bool, colour, zorder: int) -> None:
    """Where a run ended: a star, or a cross if it failed there."""
    ax.plot(*xy, "X" if stopped else "*", color=colour, ms=10, zorder=zorder,
            markeredgecolor="k", markeredgewidth=0.5)  # fmt: skip


def image_axes(ax, borders: np.ndarray | None, psi0_border: np.ndarray | None) -> None:
    """Draw the path images' borders (grey) and ψ0's frame (black) on an image-plane axis."""
    if borders is not None:
        for b in borders:
            c = closed(b)
            ax.plot(c[:, 0], c[:, 1], color="0.75", lw=0.8, zorder=1)
    if psi0_border is not None:
        c = closed(psi0_border)
        ax.plot(c[:, 0], c[:, 1], color="k", lw=1.8, zorder=2, label="ψ0 frame")
    ax.set_aspect("equal")
    if not ax.yaxis_inverted():
        ax.invert_yaxis()
    ax.set_xlabel("u in ψ0 (px)")
    ax.set_ylabel("v in ψ0 (px)")
