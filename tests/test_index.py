"""index: retrieval of unseen views of the simulated scene, read-only queries, the artefact."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from vismem.base import read_base
from vismem.cli.main import app
from vismem.config import load_config
from vismem.errors import BadInput
from vismem.features import read_features
from vismem.retrieval import VoteIndex
from vismem.sim.camera import (
    clip_convex,
    covered_area,
    look_down_pose,
    plane_footprint,
    polygon_area,
)
from vismem.sim.render import Renderer
from vismem.sim.scene import Scene
from vismem.stages import build_graph, capture_base
from vismem.stages import index as index_stage

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
runner = CliRunner()


def _invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def paper_ws(tmp_path_factory):
    ws = tmp_path_factory.mktemp("paper_index")
    cfg = load_config(PAPER)
    capture_base.run_simulated(cfg, ws)
    build_graph.run(cfg, ws)
    index_stage.run(cfg, ws)
    return ws


def _indexed_copy(tmp_path, paper_ws, name: str, **index) -> Path:
    """A copy of the paper workspace's base and features, indexed with these index keys."""
    import shutil

    ws = tmp_path / name
    ws.mkdir()
    for f in ("base.h5", "features.h5"):
        shutil.copy(paper_ws / f, ws / f)
    cfg = load_config(PAPER)
    index_stage.run(cfg.replace("index", replace(cfg.index, **index)), ws)
    return ws


def test_top1_of_unseen_views_truly_overlaps(paper_ws):
    """50 seeded random views of the scene (not in the base; any yaw, tilt up to 10°, heights
    0.27–0.36 m, at least a quarter of the view on photos): the top-1 image shares
    photographed area with the query for at least 95 % of them."""
    cfg = load_config(PAPER)
    scene = Scene.from_config(cfg.scene)
    photos = scene.photo_polygons()
    renderer = Renderer(scene, cfg.camera)
    base = read_base(paper_ws / "base.h5")
    index = index_stage.open_index(paper_ws / "index.h5")
    K, size = cfg.camera.K, cfg.camera.size
    rng = np.random.default_rng(2024)
    hits, n = 0, 0
    while n < 50:
        w_T_c = look_down_pose(
            (rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.27, 0.36)),
            yaw_deg=rng.uniform(-180, 180),
            tilt_deg=rng.uniform(0, 10),
            tilt_azimuth_deg=rng.uniform(0, 360),
        )
        F = plane_footprint(K, w_T_c, *size)
        if covered_area(F, photos) < 0.25 * polygon_area(F):
            continue
        n += 1
        name, votes = index.query_image(renderer.render(w_T_c), top=1)[0]
        Fb = plane_footprint(base.K[name], base.ground_truth_w_T_c[name], *base.size(name))
        both = clip_convex(F, Fb)
        hits += len(both) >= 3 and covered_area(both, photos) > 0.01 * polygon_area(F)
    assert hits >= 48, hits


def test_index_artefact_holds_every_descriptor(paper_ws):
    names, feats, fcfg = read_features(paper_ws / "features.h5")
    index = index_stage.open_index(paper_ws / "index.h5")
    assert index.names == names and index.features == fcfg
    assert len(index.votes) == sum(len(feats[n]) for n in names)
    # the loaded index answers exactly as one built from the features
    direct = VoteIndex.build([feats[n].descriptors for n in names], names)
    q = feats[names[7]].descriptors[:300]
    assert index.votes.query(q) == direct.query(q)
    assert index.votes.query(q)[0][0] == 7
    # the stage copies the descriptors into index.h5 image by image (never all in memory):
    # what it stores is what the index built in memory gives, dtype and bytes
    import h5py

    with h5py.File(paper_ws / "index.h5") as f:
        stored = {k: f[k][()] for k in f if k != "names"}
    expected = direct.to_arrays()
    assert stored.keys() == expected.keys() == {"descriptors", "image_ids"}
    for k, v in expected.items():
        assert stored[k].dtype == v.dtype and stored[k].tobytes() == v.tobytes(), k


