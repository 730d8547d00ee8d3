"""Stage ``build-graph``: interest points of every base image, robust matching of the
candidate pairs, and the image graph (paper §II-A).

``run(config, workspace, ...)`` reads ``base.h5`` (or first ingests a folder of
images exactly as ``capture-base --images`` does), writes ``features.h5`` (per
image: keypoints, descriptors, scales, orientations, responses, size) and
``graph.h5``: one node per image, an edge between two images whose robust
matching passes the edge rule (:mod:`vismem.matching`), weighted by
1 / inliers, with its pixel homography ``i_G_j`` (points of j into i), its
Euclidean homography ``i_H_j = K_i⁻¹ i_G_j K_j`` and its inlier
correspondences; and the statistics of every tested pair.

Extraction and matching run on an executor (:mod:`vismem.executors`): ``jobs``
processes of this machine, or the workers of a Dask cluster; every image's features
depend only on the image, every pair's result only on the two images and a seed
derived from the pair, so ``features.h5`` and ``graph.h5`` are the same for any
executor and number of workers (apart from the ``timing`` group and the creation
time). Features are written as they come back and read image by image, so a base's
features never need to fit in memory at once. Verified
pairs are checkpointed in ``graph.partial/`` in the workspace, chunk by chunk
(each chunk written to a temporary file and renamed), so an interrupted run
(Ctrl-C, ``kill -9``) resumes without redoing them; the folder is removed once
``graph.h5`` is in place.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from vismem import __version__, graph_checks, killpoints
from vismem.artefacts import (
    check_writable,
    file_sha256,
    open_artefact,
    read_str_list,
    text_sha256,
    write_artefact,
    write_str_list,
)
from vismem.errors import BadInput
from vismem.lock import locks_workspace
from vismem.log import logger
from vismem.options import option
from vismem.progress import bar
from vismem.workspace import Workspace

PairsMode = Literal["auto", "exhaustive", "retrieval", "sequential"]
GRAPH_SCHEMA = "vismem.graph"


@dataclass(frozen=True)
class GraphConfig:
    """Which pairs of base images build-graph matches, and how."""

    pairs: PairsMode = option(
        "auto",
        doc="candidate pairs: exhaustive (all n(n−1)/2), retrieval (each image with its top_k "
        "retrieved images, then the pairs their edges predict: expand), sequential (a window "
        "over the name order); auto = exhaustive up to exhaustive_max_images, retrieval above",
    )
    top_k: int = option(10, doc="retrieval: candidates matched per image", min=1)
    retrieval_index: Literal["exact", "ivf", "hnsw"] = option(
        "ivf",
        doc="retrieval: search structure used to pick the pairs (approximate keeps the cost "
        "linear in the number of images)",
    )
    retrieval_descriptors: int = option(
        400, doc="retrieval: strongest descriptors per image used to pick the pairs", min=1
    )
    retrieval_nprobe: int = option(
        8, doc="retrieval: ivf lists visited per descriptor when picking the pairs", min=1
    )
    expand: bool = option(
        False,
        doc="retrieval: then also match, round after round, the pairs that verified edges "
        "predict to overlap (i – j and j – k verified: i_G_j · j_G_k carries k's frame into i); "
        "off by default: on repeated content its per-image bound fills with copies' pairs",
    )
    expand_min_overlap: float = option(
        0.05, doc="retrieval expansion: least predicted share of an image's frame that the "
        "other sees for the pair to be matched", min=0.0, max=1.0,
    )  # fmt: skip
    expand_min_inliers: int = option(
        15, doc="retrieval expansion: least inliers of a verified edge used for predictions",
        min=4,
    )  # fmt: skip
    expand_max_pairs_per_image: int = option(
        100, doc="retrieval expansion: pairs any one image takes part in, at most (retrieved "
        "ones included): the bound that keeps the cost linear in the number of images", min=1,
    )  # fmt: skip
    expand_pairs_per_round: int = option(
        5, doc="retrieval expansion: new pairs any one image takes per round, at most: those "
        "predicted through the most verified common neighbours; the others wait for a later "
        "round", min=1,
    )  # fmt: skip
    expand_rounds: int = option(
        40, doc="retrieval expansion: rounds at most (it stops earlier when no predicted pair "
        "is left): enough for expand_pairs_per_round a round to reach the per-image bound",
        min=1,
    )  # fmt: skip
    window: int = option(
        5, doc="sequential: each image is matched with the next `window` ones", min=1
    )
    exhaustive_max_images: int = option(100, doc="auto: largest base matched exhaustively", min=2)
    jobs: int = option(
        1, doc="processes for extraction and matching (the artefact is the same for any number)",
        min=1,
    )  # fmt: skip
    executor: Literal["local", "dask"] = option(
        "local",
        doc="where extraction and matching run: local (this machine, `jobs` processes) or dask "
        "(a dask.distributed cluster at `scheduler`, or one of `jobs` processes started here)",
    )
    scheduler: str = option(
        "", doc="dask: the scheduler's address, tcp://HOST:PORT (empty: a cluster on this machine)"
    )
    checkpoint_pairs: int = option(
        100, doc="verified pairs per checkpoint chunk of an interrupted run", min=1
    )
    seed: int = option(0, doc="seed of the robust homography estimation")


# --- the graph artefact in memory --------------------------------------------------------


@dataclass
class ImageGraph:
    """``graph.h5`` in memory. Edge e joins ``edge_i[e] < edge_j[e]``."""

    names: list[str]
    #: (n, 2) int (width, height)
    sizes: np.ndarray
    #: (n, 3, 3) intrinsics
    K: np.ndarray
    edge_i: np.ndarray
    edge_j: np.ndarray
    inliers: np.ndarray
    weight: np.ndarray
    #: (E, 3, 3) pixel homographies mapping points of image j into image i
    i_G_j: np.ndarray
    #: (E, 3, 3) Euclidean homographies K_i⁻¹ i_G_j K_j
    i_H_j: np.ndarray
    #: (E + 1,) offsets into ``match_idx``
    match_offsets: np.ndarray
    #: (M, 2) [keypoint index in image i, keypoint index in image j] of every edge's inliers
    match_idx: np.ndarray
    edge_rule: str = ""
    #: statistics of every tested pair: i, j, tentative, inliers, accepted, reason
    pairs: dict[str, np.ndarray] = field(default_factory=dict)

    def matches(self, e: int) -> np.ndarray:
        """(m, 2) inlier keypoint indices of edge ``e`` ([in image i, in image j])."""
        return self.match_idx[self.match_offsets[e] : self.match_offsets[e + 1]]

    def to_networkx(self):
        """A networkx graph: nodes are image indices (attribute ``name``), edges carry
        ``weight``, ``inliers`` and ``edge`` (the edge index)."""
        import networkx as nx

        g = nx.Graph()
        for k, name in enumerate(self.names):
            g.add_node(k, name=name)
        for e in range(len(self.edge_i)):
            g.add_edge(
                int(self.edge_i[e]),
                int(self.edge_j[e]),
                weight=float(self.weight[e]),
                inliers=int(self.inliers[e]),
                edge=e,
            )
        return g

    @property
    def components(self) -> int:
        import networkx as nx

        return nx.number_connected_components(self.to_networkx())


def read_graph(path: Path) -> ImageGraph:
    """Read ``graph.h5`` (checks its schema and version)."""
    with open_artefact(path, GRAPH_SCHEMA) as f:
        n, e = f["nodes"], f["edges"]
        p = f["pairs"]
        return ImageGraph(
            names=read_str_list(n, "names"),
            sizes=n["image_size"][()],
            K=n["K"][()],
            edge_i=e["i"][()],
            edge_j=e["j"][()],
            inliers=e["inliers"][()],
            weight=e["weight"][()],
            i_G_j=e["i_G_j"][()],
            i_H_j=e["i_H_j"][()],
            match_offsets=e["match_offsets"][()],
            match_idx=e["match_idx"][()],
            edge_rule=str(f.attrs["edge_rule"]),
            pairs={
                "i": p["i"][()],
                "j": p["j"][()],
                "tentative": p["tentative"][()],
                "inliers": p["inliers"][()],
                "accepted": p["accepted"][()],
                "reason": np.array(read_str_list(p, "reason"), dtype=object),
            },
        )


# --- pair selection ----------------------------------------------------------------------


def select_pairs(names: list[str], feats, config) -> tuple[np.ndarray, str]:
    """(P, 2) int pairs i < j to match, sorted, and the mode used; ``feats`` is the
    :class:`~vismem.features.FeatureReader` of features.h5."""
    g: GraphConfig = config.graph
    n = len(names)
    mode = g.pairs
    if mode == "auto":
        mode = "exhaustive" if n <= g.exhaustive_max_images else "retrieval"
    if n < 2:
        return np.zeros((0, 2), np.int64), mode
    if mode == "exhaustive":
        i, j = np.triu_indices(n, 1)
        return np.stack([i, j], axis=1).astype(np.int64), mode
    if mode == "sequential":
        pairs = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + g.window))]
        return np.array(pairs, np.int64).reshape(-1, 2), mode
    from vismem.retrieval import VoteIndex

    m = g.retrieval_descriptors
    cfg = replace(config.index, kind=g.retrieval_index, ivf_nprobe=g.retrieval_nprobe, ivf_nlist=0)

    def head(nm):  # only the descriptors used are read
        return feats.descriptors(nm, m)

    index = VoteIndex.build([head(nm) for nm in names], names, cfg)
    chosen = set()
    b = bar("retrieve pairs", total=n)
    try:
        for i, nm in enumerate(names):
            ranked = [k for k, _ in index.query(head(nm)) if k != i]
            for k in ranked[: g.top_k]:
                chosen.add((min(i, k), max(i, k)))
            b.update()
    finally:
        b.close()
    return np.array(sorted(chosen), np.int64).reshape(-1, 2), mode


def pair_seed(seed: int, i: int, j: int) -> int:
    """The robust estimator's seed for pair (i, j): independent of the order of work."""
    return (seed * 1_000_003 + i * 65_537 + j) % 2_147_483_647


