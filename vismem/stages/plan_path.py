"""Stage ``plan-path`` (paper §II-B, §II-C, §III-A): link the initial and desired images to
the image graph and extract the image path ψ0 … ψN with everything the controller needs.

1. retrieve the top-k base images of each request image (the index's k-NN vote);
2. robustly match each request image with its candidates (build-graph's matcher and
   edge rule) and join it to the graph through those that pass;
3. Dijkstra over weights 1 / inliers from ψ0 = initial to ψN = desired;
4. for each consecutive pair, the matching set M_i and ``i_G_{i+1}`` re-estimated on
   its inliers; point identities across the path; ``0_H_k`` for every k.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import networkx as nx
import numpy as np
import yaml

from vismem.artefacts import check_inputs, check_writable, open_artefact, write_artefact
from vismem.config import Config, config_from_yaml
from vismem.errors import BadInput, ConfigError, TaskFailed
from vismem.geometry import apply_homography, euclidean_from_pixel, refine_homography
from vismem.lock import claim, locks_workspace
from vismem.log import logger
from vismem.options import from_mapping, option
from vismem.path import ImagePath, PathImage, PathPair
from vismem.path_io import write_path
from vismem.sim.views import ViewSpec
from vismem.workspace import Workspace


@dataclass(frozen=True)
class PlanConfig:
    """How request images are joined to the graph."""

    top_k: int = option(
        5, doc="base images retrieved for each request image and matched robustly", min=1
    )
    rotate_images: tuple[str, ...] = option(
        (),
        doc="experiment B: 'INDEX:DEGREES' replaces path image INDEX (1 … N-1) by its "
        "in-plane rotation about the principal point, points and homographies alike",
    )
    seed: int = option(0, doc="seed of the robust estimation (and of simulated request images)")
    verify_path: bool = option(
        True, doc="check the path before writing it: composed homographies against direct "
        "matches between non-consecutive overlapping path images; an inconsistent edge is "
        "removed and the path planned again",
    )  # fmt: skip
    verify_error_px: float = option(
        8.0, doc="a span of the path is consistent when its composed homography moves the "
        "direct matches by at most this (median)", unit="px", min=0.1,
    )  # fmt: skip
    verify_min_overlap: float = option(
        0.1, doc="spans whose predicted overlap covers less of the first image are not tested",
        min=0.0, max=1.0,
    )  # fmt: skip
    verify_min_keypoints: int = option(
        150, doc="two path images that do not match at all are an inconsistent span when "
        "each has this many interest points where the path says they overlap", min=1,
    )  # fmt: skip
    verify_max_removals: int = option(
        10, doc="edges removed at most before plan-path gives up on a consistent path", min=0
    )
    warn_error_px: float = option(
        10.0, doc="simulated tasks: warn when the ground-truth prediction error of the path "
        "(median) exceeds this", unit="px", min=0.0,
    )  # fmt: skip

    def rotations(self, where: str = "plan.rotate_images") -> dict[int, float]:
        out = {}
        for k, item in enumerate(self.rotate_images):
            try:
                index, angle = item.split(":")
                out[int(index)] = float(angle)
                if not math.isfinite(out[int(index)]):
                    raise ValueError(angle)
            except ValueError:
                raise ConfigError(
                    f"{where}[{k}]: expected 'INDEX:DEGREES' such as '1:180', got {item!r}."
                ) from None
        return out

    def validate(self, where: str) -> None:
        self.rotations(f"{where}.rotate_images")


@dataclass(frozen=True)
class TaskConfig:
    """The simulated task: the camera poses of the initial and desired images."""

    name: str = option("paper", doc="task name: the path is written to paths/<name>.h5")
    initial: ViewSpec = option(
        default_factory=lambda: ViewSpec(xyz=(-0.24, 0.14, 0.30), yaw_deg=0.0),
        doc="initial camera view (its image is ψ0)",
    )
    desired: ViewSpec = option(
        default_factory=lambda: ViewSpec(xyz=(0.24, 0.14, 0.30), yaw_deg=0.0),
        doc="desired camera view (its image is ψN)",
    )


@dataclass
class RequestImage:
    name: str
    image: np.ndarray  # grey uint8
    K: np.ndarray
    source: str
    w_T_c: np.ndarray | None = None  # ground truth, simulated requests only


# --- request images ----------------------------------------------------------------------------


def simulated_requests(config: Config, base_scene_yaml: str) -> tuple[RequestImage, RequestImage]:
    """Render the task's initial and desired images in the base's world."""
    from vismem.sim.render import Renderer
    from vismem.sim.scene import Scene

    if not base_scene_yaml:
        raise BadInput(
            "the workspace's base.h5 was read from a folder of real images, so there is no "
            "simulated scene to render the task in: pass --initial IMG --desired IMG instead."
        )
    world = config_from_yaml(base_scene_yaml)
    config.check_same_world(world, Path("base.h5"))
    renderer = Renderer(Scene.from_config(world.scene), world.camera)
    rng = np.random.default_rng(config.plan.seed + 7919)
    out = []
    for label, view in (("initial", config.task.initial), ("desired", config.task.desired)):
        w_T_c = view.w_T_c()
        out.append(
            RequestImage(label, renderer.render(w_T_c, rng=rng), world.camera.K, "sim", w_T_c)
        )
    return out[0], out[1]


def file_request(
    label: str, path: Path, intrinsics: Path | None, fov_deg: float | None
) -> RequestImage:
    from vismem.imageio import read_image, to_grey_u8
    from vismem.stages.capture_base import K_from_fov, intrinsics_for, read_intrinsics_file

    image = to_grey_u8(read_image(path))
    h, w = image.shape
    if intrinsics is not None:
        K = intrinsics_for(read_intrinsics_file(intrinsics), Path(path).stem, w, h)
    else:
        if fov_deg is None:
            logger.warning(
                "%s: no --intrinsics, assuming a 60 degree horizontal field of view", path
            )
        K = K_from_fov(w, h, fov_deg or 60.0)
    return RequestImage(label, image, K, str(path))


# --- joining the graph ---------------------------------------------------------------------------


def _unique_matches(idx: np.ndarray) -> np.ndarray:
    """Keep each keypoint at most once on each side (the first, i.e. the best, match)."""
    idx = np.asarray(idx, np.int64).reshape(-1, 2)
    _, first_a = np.unique(idx[:, 0], return_index=True)
    idx = idx[np.sort(first_a)]
    _, first_b = np.unique(idx[:, 1], return_index=True)
    return idx[np.sort(first_b)]


def refine_pair(uv_a: np.ndarray, uv_b: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares ``a_G_b`` on inliers and its RMS transfer error in pixels."""
    G, _ = cv2.findHomography(uv_b.astype(np.float64), uv_a.astype(np.float64), 0)
    if G is None:
        raise TaskFailed("a pair of the path has a degenerate homography on its inliers.")
    # OpenCV's least squares is algebraic; the transfer error is what the controller feels
    G = refine_homography(uv_a, uv_b, G / G[2, 2])
    err = float(np.sqrt(np.mean(np.sum((apply_homography(G, uv_b) - uv_a) ** 2, axis=1))))
    return G, err


