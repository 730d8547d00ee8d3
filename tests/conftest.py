"""Shared fixtures. Test data is generated (seeded) or comes from packages, never downloaded."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

# Deterministic, and no oversubscription of the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")
cv2.setNumThreads(1)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def textured_image(seed: int, h: int = 240, w: int = 320) -> np.ndarray:
    """A random blob texture with plenty of corners (grey uint8)."""
    r = np.random.default_rng(seed)
    small = r.integers(0, 256, size=(h // 8, w // 8)).astype(np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)
    return cv2.GaussianBlur(img, (3, 3), 0)


@pytest.fixture
def photo_folder(tmp_path: Path) -> Path:
    """A folder of overlapping crops of one photo in mixed formats, sizes and depths."""
    from vismem.sim.photos import load_photo

    photo = cv2.resize(load_photo("astronaut"), (900, 700))
    d = tmp_path / "photos"
    d.mkdir()
    crops = [(0, 0, 400, 300), (150, 60, 560, 380), (320, 150, 720, 470), (470, 300, 880, 690)]
    for i, (x0, y0, x1, y1) in enumerate(crops):
        crop = photo[y0:y1, x0:x1]
        if i == 0:
            cv2.imwrite(str(d / "a0.png"), crop)
        elif i == 1:
            cv2.imwrite(str(d / "a1.jpg"), cv2.cvtColor(crop, cv2.COLOR_GRAY2BGR))
        elif i == 2:
            cv2.imwrite(str(d / "a2.tif"), crop.astype(np.uint16) * 257)
        else:
            cv2.imwrite(str(d / "a3.bmp"), crop)
    return d


@pytest.fixture(scope="session")
def paper_workspace(tmp_path_factory) -> Path:
    """The default simulated pipeline of configs/paper.yaml up to paths/paper.h5 (read-only)."""
    from workspace_fixtures import PAPER_CONFIG, build_workspace

    from vismem.config import load_config

    return build_workspace(tmp_path_factory.mktemp("paper"), load_config(PAPER_CONFIG))