# --- the tasks (run by an executor: vismem.executors) -------------------------------------

_WORKER: dict = {}


def verify_pair(fa, fb, i: int, j: int, mcfg, seed: int) -> tuple:
    """Match and verify the pair (i, j): (i, j, i_G_j or NaNs, inlier indices, tentative,
    accepted, reason, seconds), the record of one tested pair."""
    from vismem.matching import match_pair

    pm = match_pair(fa, fb, fa.image_size, fb.image_size, mcfg, seed)
    G = np.full((3, 3), np.nan) if pm.a_G_b is None else np.asarray(pm.a_G_b, np.float64)
    return (
        i,
        j,
        G,
        pm.inliers_idx.astype(np.int32),
        pm.tentative,
        pm.accepted,
        pm.reason,
        (pm.seconds),
    )


def _extract_task(args):
    """(base.h5 path, name, features config): a worker of this machine reads the image."""
    import h5py

    from vismem.base import read_base_image

    base_path, name, fcfg = args
    with h5py.File(base_path, "r") as f:
        image = read_base_image(f, name)
    return _extract_image_task((name, image, fcfg))


def max_jobs() -> int:
    """The most worker processes build-graph starts: the cores this process may use (at least
    2, so that a one-core machine can still check that jobs do not change the result)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(2, cores)


def _extract_image_task(args):
    """(name, pixels, features config): the task that carries its image (a cluster)."""
    from vismem.features import extract
    from vismem.imageio import to_grey_u8

    name, image, fcfg = args
    return name, extract(to_grey_u8(image), fcfg)


def _worker_open(slot: str, path: str, opener):
    """This worker's handle ``opener(path)`` kept in ``slot``, reopened when the file at
    ``path`` is another one: the file itself, not only its name (a rerun may have replaced
    it)."""
    st = os.stat(path)
    key = (path, st.st_ino, st.st_mtime_ns)
    if _WORKER.get(f"{slot}_key") != key:
        if _WORKER.get(slot) is not None:
            _WORKER[slot].close()
        _WORKER.update({f"{slot}_key": key, slot: opener(path), f"{slot}_cache": {}})
    return _WORKER[slot]


def _worker_reader(features_path: str):
    """This worker's reader of ``features_path`` (the features it read last are kept)."""
    from vismem.features import FeatureReader

    return _worker_open("features", features_path, lambda p: FeatureReader(p, cache=256))