def rotation_about(K: np.ndarray, angle_deg: float) -> np.ndarray:
    """Pixel map rotating an image by ``angle_deg`` about its principal point."""
    cx, cy = K[0, 2], K[1, 2]
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    T = np.array([[1, 0, cx], [0, 1, cy], [0, 0, 1.0]])
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return T @ R @ np.linalg.inv(T)


def camera_rotation_for_image_rotation(K: np.ndarray, angle_deg: float) -> np.ndarray:
    """The camera motion ``c_T_c'`` whose image is the in-plane rotation by ``angle_deg``.

    Rotating the image by θ about the principal point is (for square pixels) the
    camera turning by −θ about its optical axis.
    """
    a = -math.radians(angle_deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return T


def apply_rotations(
    path: ImagePath, keypoint_ids: list[np.ndarray], rotations: dict[int, float], gt
) -> None:
    """Experiment B: replace path images by their in-plane rotations, consistently."""
    for i, angle in sorted(rotations.items()):
        if not 1 <= i <= path.N - 1:
            raise BadInput(
                f"--rotate-image {i}:{angle:g}: only intermediate images 1 … {path.N - 1} of "
                f"this path of {path.N + 1} images can be rotated."
            )
        im = path.images[i]
        A = rotation_about(im.K, angle)
        w, h = im.size
        im.image = cv2.warpAffine(
            im.image, A[:2], (w, h), flags=cv2.INTER_LINEAR, borderValue=int(np.median(im.image))
        )
        uv = apply_homography(A, im.points_uv)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        im.points_uv = uv
        A_inv = np.linalg.inv(A)
        prev, nxt = path.pairs[i - 1], path.pairs[i]
        prev.i_G_ip1 = prev.i_G_ip1 @ A_inv
        nxt.i_G_ip1 = A @ nxt.i_G_ip1
        for pair in (prev, nxt):
            pair.i_G_ip1 /= pair.i_G_ip1[2, 2]
        prev.i_H_ip1 = euclidean_from_pixel(prev.i_G_ip1, path.images[i - 1].K, im.K)
        nxt.i_H_ip1 = euclidean_from_pixel(nxt.i_G_ip1, im.K, path.images[i + 1].K)
        if not inside.all():  # corners cut by the rotation: drop the points that left
            keep = np.flatnonzero(inside)
            remap = -np.ones(len(inside), np.int64)
            remap[keep] = np.arange(len(keep))
            im.points_uv, im.point_ids = im.points_uv[keep], im.point_ids[keep]
            keypoint_ids[i] = keypoint_ids[i][keep]
            ok = inside[prev.idx_ip1]
            prev.idx_i, prev.idx_ip1 = prev.idx_i[ok], remap[prev.idx_ip1[ok]]
            ok = inside[nxt.idx_i]
            nxt.idx_i, nxt.idx_ip1 = remap[nxt.idx_i[ok]], nxt.idx_ip1[ok]
        if gt is not None:
            gt[i] = gt[i] @ camera_rotation_for_image_rotation(im.K, angle)
        path.meta.setdefault("rotated", {})[str(i)] = angle


def assemble_path(
    names: list[str],
    images: list[np.ndarray],
    Ks: list[np.ndarray],
    keypoints: list[np.ndarray],
    matches: list[np.ndarray],
) -> tuple[ImagePath, list[np.ndarray]]:
    """Build the path from the keypoints of each image and the matches of each pair.

    ``matches[i]`` is (M, 2) keypoint indices (in image i, in image i+1). A point of
    ψ_i matched in M_{i-1} and in M_i is one 3D point P_j: identities follow chains
    of matches, so equal ``point_ids`` in two path images are the same scene point.
    """
    n = len(names)
    matches = [_unique_matches(m) for m in matches]
    # I_i: the keypoints of image i used by M_{i-1} or M_i, in keypoint order
    used = []
    for i in range(n):
        ids = []
        if i > 0:
            ids.append(matches[i - 1][:, 1])
        if i < n - 1:
            ids.append(matches[i][:, 0])
        used.append(np.unique(np.concatenate(ids)) if ids else np.zeros(0, np.int64))
    local = [{int(k): j for j, k in enumerate(u)} for u in used]
    # chains of matches give the 3D point identities, left to right
    point_ids = [np.full(len(u), -1, np.int64) for u in used]
    next_id = 0
    for i in range(n):
        for j in range(len(used[i])):
            if point_ids[i][j] < 0:
                point_ids[i][j] = next_id
                next_id += 1
        if i < n - 1:
            for a, b in matches[i]:
                point_ids[i + 1][local[i + 1][int(b)]] = point_ids[i][local[i][int(a)]]
    path_images = [
        PathImage(
            name=names[i],
            image=images[i],
            K=np.asarray(Ks[i], float),
            points_uv=np.asarray(keypoints[i], float)[used[i]].reshape(-1, 2),
            point_ids=point_ids[i],
        )
        for i in range(n)
    ]
    pairs = []
    for i in range(n - 1):
        idx_i = np.array([local[i][int(a)] for a in matches[i][:, 0]], np.int64)
        idx_ip1 = np.array([local[i + 1][int(b)] for b in matches[i][:, 1]], np.int64)
        uv_a = path_images[i].points_uv[idx_i]
        uv_b = path_images[i + 1].points_uv[idx_ip1]
        G, err = refine_pair(uv_a, uv_b)
        pairs.append(
            PathPair(
                idx_i=idx_i,
                idx_ip1=idx_ip1,
                i_G_ip1=G,
                i_H_ip1=euclidean_from_pixel(G, path_images[i].K, path_images[i + 1].K),
                reprojection_error_px=err,
            )
        )
    return ImagePath(path_images, pairs), used


def composition_error_px(path: ImagePath, w_T_c: np.ndarray) -> dict[str, float]:
    """Evaluation only: ψN's points predicted into ψ0 by composed homographies vs the truth."""
    from vismem.sim.camera import plane_homography

    zero, last = path.images[0], path.images[-1]
    true_G = plane_homography(zero.K, w_T_c[0], last.K, w_T_c[-1])
    pred = apply_homography(path.i_G_k(0, path.N), last.points_uv)
    truth = apply_homography(true_G, last.points_uv)
    err = np.linalg.norm(pred - truth, axis=1)
    return {
        "median": float(np.median(err)),
        "p95": float(np.percentile(err, 95)),
        "max": float(err.max()),
    }


def _no_path_message(G: nx.Graph, init_links: list, des_links: list) -> str:
    if not init_links and not des_links:
        return (
            "no image path: neither the initial nor the desired image matched any of its "
            "retrieved base images under the edge rule."
        )
    if not init_links:
        return (
            "no image path: the initial image matched none of its retrieved base images "
            "under the edge rule (is it a view of the base's scene?)."
        )
    if not des_links:
        return (
            "no image path: the desired image matched none of its retrieved base images "
            "under the edge rule (is it a view of the base's scene?)."
        )
    a = nx.node_connected_component(G, "initial")
    b = nx.node_connected_component(G, "desired")
    return (
        "no image path: both request images matched the base, but they lie in different "
        f"components of the graph (the initial image's has {len(a) - 1} base images, the "
        f"desired image's {len(b) - 1}); add base images that overlap both regions."
    )


def _verify(path, names, keypoints, direct_matches, plan: PlanConfig):
    """(a, b, why) of the path edge to remove, or None when the path is consistent."""
    from vismem.path_checks import UNKNOWN, inconsistent_edge

    def correspondences(a: int, b: int):
        m = direct_matches(names[a], names[b])
        if m is None or m is UNKNOWN:
            return m
        return keypoints(names[a])[m[:, 0]], keypoints(names[b])[m[:, 1]]

    verdict = inconsistent_edge(
        path,
        correspondences,
        error_px=plan.verify_error_px,
        min_overlap=plan.verify_min_overlap,
        keypoints=lambda k: keypoints(names[k]),
        min_keypoints=plan.verify_min_keypoints,
    )
    if verdict.blamed is None:
        return None
    k = verdict.blamed
    bad = [s for s in verdict.spans if not s.consistent and s.a <= k < s.b]
    worst = max(bad, key=lambda s: s.error_px)
    by = (
        "which do not match at all"
        if worst.error_px == float("inf")
        else (f"by {worst.error_px:.1f} px")
    )
    why = (
        f"{len(bad)} span(s) of the path over it disagree with their images' direct matches, "
        f"worst ψ{worst.a}–ψ{worst.b} {by}"
    )
    return names[k], names[k + 1], why


@locks_workspace(shared=True)
def run(
    config: Config,
    workspace: Path,
    *,
    initial: Path | None = None,
    desired: Path | None = None,
    intrinsics: Path | None = None,
    fov_deg: float | None = None,
    task: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Plan the image path of a task into ``workspace/paths/<task>.h5`` and return its path."""
    from vismem.base import read_base
    from vismem.features import extract, read_features
    from vismem.graph_checks import (
        REASON_CONFLICTING,
        REASON_LOOPS,
        GraphChecksConfig,
        overlap_agreement,
    )
    from vismem.matching import MatchConfig, match_pair
    from vismem.path_checks import UNKNOWN
    from vismem.stages.build_graph import read_graph
    from vismem.stages.index import open_index

    ws = Workspace(workspace)
    rotations = config.plan.rotations()
    if (initial is None) != (desired is None):
        raise BadInput("give both --initial IMG and --desired IMG, or neither (simulated task).")
    simulated = initial is None
    if task is None:
        task = config.task.name if simulated else "task"
    if not task or "/" in task:
        raise BadInput(f"--task {task!r}: expected a plain name for paths/<task>.h5.")
    out = ws.path(task)
    check_writable(out, overwrite)
    claim(ws.root, out)

    check_inputs(ws.graph, "vismem.graph", {"base": ws.base, "features": ws.features})
    check_inputs(ws.index, "vismem.index", {"features": ws.features})
    base = read_base(ws.base)
    _, base_features, feature_cfg = read_features(ws.features)
    graph = read_graph(ws.graph)
    index = open_index(ws.index)
    # the request images are matched exactly as build-graph matched the base
    with open_artefact(ws.graph, "vismem.graph") as f:
        stored = yaml.safe_load(str(f.attrs["config_yaml"])) or {}
    match_cfg = from_mapping(MatchConfig, stored.get("matching", {}), "matching")

    if simulated:
        req_init, req_des = simulated_requests(config, base.scene_yaml)
    else:
        req_init = file_request("initial", initial, intrinsics, fov_deg)
        req_des = file_request("desired", desired, intrinsics, fov_deg)

    G = nx.Graph()
    G.add_nodes_from(graph.names)
    for e in range(len(graph.edge_i)):
        G.add_edge(
            graph.names[graph.edge_i[e]], graph.names[graph.edge_j[e]], weight=graph.weight[e]
        )
    links: dict[str, dict[str, np.ndarray]] = {}
    neighbours: dict[str, list[str]] = {}
    req_features = {}
    for req in (req_init, req_des):
        f_req = extract(req.image, feature_cfg)
        req_features[req.name] = f_req
        ranked = index.votes.query(f_req.descriptors, top=config.plan.top_k)
        neighbours[req.name] = [index.names[i] for i, _ in ranked]
        links[req.name] = {}
        G.add_node(req.name)
        for rank, (img_id, _votes) in enumerate(ranked):
            name = index.names[img_id]
            pm = match_pair(
                f_req,
                base_features[name],
                req.image.shape[::-1],
                base.size(name),
                match_cfg,
                seed=config.plan.seed + rank,
            )
            if pm.accepted:
                links[req.name][name] = pm.inliers_idx
                G.add_edge(req.name, name, weight=1.0 / pm.inliers)
    init_links, des_links = list(links["initial"]), list(links["desired"])
    summary = {
        "stage": "plan-path",
        "task": task,
        "initial_neighbours": neighbours["initial"],
        "desired_neighbours": neighbours["desired"],
    }
    edge_of = {
        (int(i), int(j)): e for e, (i, j) in enumerate(zip(graph.edge_i, graph.edge_j, strict=True))
    }

    def keypoints(name):
        return (req_features[name] if name in req_features else base_features[name]).keypoints_uv

    def stored_matches(a: str, b: str) -> np.ndarray | None:
        """Inlier keypoint pairs [in a, in b] already known: a request link or a graph edge."""
        if a in links:
            return links[a].get(b)
        if b in links:
            m = links[b].get(a)
            return None if m is None else m[:, ::-1]
        i, j = graph.names.index(a), graph.names.index(b)
        e = edge_of.get((min(i, j), max(i, j)))
        if e is None:
            return None
        return graph.matches(e) if i < j else graph.matches(e)[:, ::-1]

    reqs = {"initial": req_init, "desired": req_des}

    matched_now: dict[tuple[str, str], np.ndarray | None] = {}
    # build-graph's checks, as it ran them: a pair they rejected matched through repeated
    # content, so its matches say nothing about the path (neither for nor against it)
    checks_cfg = from_mapping(GraphChecksConfig, stored.get("graph_checks", {}), "graph_checks")
    refuted = {
        (int(min(i, j)), int(max(i, j)))
        for i, j, ok, why in zip(
            graph.pairs["i"], graph.pairs["j"], graph.pairs["accepted"], graph.pairs["reason"],
            strict=True,
        )
        if not ok and why in (REASON_CONFLICTING, REASON_LOOPS)
    }  # fmt: skip

    def grey(name: str) -> np.ndarray:
        return reqs[name].image if name in reqs else base.grey(name)

    def conflicting(a: str, b: str, m: np.ndarray) -> bool:
        """build-graph's conflicting-observation rule on a match it never checked."""
        if not checks_cfg.conflicting or len(m) < 4:
            return False
        uv_a, uv_b = keypoints(a)[m[:, 0]], keypoints(b)[m[:, 1]]
        G_ab, _ = refine_pair(uv_a, uv_b)
        return overlap_agreement(grey(a), grey(b), G_ab, uv_a, checks_cfg).conflicting(checks_cfg)

    def direct_matches(a: str, b: str):
        """The two images' own inlier matches: a graph edge's, or a request link's or a
        match made now under the edge rule that passes build-graph's conflicting-observation
        rule; None when they do not match (or for an edge removed as inconsistent: its
        matches are what was wrong); UNKNOWN when they match only through repeated
        content (build-graph's checks rejected the pair, or the rule rejects the match)."""
        if {a, b} in [set(r[:2]) for r in removed]:
            return None
        if (a, b) in matched_now:
            return matched_now[(a, b)]
        m = stored_matches(a, b)
        if a not in reqs and b not in reqs:
            i, j = graph.names.index(a), graph.names.index(b)
            if m is not None:
                return m  # a graph edge: build-graph's checks passed it
            if (min(i, j), max(i, j)) in refuted:
                return UNKNOWN
        if m is None:
            fa = req_features[a] if a in req_features else base_features[a]
            fb = req_features[b] if b in req_features else base_features[b]
            size = {n: reqs[n].image.shape[::-1] if n in reqs else base.size(n) for n in (a, b)}
            pm = match_pair(fa, fb, size[a], size[b], match_cfg, seed=config.plan.seed)
            m = pm.inliers_idx if pm.accepted else None
        if m is not None and conflicting(a, b, m):
            m = UNKNOWN
        matched_now[(a, b)] = m
        return m

    removed: list[list] = []
    while True:
        try:
            names = nx.dijkstra_path(G, "initial", "desired", weight="weight")
        except nx.NetworkXNoPath:
            message = _no_path_message(G, init_links, des_links)
            if removed:
                message += f" ({len(removed)} inconsistent edge(s) were removed first.)"
            raise TaskFailed(message, {**summary, "edges_removed": removed}) from None
        images = [reqs[n].image if n in reqs else base.grey(n) for n in names]
        Ks = [reqs[n].K if n in reqs else base.K[n] for n in names]
        kps = [keypoints(n) for n in names]
        matches = [stored_matches(a, b) for a, b in zip(names[:-1], names[1:], strict=True)]
        path, used = assemble_path(names, images, Ks, kps, matches)
        if not config.plan.verify_path:
            break
        blamed = _verify(path, names, keypoints, direct_matches, config.plan)
        if blamed is None:
            break
        a, b, why = blamed
        G.remove_edge(a, b)
        removed.append([a, b, why])
        logger.warning("plan-path: edge %s – %s removed (%s); planning again", a, b, why)
        if len(removed) > config.plan.verify_max_removals:
            raise TaskFailed(
                f"no consistent image path: {len(removed)} inconsistent edges removed "
                f"(plan.verify_max_removals = {config.plan.verify_max_removals}) and the path "
                "still disagrees with its images' direct matches; the graph holds false edges "
                "(repeated content?).",
                {**summary, "edges_removed": removed},
            )
    cost = float(nx.path_weight(G, names, weight="weight"))
    gt = None
    if simulated and base.ground_truth_w_T_c:
        gt = np.stack([reqs[n].w_T_c if n in reqs else base.ground_truth_w_T_c[n] for n in names])
    if rotations:
        apply_rotations(path, used, rotations, gt)
    summary.update({"path": names, "cost": cost, "hops": path.N, "edges_removed": removed})
    attrs = {
        "edges_removed": removed,
        "task": task,
        "cost": cost,
        "hops": path.N,
        "initial_neighbours": neighbours["initial"],
        "desired_neighbours": neighbours["desired"],
        "request_sources": [req_init.source, req_des.source],
        "rotations": {str(k): v for k, v in rotations.items()},
    }
    if gt is not None:
        err = composition_error_px(path, gt)
        attrs["composition_error_px"] = err
        bad = err["median"] > config.plan.warn_error_px
        (logger.warning if bad else logger.info)(
            "evaluation: desired points predicted into the initial image, error "
            "median %.2f px, p95 %.2f px%s",
            err["median"],
            err["p95"],
            f": above plan.warn_error_px = {config.plan.warn_error_px:g} px, the path is wrong"
            if bad
            else "",
        )
    with write_artefact(
        out,
        "vismem.path",
        config_yaml=config.to_yaml(["plan", "task"]) if simulated else config.to_yaml(["plan"]),
        inputs={"base": ws.base, "features": ws.features, "graph": ws.graph, "index": ws.index},
        overwrite=overwrite,
    ) as f:
        write_path(f, path, keypoint_ids=used, ground_truth_w_T_c=gt, attrs=attrs)
    logger.info("path %s (%d images, cost %.4f) written to %s", " → ".join(names), len(names),
                cost, out)  # fmt: skip
    return out


def summary(out: Path) -> dict:
    """The ``--json`` summary of a written path."""
    from vismem.artefacts import open_artefact, read_str_list

    with open_artefact(out, "vismem.path") as f:
        attrs = dict(f.attrs)
        names = read_str_list(f, "names")
    return {
        "stage": "plan-path",
        "task": str(attrs["task"]),
        "path": names,
        "cost": float(attrs["cost"]),
        "hops": int(attrs["hops"]),
        "initial_neighbours": json.loads(attrs["initial_neighbours"]),
        "desired_neighbours": json.loads(attrs["desired_neighbours"]),
        "edges_removed": json.loads(attrs.get("edges_removed", "[]")),
        "artefact": str(out),
    }
