"""``paths/<task>.h5``: the image path artefact written by plan-path, read by servo-sim.

Layout (one group per path image and per consecutive pair, datasets named by content)::

    /names                      ψ0 … ψN names ("initial", base names…, "desired")
    /images/000/image, K, points_uv, point_ids, keypoint_ids     (attr name)
    /pairs/000/idx_i, idx_ip1, uv_i, uv_ip1, i_G_ip1, i_H_ip1    (attrs inliers, error)
    /composed/zero_H_k (N+1, 3, 3), zero_G_k                     0_H_k for every k
    /fig5/points_uv_in_psi0, points_image, borders_uv_in_psi0     the paper's Fig. 5
    /ground_truth/w_T_c (N+1, 4, 4)                               evaluation only

The controller reads only what :func:`read_path` returns as an
:class:`~vismem.path.ImagePath`; the ground truth is returned separately.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vismem.artefacts import open_artefact, read_attrs, read_str_list, write_str_list
from vismem.geometry import apply_homography
from vismem.path import ImagePath, PathImage, PathPair

SCHEMA = "vismem.path"


def image_border(width: int, height: int) -> np.ndarray:
    """(4, 2) pixel corners of an image, clockwise from the top-left."""
    return np.array(
        [[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]]
    )


def fig5_data(path: ImagePath) -> dict[str, np.ndarray]:
    """Every point of every path image and every image border, predicted into ψ0 (eq. 2)."""
    pts, owner, borders = [], [], []
    for k, im in enumerate(path.images):
        zero_G_k = path.i_G_k(0, k)
        pts.append(apply_homography(zero_G_k, im.points_uv))
        owner.append(np.full(len(im.points_uv), k, np.int32))
        borders.append(apply_homography(zero_G_k, image_border(*im.size)))
    return {
        "points_uv_in_psi0": np.concatenate(pts) if pts else np.zeros((0, 2)),
        "points_image": np.concatenate(owner) if owner else np.zeros(0, np.int32),
        "borders_uv_in_psi0": np.stack(borders),
    }


def write_path(
    f,
    path: ImagePath,
    *,
    keypoint_ids: list[np.ndarray] | None = None,
    ground_truth_w_T_c: np.ndarray | None = None,
    attrs: dict | None = None,
) -> None:
    """Write ``path`` into the open artefact ``f``."""
    for key, value in (attrs or {}).items():
        f.attrs[key] = json.dumps(value) if isinstance(value, list | dict) else value
    f.attrs["meta"] = json.dumps(path.meta)
    write_str_list(f, "names", [im.name for im in path.images])
    g_images = f.create_group("images")
    for i, im in enumerate(path.images):
        g = g_images.create_group(f"{i:03d}")
        g.attrs["name"] = im.name
        g.create_dataset("image", data=im.image, compression="gzip", compression_opts=1)
        g.create_dataset("K", data=im.K)
        g.create_dataset("points_uv", data=im.points_uv)
        g.create_dataset("point_ids", data=im.point_ids)
        if keypoint_ids is not None:
            g.create_dataset("keypoint_ids", data=keypoint_ids[i])
    g_pairs = f.create_group("pairs")
    for i, pair in enumerate(path.pairs):
        g = g_pairs.create_group(f"{i:03d}")
        g.attrs["inliers"] = len(pair.idx_i)
        g.attrs["reprojection_error_px"] = pair.reprojection_error_px
        g.create_dataset("idx_i", data=pair.idx_i)
        g.create_dataset("idx_ip1", data=pair.idx_ip1)
        g.create_dataset("uv_i", data=path.images[i].points_uv[pair.idx_i])
        g.create_dataset("uv_ip1", data=path.images[i + 1].points_uv[pair.idx_ip1])
        g.create_dataset("i_G_ip1", data=pair.i_G_ip1)
        g.create_dataset("i_H_ip1", data=pair.i_H_ip1)
    comp = f.create_group("composed")
    comp.create_dataset("zero_H_k", data=np.stack([path.i_H_k(0, k) for k in range(path.N + 1)]))
    comp.create_dataset("zero_G_k", data=np.stack([path.i_G_k(0, k) for k in range(path.N + 1)]))
    fig5 = f.create_group("fig5")
    for key, value in fig5_data(path).items():
        fig5.create_dataset(key, data=value)
    if ground_truth_w_T_c is not None:
        gt = f.create_group("ground_truth")
        gt.attrs["note"] = "simulator ground truth: for evaluation only, never for control"
        gt.create_dataset("w_T_c", data=ground_truth_w_T_c)


def read_path(file: Path) -> tuple[ImagePath, np.ndarray | None, dict]:
    """(path for the controller, ground-truth w_T_c per path image or None, root attrs)."""
    with open_artefact(file, SCHEMA) as f:
        names = read_str_list(f, "names")
        images = []
        for i in range(len(names)):
            g = f["images"][f"{i:03d}"]
            images.append(
                PathImage(
                    name=str(g.attrs["name"]),
                    image=g["image"][()],
                    K=g["K"][()],
                    points_uv=g["points_uv"][()],
                    point_ids=g["point_ids"][()],
                )
            )
        pairs = []
        for i in range(len(names) - 1):
            g = f["pairs"][f"{i:03d}"]
            pairs.append(
                PathPair(
                    idx_i=g["idx_i"][()],
                    idx_ip1=g["idx_ip1"][()],
                    i_G_ip1=g["i_G_ip1"][()],
                    i_H_ip1=g["i_H_ip1"][()],
                    reprojection_error_px=float(g.attrs["reprojection_error_px"]),
                )
            )
        gt = f["ground_truth"]["w_T_c"][()] if "ground_truth" in f else None
        attrs = read_attrs(f)
        meta = attrs.pop("meta", {}) or {}
        return ImagePath(images=images, pairs=pairs, meta=meta), gt, attrs