def _worker_image(base_path: str, name: str) -> np.ndarray:
    """The grey image ``name`` of ``base_path`` (the last few read are kept: a worker's
    pairs come in order, so most share an image with the one before)."""
    import h5py

    from vismem.base import read_base_image
    from vismem.imageio import to_grey_u8

    base = _worker_open("base", base_path, lambda p: h5py.File(p, "r"))
    images = _WORKER["base_cache"]
    if name not in images:
        if len(images) >= 16:
            images.pop(next(iter(images)))
        images[name] = to_grey_u8(read_base_image(base, name))
    return images[name]


def _match_task(args):
    """(features.h5 path, i, j, matching config, seed): a worker of this machine reads the two
    images' features."""
    features_path, i, j, mcfg, seed = args
    reader = _worker_reader(features_path)
    names = reader.names
    return verify_pair(reader[names[i]], reader[names[j]], i, j, mcfg, seed)


def _conflict_task(args):
    """(base.h5 path, features.h5 path, an accepted record, checks config, matching config,
    seed): its conflicting-observation check on a worker of this machine, which reads the two
    images and their features."""
    base_path, features_path, r, *cfgs = args
    reader = _worker_reader(features_path)
    names = reader.names
    return graph_checks.pair_verdict(
        r, lambda k: _worker_image(base_path, names[k]), lambda k: reader[names[k]], *cfgs
    )


