"""Simulated scenes of repeated content (issue 14): the benchmark and tests of the graph's
false-edge checks, and the ground truth that scores them.

- ``tiles``: three overlapping tiles of one larger photograph (an "aerial survey") laid side
  by side, so that the same ground appears in two or three places, with unique photos
  around them;
- ``repeat``: the paper's U with two of its photos replaced by copies of others, so one
  photo lies twice on each of two sides.

The tile images are written to a folder (scenes name photos by file). Ground truth only:
these helpers score graphs and paths; nothing here is read by the pipeline.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from vismem.sim.photos import load_photo
from vismem.sim.scene import PhotoPlacement, SceneConfig, default_scene_config

SCENES = ("tiles", "repeat")


def survey_tiles(folder: Path) -> list[Path]:
    """Three tiles of one 1200×500 "survey" (astronaut beside coffee), each half the survey's
    width, at offsets 0, ¼ and ½: consecutive tiles share half their ground."""
    survey = np.concatenate(
        [
            cv2.resize(load_photo("astronaut"), (500, 500)),
            cv2.resize(load_photo("coffee"), (700, 500)),
        ],
        axis=1,
    )
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, x0 in enumerate((0, 300, 600)):
        p = folder / f"survey_tile{k}.png"
        cv2.imwrite(str(p), survey[:, x0 : x0 + 600])
        paths.append(p)
    return paths


def scene_config(kind: str, folder: Path) -> SceneConfig:
    """The scene ``kind`` (one of :data:`SCENES`); ``folder`` receives generated photos."""
    P = PhotoPlacement
    if kind == "tiles":
        t = [str(p) for p in survey_tiles(folder)]
        photos = (
            P(t[0], (-0.17, 0.08), 0.17),
            P(t[1], (0.0, 0.08), 0.17),
            P(t[2], (0.17, 0.08), 0.17),
            P("camera", (-0.17, -0.10), 0.14),
            P("chelsea", (0.0, -0.10), 0.15),
            P("rocket", (0.17, -0.10), 0.15),
        )
        return SceneConfig(photos=photos)
    if kind == "repeat":
        u = list(default_scene_config().photos)
        u[3] = replace(u[3], photo="coffee")  # bottom: coffee twice, side by side
        u[7] = replace(u[7], photo="astronaut")  # top right: the top left's photo again
        return SceneConfig(photos=tuple(u))
    raise ValueError(f"unknown repeated-content scene {kind!r}; expected one of {SCENES}")


def edge_truth(
    G: np.ndarray, K_i, w_T_i, K_j, w_T_j, uv_j: np.ndarray, tol_px: float = 5.0
) -> tuple[bool, float]:
    """Whether an estimated ``i_G_j`` is the views' true relation: the median distance,
    over the points ``uv_j`` of image j, between their transfer by ``G`` and by the true
    plane homography is at most ``tol_px``. Returns (true, median px)."""
    from vismem.geometry import apply_homography
    from vismem.sim.camera import plane_homography

    true_G = plane_homography(K_i, w_T_i, K_j, w_T_j)
    err = np.linalg.norm(apply_homography(G, uv_j) - apply_homography(true_G, uv_j), axis=1)
    med = float(np.median(err)) if len(err) else float("inf")
    return med <= tol_px, med


def shared_photo_fraction(base, photos: list[np.ndarray], a: str, b: str) -> float:
    """Photographed area both views see, over the smaller footprint's area (the tests'
    and benchmarks' measure of a pair that should be an edge)."""
    from vismem.sim.camera import clip_convex, covered_area, plane_footprint, polygon_area

    Fa = plane_footprint(base.K[a], base.ground_truth_w_T_c[a], *base.size(a))
    Fb = plane_footprint(base.K[b], base.ground_truth_w_T_c[b], *base.size(b))
    both = clip_convex(Fa, Fb)
    if len(both) < 3:
        return 0.0
    return covered_area(both, photos) / min(polygon_area(Fa), polygon_area(Fb))
