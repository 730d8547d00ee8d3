"""build-graph: edges against ground-truth overlap, stored geometry, jobs, resume, edge cases."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from typer.testing import CliRunner
from workspace_fixtures import artefact_content as _content
from workspace_fixtures import assert_same_content as _assert_same
from workspace_fixtures import small_config as _small_config

from vismem.base import read_base
from vismem.cli.main import app
from vismem.config import load_config
from vismem.features import read_features
from vismem.graph_checks import REASON_CONFLICTING, REASON_LOOPS
from vismem.sim.camera import (
    clip_convex,
    covered_area,
    plane_footprint,
    plane_homography,
    polygon_area,
)
from vismem.sim.photos import load_photo
from vismem.sim.scene import Scene
from vismem.stages import build_graph, capture_base

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
runner = CliRunner()


def textured_overlap(base, scene: Scene, a: str, b: str) -> float:
    """Ground truth: the area of plane seen by both views *and covered by a photo* (the bare
    plane has no feature), over the smaller footprint's area."""
    Fa = plane_footprint(base.K[a], base.ground_truth_w_T_c[a], *base.size(a))
    Fb = plane_footprint(base.K[b], base.ground_truth_w_T_c[b], *base.size(b))
    both = clip_convex(Fa, Fb)
    if len(both) < 3:
        return 0.0
    tex = covered_area(both, scene.photo_polygons())
    return tex / min(polygon_area(Fa), polygon_area(Fb))


@pytest.fixture(scope="module")
def paper_ws(tmp_path_factory):
    ws = tmp_path_factory.mktemp("paper")
    cfg = load_config(PAPER)
    capture_base.run_simulated(cfg, ws)
    build_graph.run(cfg, ws)
    return ws


# --- the simulated paper base ------------------------------------------------------------


def test_edges_match_ground_truth_overlap(paper_ws):
    base = read_base(paper_ws / "base.h5")
    graph = build_graph.read_graph(paper_ws / "graph.h5")
    scene = Scene.from_config(load_config(PAPER).scene)
    edges = set(zip(graph.edge_i.tolist(), graph.edge_j.tolist(), strict=True))
    n = len(base.names)
    assert graph.names == base.names
    assert len(graph.pairs["i"]) == n * (n - 1) // 2  # exhaustive for 35 images
    ov = {
        (i, j): textured_overlap(base, scene, base.names[i], base.names[j])
        for i in range(n)
        for j in range(i + 1, n)
    }
    positives = {p for p, o in ov.items() if o > 0.05}
    assert len(positives) > 100
    recall = len(positives & edges) / len(positives)
    precision = sum(ov[e] > 0 for e in edges) / len(edges)
    assert recall >= 0.95 and precision >= 0.95, (recall, precision)
    # pairs that share no photographed area have no edge under the default rule
    assert not any(ov[e] == 0 for e in edges)
    # no photo repeats in the paper's scene: its checks against repeated content reject no
    # edge and refit none (recall exactly as the pairwise rule gives it)
    assert not set(graph.pairs["reason"]) & {REASON_CONFLICTING, REASON_LOOPS}
    with h5py.File(paper_ws / "graph.h5") as f:
        assert (f["pairs"]["conflict_refits"][()] == 0).all()
        assert f.attrs["rejected_conflicting"] == 0 and f.attrs["rejected_loops"] == 0
        tested = f["pairs"]["conflict_windows_outside"][()] >= 12
        assert tested.sum() > 50  # the overlap check had something to compare