def _conflict_chunk_task(args):
    """(accepted records, {node: grey image}, {node: Features}, checks config, matching
    config, seed): their checks on a cluster, with the data they need."""
    records, images, feats, *cfgs = args
    return [graph_checks.pair_verdict(r, images.get, feats.get, *cfgs) for r in records]


def _match_chunk_task(args):
    """(pairs with seeds, {image index: Features}, matching config): pairs verified on a
    cluster, with the features they need (Dask hands over the data of the futures)."""
    pairs, feats, mcfg = args
    return [verify_pair(feats[i], feats[j], i, j, mcfg, seed) for i, j, seed in pairs]


def _extracted(executor, base_path: Path, names: list[str], fcfg):
    """(name, Features) of every image, in name order, from ``executor``'s workers."""
    if executor.shares_files:
        tasks = [(str(base_path), nm, fcfg) for nm in names]
        yield from executor.map(_extract_task, tasks)
        return
    import h5py

    from vismem.base import read_base_image

    with h5py.File(base_path, "r") as f:
        # read lazily: the executor takes a window of tasks at a time
        tasks = ((nm, read_base_image(f, nm), fcfg) for nm in names)
        yield from executor.map(_extract_image_task, tasks)


def _verified(executor, features_path: Path, reader, todo: list, mcfg, seed: int, chunk: int):
    """The record of every pair of ``todo``, in order, from ``executor``'s workers."""
    if executor.shares_files:
        tasks = [(str(features_path), i, j, mcfg, pair_seed(seed, i, j)) for i, j in todo]
        yield from executor.map(_match_task, tasks, single_thread=True, chunksize=4)
        return
    # each image's features go to the cluster once; a task names the ones it needs
    used = sorted({k for p in todo for k in p})
    futures = {}
    for s in range(0, len(used), 64):  # a few images in this process's memory at a time
        batch = used[s : s + 64]
        sent = executor.scatter([reader[reader.names[k]] for k in batch])
        futures.update(zip(batch, sent, strict=True))
    chunks = [todo[s : s + chunk] for s in range(0, len(todo), chunk)]
    tasks = (
        ([(i, j, pair_seed(seed, i, j)) for i, j in c], {k: futures[k] for p in c for k in p}, mcfg)
        for c in chunks
    )
    for results in executor.map(_match_chunk_task, tasks):
        yield from results


def _conflicts(executor, ws: Workspace, reader, records: list, config) -> dict:
    """{(i, j): ConflictVerdict} of the accepted pairs of ``records``, from ``executor``'s
    workers (each depends on its pair alone: the same whatever the executor)."""
    todo = [r for r in records if r[5]]
    if not config.graph_checks.conflicting or not todo:
        return {}
    cfgs = (config.graph_checks, config.matching, config.graph.seed)
    if executor.shares_files:
        tasks = [(str(ws.base), str(ws.features), r, *cfgs) for r in todo]
        verdicts = executor.map(_conflict_task, tasks, single_thread=True, chunksize=4)
    else:
        verdicts = _conflicts_on_cluster(executor, ws, reader, todo, cfgs)
    out = {}
    b = bar("check overlaps", total=len(todo))
    try:
        for r, v in zip(todo, verdicts, strict=True):
            out[(r[0], r[1])] = v
            b.update()
    finally:
        b.close()
    return out