def test_cli_query_is_read_only_and_json(tmp_path, paper_ws):
    base = read_base(paper_ws / "base.h5")
    files = []
    for name in ("h0_r01_c01", "h0_r03_c05"):
        p = tmp_path / f"{name}.png"
        cv2.imwrite(str(p), base.images[name])
        files.append((p, name))
    before = {p.name: (p.stat().st_mtime_ns, p.stat().st_size) for p in paper_ws.iterdir()}
    r = _invoke("index", "-w", paper_ws, "--query", files[0][0], files[1][0], "--top", "3",
                "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["stage"] == "index" and [q["query"] for q in out["queries"]] == [
        str(p) for p, _ in files
    ]
    for q, (_, name) in zip(out["queries"], files, strict=True):
        assert len(q["results"]) == 3 and q["results"][0]["image"] == name
        votes = [r["votes"] for r in q["results"]]
        assert votes == sorted(votes, reverse=True)
    after = {p.name: (p.stat().st_mtime_ns, p.stat().st_size) for p in paper_ws.iterdir()}
    assert after == before
    # human output: one line per query
    r = _invoke("index", "-w", paper_ws, "--query", files[0][0])
    assert r.exit_code == 0 and r.stdout.startswith(f"{files[0][0]}: h0_r01_c01 (")


def test_cli_errors(tmp_path, paper_ws):
    r = _invoke("index", "-w", tmp_path / "nothing")
    assert r.exit_code == 2 and "build-graph" in r.stderr
    r = _invoke("index", "-w", paper_ws, "--query")
    assert r.exit_code == 2 and "at least one image" in r.stderr
    r = _invoke("index", "-w", paper_ws, "--query", tmp_path / "missing.png")
    assert r.exit_code == 2 and "missing.png" in r.stderr
    r = _invoke("index", "-w", paper_ws)
    assert r.exit_code == 2 and "--overwrite" in r.stderr


@pytest.mark.parametrize("kind", ["orb", "paper"])
def test_other_descriptors_through_the_pipeline(tmp_path, paper_ws, kind):
    """orb (Hamming) and the paper's local-jet descriptors: graph edges and retrieval work."""
    import shutil

    ws = tmp_path / kind
    ws.mkdir()
    shutil.copy(paper_ws / "base.h5", ws / "base.h5")
    cfg = load_config(PAPER)
    cfg = cfg.replace("features", replace(cfg.features, kind=kind))
    cfg = cfg.replace("graph", replace(cfg.graph, pairs="sequential", window=2))
    build_graph.run(cfg, ws)
    index_stage.run(cfg, ws)
    g = build_graph.read_graph(ws / "graph.h5")
    assert len(g.edge_i) >= 25  # of 67 neighbouring pairs, many share photos
    index = index_stage.open_index(ws / "index.h5")
    assert index.features.kind == kind
    base = read_base(ws / "base.h5")
    for name in ("h0_r00_c00", "h0_r02_c06", "h0_r04_c01"):
        assert index.query_image(base.images[name], top=1)[0][0] == name
    if kind == "orb":  # the compressed kind quantises floats: binary descriptors are refused
        before = sorted(p.name for p in ws.iterdir())
        with pytest.raises(BadInput, match="ivf_sq8 quantises float descriptors"):
            index_stage.run(cfg.replace("index", replace(cfg.index, kind="ivf_sq8")), ws,
                            overwrite=True)  # fmt: skip
        assert sorted(p.name for p in ws.iterdir()) == before


def test_compressed_index_through_the_stage(tmp_path, paper_ws):
    """ivf_sq8: index.h5 holds the FAISS codes and no descriptor array, and the loaded index
    votes for the image a query was taken from as the exact one does."""
    ws = _indexed_copy(tmp_path, paper_ws, "sq8", kind="ivf_sq8")
    loaded = index_stage.open_index(ws / "index.h5")
    exact = index_stage.open_index(paper_ws / "index.h5")
    assert loaded.votes.compressed and loaded.votes.descriptors.shape[0] == 0
    summary = index_stage.summary(ws / "index.h5")
    assert summary["kind"] == "ivf_sq8" and summary["descriptors"] == len(exact.votes)
    assert (ws / "index.h5").stat().st_size < 0.5 * (paper_ws / "index.h5").stat().st_size
    names, feats, _ = read_features(ws / "features.h5")
    for k in (3, 7, 20):
        q = feats[names[k]].descriptors[:300]
        assert loaded.votes.query(q, top=1)[0][0] == exact.votes.query(q, top=1)[0][0] == k


