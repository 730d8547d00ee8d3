"""Real photographs available offline: the samples bundled with scikit-image.

scikit-image ships a few sample photographs inside its installed package
(``skimage/data/``). They are found without importing skimage (a slow import)
and read with OpenCV as grey uint8. Their origins and licences are recorded in
``vismem/data/PHOTOS.md``; only the photos listed in :data:`PHOTOS` (public
domain, CC0 or "no known copyright restrictions") are offered by name. A path to
any image file of the user's own is accepted as well.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import cv2
import numpy as np

from vismem.errors import BadInput

#: photo name -> file name inside ``skimage/data/`` (licences in vismem/data/PHOTOS.md)
PHOTOS: dict[str, str] = {
    "astronaut": "astronaut.png",
    "camera": "camera.png",
    "chelsea": "chelsea.png",
    "coffee": "coffee.png",
    "coins": "coins.png",
    "hubble_deep_field": "hubble_deep_field.jpg",
    "retina": "retina.jpg",
    "rocket": "rocket.jpg",
    "text": "text.png",
}


def photo_dir() -> Path:
    """The folder of scikit-image's bundled sample data (``skimage/data``)."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise BadInput(
            "scikit-image is not installed, and its bundled sample photographs are the "
            "simulator's scene textures: install it (pip install scikit-image) or give "
            "paths to your own image files in the scene config's `photos[*].photo`."
        )
    for loc in spec.submodule_search_locations:
        d = Path(loc) / "data"
        if d.is_dir():
            return d
    raise BadInput(
        f"scikit-image is installed at {list(spec.submodule_search_locations)} but has no "
        "`data/` folder of sample photographs; reinstall scikit-image or give paths to "
        "your own image files in the scene config's `photos[*].photo`."
    )


def available_photos() -> list[str]:
    """Names accepted by :func:`load_photo` (besides file paths)."""
    return sorted(PHOTOS)


def _looks_like_path(name: str) -> bool:
    return "/" in name or "\\" in name or Path(name).suffix != ""


def resolve_photo(name: str) -> Path:
    """The file behind a photo name (see :data:`PHOTOS`) or a user's image path."""
    by_file = {f: n for n, f in PHOTOS.items()}
    if name in by_file:  # "astronaut.png" names the bundled file too
        name = by_file[name]
    if name in PHOTOS:
        path = photo_dir() / PHOTOS[name]
        if not path.is_file():
            raise BadInput(
                f"photo {name!r}: scikit-image's sample file {path} is missing; reinstall "
                "scikit-image or use another photo."
            )
        return path
    if _looks_like_path(name):
        path = Path(name).expanduser()
        if not path.is_file():
            raise BadInput(f"photo {name!r}: no such image file ({path.resolve()}).")
        return path
    raise BadInput(
        f"photo {name!r}: unknown photo name. Known names (scikit-image's bundled samples): "
        f"{', '.join(available_photos())}; or give the path to an image file of your own."
    )


@functools.lru_cache(maxsize=32)
def _load_cached(path: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None or img.size == 0:
        raise BadInput(f"photo {path}: OpenCV could not read this file as an image.")
    img.setflags(write=False)
    return img


def load_photo(name: str) -> np.ndarray:
    """A photograph as a grey uint8 array (h, w).

    Parameters
    ----------
    name
        A name of :data:`PHOTOS` (e.g. ``"astronaut"``) or a path to an image file.
    """
    return _load_cached(str(resolve_photo(name).resolve())).copy()