def _conflicts_on_cluster(executor, ws: Workspace, reader, todo: list, cfgs, chunk: int = 8):
    """The verdicts of ``todo`` from a cluster's workers: each image and its features go to
    the cluster once, a chunk of pairs at a time names the ones it needs."""
    import h5py

    from vismem.base import read_base_image
    from vismem.imageio import to_grey_u8

    used = sorted({k for r in todo for k in (r[0], r[1])})
    images, feats = {}, {}
    with h5py.File(ws.base, "r") as fb:
        for s in range(0, len(used), 64):  # a few images in this process's memory at a time
            batch = used[s : s + 64]
            grey = [to_grey_u8(read_base_image(fb, reader.names[k])) for k in batch]
            images.update(zip(batch, executor.scatter(grey), strict=True))
            sent = executor.scatter([reader[reader.names[k]] for k in batch])
            feats.update(zip(batch, sent, strict=True))
    chunks = [todo[s : s + chunk] for s in range(0, len(todo), chunk)]
    tasks = (
        (c, {k: images[k] for r in c for k in r[:2]}, {k: feats[k] for r in c for k in r[:2]},
         *cfgs)
        for c in chunks
    )  # fmt: skip
    for verdicts in executor.map(_conflict_chunk_task, tasks):
        yield from verdicts


# --- the checkpoint of an interrupted run ------------------------------------------------


class _Checkpoint:
    """Chunks of verified pairs in ``WS/graph.partial/``, valid for one exact job."""

    def __init__(self, folder: Path, key: str):
        self.folder = folder
        self.key = key
        self.done: dict[tuple[int, int], tuple] = {}
        self._pending: list[tuple] = []
        self._next = 0
        keyfile = folder / "key.txt"
        if folder.is_dir():
            if keyfile.is_file() and keyfile.read_text().strip() == key:
                self._load()
            else:
                logger.info("%s belongs to another configuration or base: discarded", folder)
                shutil.rmtree(folder)
        if not folder.is_dir():
            folder.mkdir(parents=True)
            tmp = folder / ".key.tmp"
            tmp.write_text(key)
            os.replace(tmp, keyfile)

    def _load(self) -> None:
        for p in sorted(self.folder.glob("chunk_*.npz")):
            with np.load(p, allow_pickle=False) as z:
                off = z["offsets"]
                for r in range(len(z["i"])):
                    res = (
                        int(z["i"][r]),
                        int(z["j"][r]),
                        z["G"][r],
                        z["inl"][off[r] : off[r + 1]],
                        int(z["tentative"][r]),
                        bool(z["accepted"][r]),
                        str(z["reason"][r]),
                        float(z["seconds"][r]),
                    )
                    self.done[(res[0], res[1])] = res
            self._next = max(self._next, int(p.stem.split("_")[1]) + 1)
        if self.done:
            logger.info("resuming: %d verified pairs read from %s", len(self.done), self.folder)

    def add(self, res: tuple, every: int) -> None:
        self.done[(res[0], res[1])] = res
        self._pending.append(res)
        if len(self._pending) >= every:
            self.flush()

    def flush(self) -> None:
        if not self._pending:
            return
        rs = self._pending
        lens = [len(r[3]) for r in rs]
        arrays = {
            "i": np.array([r[0] for r in rs], np.int64),
            "j": np.array([r[1] for r in rs], np.int64),
            "G": np.stack([r[2] for r in rs]),
            "offsets": np.concatenate([[0], np.cumsum(lens)]).astype(np.int64),
            "inl": np.concatenate([r[3] for r in rs]).reshape(-1, 2).astype(np.int32),
            "tentative": np.array([r[4] for r in rs], np.int64),
            "accepted": np.array([r[5] for r in rs], bool),
            "reason": np.array([r[6] for r in rs], dtype=str),
            "seconds": np.array([r[7] for r in rs], np.float64),
        }
        final = self.folder / f"chunk_{self._next:06d}.npz"
        tmp = self.folder / f".chunk_{self._next:06d}.tmp.npz"
        try:
            np.savez(tmp, **arrays)
            os.replace(tmp, final)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
        self._next += 1
        self._pending = []
        killpoints.reached("checkpoint-chunk")

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


# --- the stage ---------------------------------------------------------------------------