def test_reranked_index_reads_its_floats_from_the_workspace_features(tmp_path, paper_ws):
    """ivf_sq8 with index.rerank: open_index maps features.h5 beside index.h5 (nothing read
    until a query), a query reads its candidates' rows only and votes as exact search does;
    without that features.h5 the index is refused with a message naming it."""
    ws = _indexed_copy(tmp_path, paper_ws, "rerank", kind="ivf_sq8", rerank=4)
    loaded = index_stage.open_index(ws / "index.h5")
    exact = index_stage.open_index(paper_ws / "index.h5")
    rows = loaded.votes.floats
    assert loaded.votes.reranks and rows is not None and rows.rows_read == 0
    assert len(rows) == len(exact.votes) and loaded.votes.descriptors.shape[0] == 0
    names, feats, _ = read_features(ws / "features.h5")
    for k in (3, 7, 20):
        q = feats[names[k]].descriptors[:300]
        assert loaded.votes.query(q, top=1)[0][0] == exact.votes.query(q, top=1)[0][0] == k
    assert 0 < rows.rows_read <= 3 * 300 * 5 * 4 < 3 * len(rows)
    rows.close()
    (ws / "features.h5").rename(ws / "moved.h5")
    with pytest.raises(BadInput, match="features.h5.*does not exist"):
        index_stage.open_index(ws / "index.h5")


def test_cli_rejects_a_bad_index_kind(tmp_path, paper_ws):
    bad = tmp_path / "bad.yaml"
    bad.write_text("index:\n  kind: ivf_pq\n")
    before = {p.name: p.stat().st_mtime_ns for p in paper_ws.iterdir()}
    r = _invoke("index", "-w", paper_ws, "--config", bad, "--overwrite")
    assert r.exit_code == 2 and "index.kind" in r.stderr and "ivf_sq8" in r.stderr
    assert "Traceback" not in r.output
    assert {p.name: p.stat().st_mtime_ns for p in paper_ws.iterdir()} == before


def test_loaded_exact_index_holds_the_descriptors_once(paper_ws):
    """open_index reads an exact index's descriptors straight into FAISS's storage: the
    array the index keeps is that storage (no second copy on the first search)."""
    import faiss

    votes = index_stage.open_index(paper_ws / "index.h5").votes
    assert votes._index is not None and votes._index.ntotal == len(votes)
    storage = faiss.rev_swig_ptr(votes._index.get_xb(), 1).__array_interface__["data"][0]
    assert storage == votes.descriptors.__array_interface__["data"][0]
    names, feats, _ = read_features(paper_ws / "features.h5")
    every = np.concatenate([feats[n].descriptors for n in names]).astype(np.float32)
    assert votes.descriptors.tobytes() == every.tobytes()


def test_exact_index_larger_than_memory_is_searched_from_disk(tmp_path, paper_ws, monkeypatch):
    """index.exact_on_disk: auto loads the paper base's descriptors (they fit); when they
    exceed half the available memory, or with 'always', open_index leaves them in index.h5
    and every query reads them block by block, with the rankings of the loaded index;
    'always' on an index whose descriptors are chunked is refused, naming the key."""
    import h5py

    loaded = index_stage.open_index(paper_ws / "index.h5")
    assert loaded.votes.on_disk is None and loaded.votes.descriptors.shape[0] == len(loaded.votes)
    monkeypatch.setattr(index_stage, "available_memory", lambda: 1 << 20)
    disk = index_stage.open_index(paper_ws / "index.h5")
    rows = disk.votes.on_disk
    assert rows is not None and rows.rows_read == 0 and disk.votes.descriptors.shape[0] == 0
    names, feats, _ = read_features(paper_ws / "features.h5")
    for k in (3, 11, 20):
        q = feats[names[k]].descriptors[:300]
        assert disk.votes.query(q) == loaded.votes.query(q)
    assert rows.rows_read == 3 * len(loaded.votes)
    monkeypatch.undo()

    ws = _indexed_copy(tmp_path, paper_ws, "always", exact_on_disk="always")
    assert index_stage.open_index(ws / "index.h5").votes.on_disk is not None
    # the same artefact with its descriptors rewritten in chunks: cannot be read in place
    with h5py.File(ws / "index.h5", "a") as f:
        X = f["descriptors"][()]
        del f["descriptors"]
        f.create_dataset("descriptors", data=X, chunks=(1024, X.shape[1]))
    with pytest.raises(BadInput, match="index.exact_on_disk"):
        index_stage.open_index(ws / "index.h5")
