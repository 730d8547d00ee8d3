"""Stage ``index``: the k-NN voting retrieval index over every base descriptor (paper §II-B).

``run(config, workspace)`` builds ``index.h5`` from ``features.h5``: every base
descriptor with its image id, the features config that produced them (a query
must be described the same way) and, for approximate structures, the
serialised FAISS index (for the compressed kind ``ivf_sq8`` that alone stands for
the descriptors, which are then not stored). ``open_index(path)`` loads it;
``RetrievalIndex.query_image(image, top)`` extracts the query's descriptors with
the stored features config and returns the images ranked by votes. ``query``
answers ``vismem index --query`` without touching the workspace.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from vismem.artefacts import (
    check_inputs,
    check_writable,
    open_artefact,
    read_str_list,
    write_artefact,
    write_str_list,
)
from vismem.errors import BadInput
from vismem.features import FeatureConfig, FeatureReader, descriptor_shape, extract
from vismem.lock import locks_workspace
from vismem.log import logger
from vismem.options import from_mapping, to_plain
from vismem.retrieval import COMPRESSED_KINDS, DescriptorRows, IndexConfig, VoteIndex
from vismem.workspace import Workspace

INDEX_SCHEMA = "vismem.index"


@dataclass
class RetrievalIndex:
    """``index.h5`` in memory: the vote index and the features config of its descriptors."""

    votes: VoteIndex
    features: FeatureConfig

    @property
    def names(self) -> list[str]:
        return self.votes.names

    def query_image(
        self, image: np.ndarray, top: int | None = None, k: int | None = None
    ) -> list[tuple[str, int]]:
        """[(image name, votes), ...] most votes first (ties by name), for a query image."""
        feats = extract(image, self.features)
        return [(self.names[i], v) for i, v in self.votes.query(feats.descriptors, k, top)]


@locks_workspace
def run(config, workspace: Path, *, overwrite: bool = False) -> Path:
    """Build ``workspace/index.h5`` from ``features.h5``; returns its path."""
    ws = Workspace(workspace)
    check_writable(ws.index, overwrite)
    check_inputs(ws.features, "vismem.features", {"base": ws.base})
    cfg: IndexConfig = config.index
    with FeatureReader(ws.features) as reader:
        names, fcfg = reader.names, reader.cfg
        d, dtype = descriptor_shape(fcfg)
        binary = dtype == np.uint8
        counts = [reader.count(n) for n in names]
        ids = np.repeat(np.arange(len(names), dtype=np.int32), counts)
        # an exact index stores the descriptors alone (FAISS's flat copy is made on the first
        # search): they go from features.h5 to index.h5 image by image, never all in memory
        copied = VoteIndex.searches_exactly(cfg, len(ids)) and not (
            binary and cfg.kind in COMPRESSED_KINDS  # refused by from_arrays, with the reason
        )
        index = None if copied else _vote_index(reader, names, ids, cfg, d, binary)
        config_yaml = yaml.safe_dump(
            {"features": to_plain(fcfg), "index": to_plain(cfg)},
            sort_keys=False,
            default_flow_style=None,
        )
        with write_artefact(
            ws.index,
            INDEX_SCHEMA,
            config_yaml=config_yaml,
            inputs={"features": ws.features},
            overwrite=overwrite,
        ) as f:
            write_str_list(f, "names", names)
            f.attrs["kind"] = cfg.kind
            f.attrs["descriptor_kind"] = fcfg.kind
            f.attrs["metric"] = "hamming" if binary else "l2"
            f.attrs["vote_rule"] = (
                f"each query descriptor votes for the images of its {cfg.k_votes} nearest base "
                + ("descriptors, once per image" if cfg.one_vote_per_image else "descriptors")
                + "; most votes first, ties by name"
            )
            if index is None:
                X = f.create_dataset("descriptors", (len(ids), d), _dtype(binary))
                _copy_descriptors(reader, names, X, after_each=f.check_written)
                f.create_dataset("image_ids", data=ids)
            else:
                for key, arr in index.to_arrays().items():
                    f.create_dataset(key, data=arr)
    logger.info("indexed %d descriptors of %d images into %s", len(ids), len(names), ws.index)
    return ws.index


def _vote_index(reader, names, ids, cfg: IndexConfig, d: int, binary: bool) -> VoteIndex:
    """The vote index over every descriptor of ``features.h5``, read image by image: into one
    array (a base's descriptors are in memory once, not once per image and once together),
    or, for a compressed kind, straight into its codes (the float descriptors are never all
    in memory)."""
    if cfg.kind in COMPRESSED_KINDS and not binary:
        return VoteIndex.build_streaming(
            lambda: (reader.descriptors(n) for n in names), ids, names, cfg, d
        )
    X = np.empty((len(ids), d), _dtype(binary))
    _copy_descriptors(reader, names, X)
    return VoteIndex.from_arrays({"descriptors": X, "image_ids": ids}, names, cfg)


def _copy_descriptors(reader, names: list[str], out, after_each=None) -> None:
    """Every image's descriptors, in order, into the rows of ``out`` (an array, or index.h5's
    dataset), one image at a time."""
    at = 0
    for n in names:
        block = reader.descriptors(n)
        out[at : at + len(block)] = np.asarray(block, out.dtype)
        at += len(block)
        if after_each is not None:
            after_each()


def _dtype(binary: bool) -> type:
    """What the index holds descriptors as: packed bits, or float32 for FAISS."""
    return np.uint8 if binary else np.float32


def open_index(path: Path) -> RetrievalIndex:
    """Load ``index.h5`` (checks schema and version). A compressed index with
    ``index.rerank`` reads its float descriptors from the features.h5 beside it, in place:
    it must be the one the index was made from."""
    with open_artefact(path, INDEX_SCHEMA) as f:
        names = read_str_list(f, "names")
        plain = yaml.safe_load(str(f.attrs["config_yaml"])) or {}
        fcfg = from_mapping(FeatureConfig, plain.get("features", {}), "features")
        icfg = from_mapping(IndexConfig, plain.get("index", {}), "index")
        ids = f["image_ids"][()]
        exact = "faiss_index" not in f and VoteIndex.searches_exactly(icfg, len(ids))
        on_disk = _exact_on_disk(path, f["descriptors"], icfg) if exact else None
        if on_disk is not None:
            votes = VoteIndex.searched_on_disk(on_disk, ids, names, icfg)
        elif exact:
            # straight into FAISS's storage: the base's descriptors are in memory once
            votes = VoteIndex.read_exact(f["descriptors"], ids, names, icfg)
        else:
            arrays = {k: f[k][()] for k in ("descriptors", "faiss_index") if k in f}
            votes = VoteIndex.from_arrays({**arrays, "image_ids": ids}, names, icfg)
    if votes.reranks:
        votes.floats = _float_rows(Path(path), votes)
    return RetrievalIndex(votes, fcfg)


def _exact_on_disk(path: Path, X, cfg: IndexConfig) -> DescriptorRows | None:
    """index.h5's descriptors to search in place (``index.exact_on_disk``), or None to load
    them."""
    nbytes = X.size * X.dtype.itemsize
    if cfg.exact_on_disk == "never" or nbytes == 0:
        return None
    if cfg.exact_on_disk == "auto" and nbytes <= available_memory() // 2:
        return None
    try:
        return DescriptorRows.from_hdf5(path, ["descriptors"], purpose="index.exact_on_disk")
    except BadInput:
        if cfg.exact_on_disk == "always":
            raise
        logger.warning(
            "%s: its descriptors (%.1f GB) exceed half the available memory but are not stored "
            "contiguously, so they are loaded; remake the index with this vismem to search "
            "them from disk", path, nbytes / 1e9,
        )  # fmt: skip
        return None


def available_memory() -> int:
    """Bytes of memory available to a new allocation without swapping (Linux's
    MemAvailable; elsewhere the physical memory)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _float_rows(path: Path, votes: VoteIndex) -> DescriptorRows:
    """features.h5's descriptors, in the index's row order, for re-ranking (nothing read)."""
    features = Workspace(path.parent).features
    if not features.is_file():
        raise BadInput(
            f"{path} re-ranks with the float descriptors of {features} (index.rerank "
            f"{votes.cfg.rerank}), which does not exist: put the features.h5 it was made from "
            "beside it, or rebuild the index with index.rerank 0."
        )
    check_inputs(path, INDEX_SCHEMA, {"features": features})
    rows = DescriptorRows.from_hdf5(features, [f"images/{n}/descriptors" for n in votes.names])
    counts = np.bincount(votes.image_ids, minlength=len(votes.names))
    if not np.array_equal(np.diff(rows.starts), counts):
        raise BadInput(f"{features} does not hold the descriptors {path} indexes.")
    return rows


def query(workspace: Path, images: list[Path], *, top: int = 5) -> list[dict]:
    """Answer queries against ``workspace/index.h5`` without writing anything."""
    from vismem.imageio import read_image

    if not images:
        raise BadInput("--query needs at least one image file.")
    index = open_index(Workspace(workspace).index)
    out = []
    for p in images:
        ranked = index.query_image(read_image(Path(p)), top=top)
        out.append({"query": str(p), "results": [{"image": n, "votes": v} for n, v in ranked]})
    return out


def summary(path: Path) -> dict:
    """The ``--json`` summary of a written index."""
    with open_artefact(path, INDEX_SCHEMA) as f:
        return {
            "stage": "index",
            "index": str(path),
            "images": len(read_str_list(f, "names")),
            "descriptors": int(f["image_ids"].shape[0]),
            "kind": str(f.attrs["kind"]),
        }