def _ingest(ws: Workspace, images_dir: Path, **kwargs) -> None:
    """``--images DIR``: ingest the folder as capture-base does, unless the base is already
    that folder."""
    from vismem.stages import capture_base

    if ws.base.exists():
        with open_artefact(ws.base, "vismem.base") as f:
            record = yaml.safe_load(str(f.attrs.get("config_yaml", ""))) or {}
        made_from = record.get("images_sha256") if isinstance(record, dict) else None
        if not images_dir.is_dir():
            raise BadInput(f"{images_dir}: not a folder. --images expects a folder of images.")
        if made_from is not None and made_from == capture_base.folder_digest(images_dir):
            logger.info("%s already holds the images of %s: reused", ws.base, images_dir)
            return
        # even with --overwrite, which replaces build-graph's own outputs, not the base
        raise BadInput(
            f"{ws.base} already exists and was not made from the images now in {images_dir} "
            "(another folder, or files added, removed or changed since). Rerun `vismem "
            f"capture-base -w {ws.root} --images {images_dir} --overwrite` first, drop --images "
            "to build the graph of that base, or choose another workspace."
        )
    capture_base.run_folder(ws.root, images_dir, **kwargs)


def _features_current(path: Path, base_sha: str, config_yaml: str) -> bool:
    if not path.exists():
        return False
    try:
        with open_artefact(path, "vismem.features") as f:
            inputs = json.loads(str(f.attrs.get("inputs_sha256", "{}")))
            return inputs.get("base") == base_sha and str(f.attrs["config_yaml"]) == config_yaml
    except BadInput:
        return False


def _graph_config_yaml(config) -> str:
    """The resolved config stored in graph.h5: everything that changes its content (the
    number of jobs and the checkpoint size do not; jobs is recorded under ``timing``)."""
    plain = yaml.safe_load(
        config.to_yaml(["features", "matching", "graph", "index", "graph_checks"])
    )
    for runtime_only in ("jobs", "checkpoint_pairs", "executor", "scheduler"):
        plain["graph"].pop(runtime_only, None)
    return yaml.safe_dump(plain, sort_keys=False, default_flow_style=None)


@locks_workspace
def run(
    config,
    workspace: Path,
    *,
    images_dir: Path | None = None,
    intrinsics: Path | None = None,
    fov_deg: float | None = None,
    skip_bad: bool = False,
    overwrite: bool = False,
) -> Path:
    """Build ``features.h5`` and ``graph.h5`` in ``workspace``; returns the graph's path."""
    from vismem.base import read_base
    from vismem.executors import make_executor
    from vismem.features import (
        FEATURES_SCHEMA,
        FeatureReader,
        begin_features,
        write_image_features,
    )
    from vismem.matching import check_homography  # noqa: F401  (import errors early)

    t0 = time.perf_counter()
    ws = Workspace(workspace)
    check_writable(ws.graph, overwrite)
    if images_dir is None and not ws.base.exists():
        raise BadInput(
            f"{ws.base} does not exist. Make the base first with `vismem capture-base -w "
            f"{ws.root} --config CONFIG` (or --images DIR), or pass --images DIR here."
        )
    g: GraphConfig = config.graph
    jobs = g.jobs
    if jobs > max_jobs() and not g.scheduler:
        raise BadInput(
            f"--jobs {jobs} (graph.jobs): at most {max_jobs()}, the number of cores this process "
            "may use; more processes only compete for them and each holds the features in memory."
        )
    executor = make_executor(g.executor, jobs, g.scheduler or None)
    try:
        executor.start()  # the workers start up while the base is read
        if images_dir is not None:
            _ingest(ws, Path(images_dir), intrinsics=intrinsics, fov_deg=fov_deg, skip_bad=skip_bad)
        base = read_base(ws.base, images=False)
        base_sha = file_sha256(ws.base)
        names = base.names
    except BaseException as e:
        executor.__exit__(type(e), e, e.__traceback__)
        raise

    with executor:
        # 1. features, written to disk as they come back: neither a Python list of them nor
        # the file is held in memory (write_artefact writes its temporary file as it goes)
        fyaml = config.to_yaml(["features"])
        if not overwrite and _features_current(ws.features, base_sha, fyaml):
            logger.info("%s is up to date: reused", ws.features)
        else:
            check_writable(ws.features, overwrite)
            b = bar("extract features", total=len(names))
            try:
                with write_artefact(
                    ws.features,
                    FEATURES_SCHEMA,
                    config_yaml=fyaml,
                    inputs={"base": ws.base},
                    overwrite=True,
                ) as f:
                    images = begin_features(f, names, config.features)
                    for name, ft in _extracted(executor, ws.base, names, config.features):
                        if len(ft) == 0:
                            logger.warning(
                                "image %s has no interest point (blank or textureless?): it "
                                "stays an isolated node of the graph",
                                name,
                            )
                        write_image_features(images, name, ft, config.features)
                        f.check_written()  # a full disk stops the extraction now, not at the end
                        b.update()
            finally:
                b.close()
        with FeatureReader(ws.features) as reader:
            if reader.names != names:
                raise BadInput(
                    f"{ws.features} does not list the images of {ws.base}; pass --overwrite."
                )

            # 2. pairs
            pairs, mode = select_pairs(names, reader, config)
            gyaml = _graph_config_yaml(config)
            key = text_sha256(
                "\n".join(
                    [__version__, base_sha, gyaml, hashlib.sha256(pairs.tobytes()).hexdigest()]
                )
            )
            ckpt = _Checkpoint(ws.root / "graph.partial", key)
            expansion = _expansion(mode, base, names, g)
            rounds, verdicts = [], {}
            while len(pairs):
                _verify_round(executor, ws.features, reader, pairs, ckpt, config, len(rounds))
                rounds.append(len(pairs))
                if expansion is None:
                    break
                done = [ckpt.done[(int(i), int(j))] for i, j in pairs]
                # an edge predicts only once it survived the check of its own overlap: a
                # repeated photo's false edges would otherwise predict the whole base
                verdicts.update(_conflicts(executor, ws, reader, done, config))
                expansion.add(_checked_record(r, verdicts) for r in done)
                if len(rounds) > g.expand_rounds:
                    break
                pairs = expansion.next_pairs()
            tested = sorted(expansion.tested) if expansion is not None else pairs.tolist()
            results = [ckpt.done[(int(i), int(j))] for i, j in tested]
            # the conflicting-observation check of every accepted pair, on the executor too
            rest = [r for r in results if (r[0], r[1]) not in verdicts]
            verdicts.update(_conflicts(executor, ws, reader, rest, config))
    # the graph as a whole against false edges from repeated content (vismem.graph_checks)
    results, checks = graph_checks.apply_to_pairs(
        results, ws.base, ws.features, names, config, known=verdicts
    )

    # 3. graph.h5
    with write_artefact(
        ws.graph,
        GRAPH_SCHEMA,
        config_yaml=gyaml,
        inputs={"base": ws.base, "features": ws.features},
        overwrite=overwrite,
    ) as f:
        _write_graph(f, base, names, results, mode, config, jobs, time.perf_counter() - t0)
        if expansion is not None:
            f.attrs["pairs_rounds"] = np.array(rounds, np.int64)
        graph_checks.write_checks(f, checks, config.graph_checks)
    ckpt.remove()
    logger.info("wrote %s", ws.graph)
    return ws.graph


