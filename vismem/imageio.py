"""Reading users' image files: colour, grey or 16-bit, in the formats OpenCV decodes."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from vismem.errors import BadInput

#: file endings read as images (lower case)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")

#: largest image vismem decodes, in pixels (64 Mpx: 8000 x 8000). A header can announce any
#: size; decoding it would allocate that much before the data turns out to be missing
MAX_IMAGE_PIXELS = 64_000_000


class ImageUnreadable(BadInput):
    """The file cannot be read at all (permissions, a folder, a vanished file)."""


class ImageUndecodable(BadInput):
    """The file's bytes are not an image vismem can decode (corrupt, truncated, too large)."""


def printable(path: Path | str) -> str:
    """``path`` as text that can be printed and stored: a name that is not valid UTF-8 shows
    its undecodable bytes as escapes instead of breaking the message."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def check_name(path: Path) -> None:
    """Image names are stored as text: refuse a file name that is not valid UTF-8."""
    try:
        os.fsdecode(path).encode("utf-8")
    except UnicodeEncodeError:
        raise ImageUnreadable(
            f"{printable(path)}: the file name is not valid UTF-8 (image names are stored as "
            "text); rename the file."
        ) from None


def header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) announced by the file's header, read without decoding the pixels;
    None when Pillow does not know the format (OpenCV's own limit then applies)."""
    from PIL import Image, UnidentifiedImageError

    limit = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # vismem's own limit, with its own message
    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except (UnidentifiedImageError, ValueError, SyntaxError, EOFError, OSError):
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = limit


def read_image(path: Path) -> np.ndarray:
    """Decode ``path`` as it is stored (H×W grey or H×W×3 BGR; uint8 or uint16).

    Raises :class:`ImageUnreadable` or :class:`ImageUndecodable` (both
    :class:`BadInput`) naming the file when it cannot be read or decoded.
    """
    path = Path(path)
    check_name(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise ImageUnreadable(f"{path}: cannot be read ({e.strerror or e}).") from None
    size = header_size(path) if data.size else None
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise ImageUndecodable(
            f"{path}: its header announces {size[0]}x{size[1]} pixels, more than vismem's "
            f"limit of {MAX_IMAGE_PIXELS // 1_000_000} Mpx; downscale the image."
        )
    try:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    except cv2.error as e:  # OpenCV's own size limit, for formats Pillow does not read
        reason = str(e).strip().splitlines()[-1][:200]
        raise ImageUndecodable(f"{path}: OpenCV refuses to decode it ({reason}).") from None
    if image is None or image.size == 0:
        raise ImageUndecodable(
            f"{path}: the file cannot be decoded as an image (truncated or corrupt?)."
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
