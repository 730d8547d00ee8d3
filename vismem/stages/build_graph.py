"""Stage ``build-graph``: interest points of every base image, robust matching of the
candidate pairs, and the image graph (paper §II-A)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from vismem.options import option

PairsMode = Literal["auto", "exhaustive", "retrieval", "sequential"]


@dataclass(frozen=True)
class GraphConfig:
    """Which pairs of base images build-graph matches, and how."""

    pairs: PairsMode = option(
        "auto",
        doc="candidate pairs: exhaustive (all n(n−1)/2), retrieval (each image with its top_k "
        "retrieved images), sequential (a window over the name order); auto = exhaustive up to "
        "exhaustive_max_images, retrieval above",
    )
    top_k: int = option(10, doc="retrieval: candidates matched per image", min=1)
    window: int = option(5, doc="sequential: each image is matched with the next `window` ones",
                         min=1)  # fmt: skip
    exhaustive_max_images: int = option(100, doc="auto: largest base matched exhaustively", min=2)
    jobs: int = option(1, doc="matching processes (the artefact is the same for any number)",
                       min=1)  # fmt: skip
    checkpoint_pairs: int = option(
        200, doc="verified pairs between two checkpoints of an interrupted run", min=1
    )
    seed: int = option(0, doc="seed of the robust homography estimation")