def _expansion(mode: str, base, names: list[str], g: GraphConfig):
    """The expansion through verified neighbours of ``--pairs retrieval`` (None: the
    pairs of the mode are all there is)."""
    if mode != "retrieval" or not g.expand:
        return None
    from vismem.pair_expansion import Expansion

    return Expansion(
        np.array([base.size(nm) for nm in names], np.float64),
        min_inliers=g.expand_min_inliers,
        min_overlap=g.expand_min_overlap,
        max_pairs_per_image=g.expand_max_pairs_per_image,
        pairs_per_round=g.expand_pairs_per_round,
    )


def _checked_record(r: tuple, verdicts: dict) -> tuple:
    """A verified pair's record after its conflicting-observation check, if it had one."""
    v = verdicts.get((r[0], r[1]))
    return r if v is None else (r[0], r[1], v.G, v.inliers, r[4], v.accepted, v.reason)


def _verify_round(executor, features_path, reader, pairs, ckpt, config, round_no: int) -> None:
    """Verify the pairs not yet in the checkpoint (a resumed run skips the others)."""
    todo = [(int(i), int(j)) for i, j in pairs if (int(i), int(j)) not in ckpt.done]
    b = bar("match pairs" if round_no == 0 else f"match pairs (round {round_no + 1})",
            total=len(pairs))  # fmt: skip
    b.update(len(pairs) - len(todo))
    try:
        verified = _verified(
            executor, features_path, reader, todo, config.matching, config.graph.seed, chunk=8
        )
        for res in verified:
            ckpt.add(res, config.graph.checkpoint_pairs)
            b.update()
    finally:
        b.close()
        with contextlib.suppress(Exception):
            ckpt.flush()