def test_edge_geometry_is_the_true_plane_homography(paper_ws):
    base = read_base(paper_ws / "base.h5")
    graph = build_graph.read_graph(paper_ws / "graph.h5")
    _, feats, _ = read_features(paper_ws / "features.h5")
    np.testing.assert_allclose(graph.weight, 1.0 / graph.inliers)
    assert np.all(graph.inliers >= 15)
    errs = []
    for e in range(len(graph.edge_i)):
        a, b = graph.names[graph.edge_i[e]], graph.names[graph.edge_j[e]]
        G = graph.i_G_j[e]
        G_true = plane_homography(
            base.K[a], base.ground_truth_w_T_c[a], base.K[b], base.ground_truth_w_T_c[b]
        )
        m = graph.matches(e)
        assert len(m) == graph.inliers[e]
        ua, ub = feats[a].keypoints_uv[m[:, 0]], feats[b].keypoints_uv[m[:, 1]]
        p = np.c_[ub, np.ones(len(ub))] @ G_true.T
        # the stored inliers are true correspondences, and G transfers them like the truth
        errs.append(np.median(np.linalg.norm(p[:, :2] / p[:, 2:] - ua, axis=1)))
        q = np.c_[ub, np.ones(len(ub))] @ G.T
        assert np.median(np.linalg.norm(q[:, :2] / q[:, 2:] - p[:, :2] / p[:, 2:], axis=1)) < 2.0
        H = np.linalg.inv(base.K[a]) @ G @ base.K[b]
        np.testing.assert_allclose(graph.i_H_j[e], H, rtol=1e-9, atol=1e-12)
    assert np.median(errs) < 0.5
    with h5py.File(paper_ws / "graph.h5") as f:
        assert f.attrs["schema"] == "vismem.graph"
        assert "inliers >= 15" in f.attrs["edge_rule"]
        assert f.attrs["components"] == graph.components


# --- jobs, resume, pair modes ------------------------------------------------------------


