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
    """Grey uint8 view of any decoded image (16-bit images are scaled by 1/257)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype == np.uint16:
        image = (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(image)