def edge_rule_text(mcfg) -> str:
    rule = f"inliers >= {mcfg.min_inliers} of a robust homography ({mcfg.homography_method}, "
    rule += f"{mcfg.ransac_threshold_px:g} px)"
    if mcfg.sanity_check:
        rule += (
            "; homography orientation-preserving, singular-value ratio >= "
            f"{mcfg.min_singular_ratio:g}, frame area ratio within {mcfg.max_area_ratio:g}x"
        )
    return rule + "; weight = 1 / inliers"


def _write_graph(f, base, names, results, mode, config, jobs, seconds) -> None:
    n = len(names)
    nodes = f.create_group("nodes")
    write_str_list(nodes, "names", names)
    nodes.create_dataset("image_size", data=np.array([base.size(nm) for nm in names], np.int64))
    nodes.create_dataset("K", data=np.array([base.K[nm] for nm in names], np.float64))
    f.attrs["edge_rule"] = edge_rule_text(config.matching)
    f.attrs["pairs_mode"] = mode
    f.attrs["min_inliers"] = config.matching.min_inliers
    f.attrs["sanity_check"] = config.matching.sanity_check

    acc = [r for r in results if r[5]]
    Ks = np.array([base.K[nm] for nm in names], np.float64).reshape(n, 3, 3)
    e = f.create_group("edges")
    ei = np.array([r[0] for r in acc], np.int64)
    ej = np.array([r[1] for r in acc], np.int64)
    inl = np.array([len(r[3]) for r in acc], np.int64)
    G = np.array([r[2] for r in acc], np.float64).reshape(-1, 3, 3)
    H = np.array([np.linalg.inv(Ks[i]) @ g @ Ks[j] for i, j, g in zip(ei, ej, G, strict=True)])
    e.create_dataset("i", data=ei)
    e.create_dataset("j", data=ej)
    e.create_dataset("inliers", data=inl)
    e.create_dataset("weight", data=1.0 / np.maximum(inl, 1).astype(np.float64))
    e.create_dataset("i_G_j", data=G)
    e.create_dataset("i_H_j", data=H.reshape(-1, 3, 3))
    e.create_dataset("match_offsets", data=np.concatenate([[0], np.cumsum(inl)]).astype(np.int64))
    e.create_dataset(
        "match_idx",
        data=np.concatenate([r[3] for r in acc] or [np.zeros((0, 2))]).astype(np.int32),
    )
    e.attrs["note"] = (
        "edge k joins nodes i[k] < j[k]; i_G_j maps pixels of image j into image i; "
        "match_idx[match_offsets[k]:match_offsets[k+1]] = [keypoint in i, keypoint in j] "
        "(indices into features.h5)"
    )
    p = f.create_group("pairs")
    p.create_dataset("i", data=np.array([r[0] for r in results], np.int64))
    p.create_dataset("j", data=np.array([r[1] for r in results], np.int64))
    p.create_dataset("tentative", data=np.array([r[4] for r in results], np.int64))
    p.create_dataset("inliers", data=np.array([len(r[3]) for r in results], np.int64))
    p.create_dataset("accepted", data=np.array([r[5] for r in results], bool))
    write_str_list(p, "reason", [r[6] for r in results])
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(zip(ei.tolist(), ej.tolist(), strict=True))
    f.attrs["components"] = nx.number_connected_components(g)
    # the only content that depends on the machine and the run
    t = f.create_group("timing")
    t.attrs["jobs"] = jobs
    t.attrs["executor"] = config.graph.executor
    t.attrs["seconds"] = seconds
    t.create_dataset("pair_seconds", data=np.array([r[7] for r in results], np.float64))


def summary(path: Path, seconds: float | None = None) -> dict:
    """The ``--json`` summary of a written graph."""
    with open_artefact(path, GRAPH_SCHEMA) as f:
        rounds = f.attrs.get("pairs_rounds")
        return {
            "stage": "build-graph",
            "graph": str(path),
            "images": len(read_str_list(f["nodes"], "names")),
            "pairs_tested": int(len(f["pairs"]["i"])),
            "edges": int(len(f["edges"]["i"])),
            "components": int(f.attrs["components"]),
            "rejected_conflicting": int(f.attrs.get("rejected_conflicting", 0)),
            "rejected_loops": int(f.attrs.get("rejected_loops", 0)),
            **({} if rounds is None else {"pairs_rounds": [int(x) for x in rounds]}),
            "seconds": round(
                float(seconds if seconds is not None else f["timing"].attrs["seconds"]), 3
            ),
        }