@pytest.fixture(scope="module")
def small_base(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("small")
    capture_base.run_simulated(_small_config(), ws)
    return ws / "base.h5"


def _ws_with_base(tmp_path: Path, base: Path, name: str) -> Path:
    ws = tmp_path / name
    ws.mkdir()
    shutil.copy(base, ws / "base.h5")
    return ws


def test_jobs_1_and_2_give_identical_graphs(tmp_path, small_base):
    ws1, ws2 = (_ws_with_base(tmp_path, small_base, f"j{j}") for j in (1, 2))
    build_graph.run(_small_config(jobs=1), ws1)
    build_graph.run(_small_config(jobs=2), ws2)
    g1, g2 = _content(ws1 / "graph.h5"), _content(ws2 / "graph.h5")
    assert len(g1["edges/i"]) > 10
    _assert_same(g1, g2)
    _assert_same(_content(ws1 / "features.h5"), _content(ws2 / "features.h5"))


_MATCH_TASK = build_graph._match_task


def _match_calls(monkeypatch, stop: int | None = None) -> list:
    """The pairs build-graph verifies from now on, recorded as they are (a
    KeyboardInterrupt after ``stop`` of them, as a user's Ctrl-C)."""
    calls = []

    def task(args):
        if len(calls) == stop:
            raise KeyboardInterrupt
        calls.append(args[1:3])
        return _MATCH_TASK(args)

    monkeypatch.setattr(build_graph, "_match_task", task)
    return calls


def test_interrupted_run_resumes_without_redoing_pairs(tmp_path, small_base, monkeypatch):
    ref = _ws_with_base(tmp_path, small_base, "ref")
    build_graph.run(_small_config(), ref)
    ws = _ws_with_base(tmp_path, small_base, "ws")
    calls = _match_calls(monkeypatch, stop=25)
    with pytest.raises(KeyboardInterrupt):
        build_graph.run(_small_config(checkpoint_pairs=10), ws)
    assert not (ws / "graph.h5").exists()
    assert list((ws / "graph.partial").glob("chunk_*.npz"))
    done = set(calls)

    again = _match_calls(monkeypatch)
    build_graph.run(_small_config(), ws)
    assert not done & set(again)  # no verified pair is redone
    assert len(done) + len(again) == len(build_graph.read_graph(ws / "graph.h5").pairs["i"])
    assert not (ws / "graph.partial").exists()
    _assert_same(_content(ref / "graph.h5"), _content(ws / "graph.h5"))


def test_kill_9_leaves_no_broken_graph_and_resumes(tmp_path, small_base):
    ws = _ws_with_base(tmp_path, small_base, "k")
    cfg_file = tmp_path / "small.yaml"
    cfg_file.write_text(_small_config(checkpoint_pairs=5).to_yaml(["graph"]))
    cmd = [sys.executable, "-m", "vismem", "build-graph", "-w", str(ws), "-c", str(cfg_file), "-q"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(ws.glob("graph.partial/chunk_*.npz")):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (ws / "graph.h5").exists()
    chunks = list(ws.glob("graph.partial/chunk_*.npz"))
    assert chunks
    result = subprocess.run(cmd[:-1] + ["--json"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "resuming" in result.stderr
    summary = json.loads(result.stdout)
    assert summary["pairs_tested"] == 66
    build_graph.read_graph(ws / "graph.h5")


def test_sequential_and_retrieval_pair_modes(tmp_path, small_base, paper_ws):
    ws = _ws_with_base(tmp_path, small_base, "seq")
    build_graph.run(_small_config(pairs="sequential", window=3), ws)
    g = build_graph.read_graph(ws / "graph.h5")
    n = len(g.names)
    assert sorted(zip(g.pairs["i"], g.pairs["j"], strict=True)) == [
        (i, j) for i in range(n) for j in range(i + 1, min(n, i + 4))
    ]
    # retrieval: each image matched with its top-k retrieved images finds its best
    # neighbours of the exhaustive graph, testing far fewer pairs
    ws_r = tmp_path / "ret"
    ws_r.mkdir()
    for name in ("base.h5", "features.h5"):  # the features are up to date: reused
        shutil.copy(paper_ws / name, ws_r / name)
    cfg = load_config(PAPER)
    # retrieval alone (the expansion through verified neighbours is tested below)
    graph = replace(cfg.graph, pairs="retrieval", top_k=6, expand=False)
    build_graph.run(cfg.replace("graph", graph), ws_r)
    full = build_graph.read_graph(paper_ws / "graph.h5")
    ret = build_graph.read_graph(ws_r / "graph.h5")
    n = len(full.names)
    assert len(ret.pairs["i"]) <= n * 6 < len(full.pairs["i"])
    ret_edges = set(zip(ret.edge_i.tolist(), ret.edge_j.tolist(), strict=True))
    best, hit = 0, 0
    for k in range(n):
        mine = [
            (m, min(i, j), max(i, j))
            for i, j, m in zip(full.edge_i.tolist(), full.edge_j.tolist(), full.inliers.tolist(),
                               strict=True)
            if k in (i, j)
        ]  # fmt: skip
        for _, i, j in sorted(mine, reverse=True)[:3]:
            best += 1
            hit += (i, j) in ret_edges
    assert best > 80 and hit >= 0.9 * best, (hit, best)


def _expansion_config():
    cfg = load_config(PAPER)
    return cfg.replace("graph", replace(cfg.graph, pairs="retrieval", top_k=4, expand=True))


def _with_paper_features(tmp_path: Path, paper_ws: Path, name: str) -> Path:
    ws = tmp_path / name
    ws.mkdir()
    for f in ("base.h5", "features.h5"):
        shutil.copy(paper_ws / f, ws / f)
    return ws


@pytest.fixture(scope="module")
def expanded_ws(tmp_path_factory, paper_ws):
    ws = _with_paper_features(tmp_path_factory.mktemp("expand"), paper_ws, "ws")
    build_graph.run(_expansion_config(), ws)
    return ws


def test_retrieval_expansion_finds_the_exhaustive_graphs_strong_edges(expanded_ws, paper_ws):
    """Four retrieved images an image are too few on the paper base (they find 40 % of its
    strong edges); the expansion through verified neighbours matches the pairs their
    homographies predict to overlap, and finds the edges exhaustive matching verifies with
    >= 50 inliers, testing half the pairs."""
    from vismem.features import FeatureReader

    ws, cfg = expanded_ws, _expansion_config()
    full = build_graph.read_graph(paper_ws / "graph.h5")
    ret = build_graph.read_graph(ws / "graph.h5")
    strong = {
        (i, j)
        for i, j, m in zip(full.edge_i.tolist(), full.edge_j.tolist(), full.inliers.tolist(),
                           strict=True)
        if m >= 50
    }  # fmt: skip
    with FeatureReader(ws / "features.h5") as reader:
        seeds, _ = build_graph.select_pairs(ret.names, reader, cfg)
    seeds = set(map(tuple, seeds.tolist()))
    tested = set(zip(ret.pairs["i"].tolist(), ret.pairs["j"].tolist(), strict=True))
    edges = set(zip(ret.edge_i.tolist(), ret.edge_j.tolist(), strict=True))
    assert len(strong) > 60
    assert len(strong & seeds) < 0.6 * len(strong)  # retrieval alone misses many
    assert strong <= tested  # every strong pair is matched (so verified as exhaustive does)
    assert len(strong & edges) >= 0.95 * len(strong)  # and kept by the graph's checks
    assert len(tested) < 0.6 * len(full.pairs["i"])
    with h5py.File(ws / "graph.h5") as f:
        rounds = f.attrs["pairs_rounds"].tolist()
    assert rounds[0] == len(seeds) and len(rounds) >= 2 and sum(rounds) == len(tested)


def test_expansion_interrupted_in_a_later_round_resumes_to_the_same_graph(
    tmp_path, paper_ws, expanded_ws, monkeypatch
):
    """The rounds are replayed from the checkpoint (each depends only on the pairs verified
    before it): no pair is verified twice, and the graph is the uninterrupted one."""
    with h5py.File(expanded_ws / "graph.h5") as f:
        rounds = f.attrs["pairs_rounds"].tolist()
    stop = rounds[0] + rounds[1] + 3  # inside the third round
    ws = _with_paper_features(tmp_path, paper_ws, "ws")
    calls = _match_calls(monkeypatch, stop=stop)
    with pytest.raises(KeyboardInterrupt):
        cfg = _expansion_config()
        build_graph.run(cfg.replace("graph", replace(cfg.graph, checkpoint_pairs=10)), ws)
    again = _match_calls(monkeypatch)
    build_graph.run(_expansion_config(), ws)
    assert not set(calls) & set(again)  # no verified pair is redone
    assert len(calls) + len(again) == sum(rounds)
    _assert_same(_content(expanded_ws / "graph.h5"), _content(ws / "graph.h5"))


def test_bad_expansion_options_name_the_key(tmp_path, small_base):
    ws = _ws_with_base(tmp_path, small_base, "bad")
    before = sorted(p.name for p in ws.iterdir())
    for graph, words in (
        ({"expand_min_overlap": 1.5}, ["graph.expand_min_overlap", "1"]),
        ({"expand_max_pairs_per_image": 0}, ["graph.expand_max_pairs_per_image"]),
        ({"expand": "often"}, ["graph.expand"]),
        ({"expand_round": 3}, ["expand_round", "expand_rounds"]),
    ):
        cfg_file = tmp_path / "bad.yaml"
        cfg_file.write_text(json.dumps({"graph": graph}))
        r = _invoke("build-graph", "-w", ws, "-c", cfg_file, "--pairs", "retrieval")
        assert r.exit_code == 2, (graph, r.stderr)
        assert all(w in r.stderr for w in words), (graph, r.stderr)
        assert "Traceback" not in r.stderr + r.stdout
    assert sorted(p.name for p in ws.iterdir()) == before


# --- folders of photos through the CLI ---------------------------------------------------


def _invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _folder(tmp_path: Path, name: str, images: dict[str, np.ndarray]) -> Path:
    d = tmp_path / name
    d.mkdir()
    for stem, img in images.items():
        cv2.imwrite(str(d / f"{stem}.png"), img)
    return d


def test_cli_overlapping_photos_with_images_option(tmp_path, photo_folder):
    ws = tmp_path / "ws"
    r = _invoke("build-graph", "-w", ws, "--images", photo_folder, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert set(s) == {
        "stage", "graph", "images", "pairs_tested", "edges", "components", "seconds",
        "rejected_conflicting", "rejected_loops",
    }  # fmt: skip
    # real photographs of one flat scene: no edge is taken for repeated content
    assert s["rejected_conflicting"] == 0 and s["rejected_loops"] == 0
    assert s["stage"] == "build-graph" and s["graph"] == str(ws / "graph.h5")
    assert (s["images"], s["pairs_tested"], s["components"]) == (4, 6, 1)
    # the crops a0-a1, a1-a2, a2-a3 overlap; a0-a3 do not
    g = build_graph.read_graph(ws / "graph.h5")
    edges = set(zip(g.edge_i.tolist(), g.edge_j.tolist(), strict=True))
    assert {(0, 1), (1, 2), (2, 3)} <= edges and (0, 3) not in edges
    # the output exists: refused without --overwrite, before any work
    r = _invoke("build-graph", "-w", ws, "--json")
    assert r.exit_code == 2 and "--overwrite" in r.stderr
    # the same folder again: the base is reused
    r = _invoke("build-graph", "-w", ws, "--images", photo_folder, "--overwrite", "--json")
    assert r.exit_code == 0, r.output
    # a different folder cannot silently replace the base
    other = _folder(tmp_path, "other", {"x": load_photo("camera")})
    r = _invoke("build-graph", "-w", ws, "--images", other, "--overwrite")
    assert r.exit_code == 2 and "already exists" in r.stderr


def test_single_image_base(tmp_path):
    d = _folder(tmp_path, "one", {"only": load_photo("astronaut")})
    r = _invoke("build-graph", "-w", tmp_path / "ws", "--images", d, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert (s["images"], s["pairs_tested"], s["edges"], s["components"]) == (1, 0, 0, 1)


def test_two_unrelated_images_have_no_edge(tmp_path):
    d = _folder(tmp_path, "two", {"a": load_photo("astronaut"), "b": load_photo("coffee")})
    r = _invoke("build-graph", "-w", tmp_path / "ws", "--images", d, "--json", "--jobs", "2")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert (s["images"], s["pairs_tested"], s["edges"], s["components"]) == (2, 1, 0, 2)


def test_blank_image_stays_isolated_with_a_warning(tmp_path):
    photo = cv2.resize(load_photo("astronaut"), (800, 600))
    images = {
        "a": photo[0:400, 0:520],
        "b": photo[150:550, 250:770],
        "blank": np.full((400, 520), 90, np.uint8),
    }
    d = _folder(tmp_path, "blank", images)
    ws = tmp_path / "ws"
    r = _invoke("build-graph", "-w", ws, "--images", d, "--json")
    assert r.exit_code == 0, r.output
    assert "blank has no interest point" in " ".join(r.stderr.split())
    s = json.loads(r.stdout)
    assert (s["images"], s["edges"], s["components"]) == (3, 1, 2)
    names, feats, _ = read_features(ws / "features.h5")
    assert len(feats["blank"]) == 0 and len(feats["a"]) > 100


def test_missing_base_is_bad_input(tmp_path):
    r = _invoke("build-graph", "-w", tmp_path / "empty")
    assert r.exit_code == 2 and "capture-base" in r.stderr
    r = _invoke("build-graph", "-w", tmp_path / "empty", "--pairs", "all")
    assert r.exit_code == 2 and "exhaustive" in r.stderr
