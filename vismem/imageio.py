"""Reading users' image files: colour, grey or 16-bit, in the formats OpenCV decodes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vismem.errors import BadInput

#: file endings read as images (lower case)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


def read_image(path: Path) -> np.ndarray:
    """Decode ``path`` as it is stored (H×W grey or H×W×3 BGR; uint8 or uint16).

    Raises :class:`BadInput` naming the file when it cannot be decoded.
    """
    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise BadInput(f"{path}: cannot be read ({e.strerror}).") from None
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None or image.size == 0:
        raise BadInput(
            f"{path}: the file cannot be decoded as an image (truncated or corrupt?). "
            "Remove it, or pass --skip-bad to skip undecodable images."
        )
    if image.ndim == 3 and image.shape[2] == 4:  # drop alpha: the robot's camera sees no alpha
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def to_grey_u8(image: np.ndarray) -> np.ndarray:
    """A uint8 grey image from grey, BGR(A) (OpenCV order), 16-bit or float input."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        if img.shape[2] != 3:
            raise BadInput(f"image with {img.shape[2]} channels: expected 1, 3 or 4.")
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise BadInput(f"image of shape {img.shape}: expected (h, w) or (h, w, channels).")
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    if img.dtype == np.uint16:
        return np.round(img.astype(np.float32) * (255.0 / 65535.0)).astype(np.uint8)
    if img.dtype == bool:
        return img.astype(np.uint8) * 255
    f = img.astype(np.float32)
    if np.issubdtype(img.dtype, np.floating) and f.size and float(np.nanmax(f)) <= 1.0:
        f = f * 255.0
    return np.clip(np.round(np.nan_to_num(f)), 0, 255).astype(np.uint8)
