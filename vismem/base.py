"""The image base in memory, as read from ``base.h5`` (written by capture-base)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vismem.artefacts import open_artefact, read_str_list
from vismem.imageio import to_grey_u8

SCHEMA = "vismem.base"


@dataclass
class ImageBase:
    names: list[str]
    #: name → pixels as stored (grey uint8 for the simulator; users' colour/16-bit kept)
    images: dict[str, np.ndarray]
    #: name → (3, 3) intrinsics
    K: dict[str, np.ndarray]
    #: "sim" or "folder"
    kind: str
    #: YAML of the scene and camera sections (simulated bases), to render the same world
    scene_yaml: str = ""
    #: name → w_T_c: ground truth, for evaluation only (never for control or planning)
    ground_truth_w_T_c: dict[str, np.ndarray] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    #: name → (width, height), when the images were not read (``read_base(images=False)``)
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)

    def grey(self, name: str) -> np.ndarray:
        return to_grey_u8(self.images[name])

    def size(self, name: str) -> tuple[int, int]:
        """(width, height) in pixels."""
        if name not in self.images:
            return self.sizes[name]
        h, w = self.images[name].shape[:2]
        return int(w), int(h)


def write_base(f, base: ImageBase) -> None:
    """Write ``base`` into the open artefact ``f`` (see :func:`vismem.artefacts.write_artefact`)."""
    from vismem.artefacts import write_str_list

    f.attrs["kind"] = base.kind
    f.attrs["scene_yaml"] = base.scene_yaml
    write_str_list(f, "names", base.names)
    write_str_list(f, "skipped", base.skipped)
    images = f.create_group("images")
    for name in base.names:
        g = images.create_group(name)
        g.create_dataset("image", data=base.images[name], compression="gzip", compression_opts=1)
        g.create_dataset("K", data=np.asarray(base.K[name], dtype=np.float64))
        w, h = base.size(name)
        g.attrs["width"], g.attrs["height"] = w, h
        f.check_written()  # a full disk stops the writing at this image
    if base.ground_truth_w_T_c:
        gt = f.create_group("ground_truth")
        gt.attrs["note"] = "simulator ground truth: for evaluation only, never for control"
        for name in base.names:
            gt.create_group(name).create_dataset("w_T_c", data=base.ground_truth_w_T_c[name])


def read_base(path: Path, images: bool = True) -> ImageBase:
    """``base.h5`` in memory; ``images=False`` reads everything but the pixels (a large base's
    images are then read one at a time with :func:`read_base_image`)."""
    with open_artefact(path, SCHEMA) as f:
        names = read_str_list(f, "names")
        sizes = {
            n: (int(f["images"][n].attrs["width"]), int(f["images"][n].attrs["height"]))
            for n in names
        }
        pixels = {n: f["images"][n]["image"][()] for n in names} if images else {}
        K = {n: f["images"][n]["K"][()] for n in names}
        gt = {}
        if "ground_truth" in f:
            gt = {n: f["ground_truth"][n]["w_T_c"][()] for n in names}
        return ImageBase(
            names=names,
            images=pixels,
            K=K,
            kind=str(f.attrs["kind"]),
            scene_yaml=str(f.attrs.get("scene_yaml", "")),
            ground_truth_w_T_c=gt,
            skipped=read_str_list(f, "skipped"),
            sizes=sizes,
        )


def read_base_image(f, name: str) -> np.ndarray:
    """The pixels of one image of the open ``base.h5`` ``f``."""
    return f["images"][name]["image"][()]


def read_scene_yaml(path: Path) -> str:
    """The scene and camera YAML of a simulated base ("" for a folder of real images),
    without reading its images."""
    with open_artefact(path, SCHEMA) as f:
        return str(f.attrs.get("scene_yaml", ""))
