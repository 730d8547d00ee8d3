"""The animation of the camera view (tracked and predicted points, C_free), drawn with
OpenCV (about ten times faster than matplotlib) and written as a GIF with pillow or imageio,
else as numbered PNG frames."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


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
