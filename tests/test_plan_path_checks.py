"""plan-path's check of its own path (issue 14): a false edge planted in the paper base's
graph, as repeated content would make one, is removed and the path planned around it."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
from typer.testing import CliRunner
from workspace_fixtures import PAPER_CONFIG

from vismem.cli.main import app
from vismem.features import read_features
from vismem.path_io import read_path
from vismem.workspace import Workspace

runner = CliRunner()


def _plant_false_edge(ws, a: str, b: str) -> None:
    """A strong edge a – b whose matches pair each keypoint of b with a's keypoint nearest
    the same pixel: the identity relation of two views that share nothing, with more inliers
    than any true edge, so that Dijkstra takes it."""
    names, feats, _ = read_features(Workspace(ws).features)
    ia, ib = names.index(a), names.index(b)
    ka, kb = feats[a].keypoints_uv, feats[b].keypoints_uv
    d = np.linalg.norm(kb[:, None, :] - ka[None, :, :], axis=2)
    near = d.argmin(axis=1)
    ok = d[np.arange(len(kb)), near] < 4.0
    _, first = np.unique(near[ok], return_index=True)
    pairs = np.column_stack([near[ok][first], np.flatnonzero(ok)[first]])
    if ia > ib:
        ia, ib, pairs = ib, ia, pairs[:, ::-1]
    with h5py.File(Workspace(ws).graph, "r+") as f:
        e = f["edges"]
        new = {
            "i": np.r_[e["i"][()], ia],
            "j": np.r_[e["j"][()], ib],
            "inliers": np.r_[e["inliers"][()], 5000],
            "weight": np.r_[e["weight"][()], 1 / 5000],
            "i_G_j": np.r_[e["i_G_j"][()], np.eye(3)[None]],
            "i_H_j": np.r_[e["i_H_j"][()], np.eye(3)[None]],
            "match_offsets": np.r_[e["match_offsets"][()], e["match_offsets"][-1] + len(pairs)],
            "match_idx": np.r_[e["match_idx"][()], pairs.astype(np.int32)],
        }
        for k, v in new.items():
            del e[k]
            e.create_dataset(k, data=v)
    assert len(pairs) >= 40


def test_plan_path_replans_around_a_false_edge(paper_workspace, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(paper_workspace, ws)
    path0, _, _ = read_path(Workspace(ws).path("paper"))
    names0 = [im.name for im in path0.images]
    a, b = names0[1], names0[-2]  # the initial's and the desired's neighbours, far apart
    _plant_false_edge(ws, a, b)

    def plan(task: str, *extra):
        return runner.invoke(
            app, ["plan-path", "-w", str(ws), "--config", str(PAPER_CONFIG), "--task", task,
                  "--json", *extra],
        )  # fmt: skip

    # without the check the path takes the planted edge and its own evaluation warns
    off = ws / "off.yaml"
    off.write_text(PAPER_CONFIG.read_text() + "plan: {verify_path: false}\n")
    r = runner.invoke(
        app, ["plan-path", "-w", str(ws), "--config", str(off), "--task", "off", "--json"]
    )
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["path"] == ["initial", a, b, "desired"] and s["edges_removed"] == []
    _, _, attrs = read_path(Workspace(ws).path("off"))
    assert attrs["composition_error_px"]["median"] > 50
    assert "WARNING: evaluation" in r.stderr and "above plan.warn_error_px" in r.stderr

    # with it (the default) the planted edge is found, removed and the path planned again
    r = plan("on")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert [set(x[:2]) for x in s["edges_removed"]] == [{a, b}]
    hops = set(map(frozenset, zip(s["path"][:-1], s["path"][1:], strict=True)))
    assert frozenset((a, b)) not in hops
    _, _, attrs = read_path(Workspace(ws).path("on"))
    assert attrs["composition_error_px"]["median"] <= 2.0
    assert "WARNING: plan-path: edge" in r.stderr and "above plan.warn_error_px" not in r.stderr
    assert json.loads(json.dumps(attrs["edges_removed"])) == s["edges_removed"]


def test_paper_path_passes_its_check_unchanged(paper_workspace):
    """The check removes nothing from the paper task's true path."""
    _, _, attrs = read_path(Workspace(paper_workspace).path("paper"))
    assert attrs["edges_removed"] == []
    assert attrs["composition_error_px"]["median"] <= 2.0


def _refute_pair(ws, a: str, b: str, reason: str) -> None:
    """Take the edge a – b out of the graph and record its pair as rejected for ``reason``."""
    with h5py.File(Workspace(ws).graph, "r+") as f:
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["nodes"]["names"][()]]
        ia, ib = sorted((names.index(a), names.index(b)))
        e = f["edges"]
        k = int(np.flatnonzero((e["i"][()] == ia) & (e["j"][()] == ib))[0])
        off = e["match_offsets"][()]
        n_k = off[k + 1] - off[k]
        new = {
            name: np.delete(e[name][()], k, axis=0)
            for name in ("i", "j", "inliers", "weight", "i_G_j", "i_H_j")
        }
        new["match_idx"] = np.delete(e["match_idx"][()], np.arange(off[k], off[k + 1]), axis=0)
        new["match_offsets"] = np.r_[off[: k + 1], off[k + 2 :] - n_k]
        for name, v in new.items():
            del e[name]
            e.create_dataset(name, data=v)
        p = f["pairs"]
        r = int(np.flatnonzero((p["i"][()] == ia) & (p["j"][()] == ib))[0])
        p["accepted"][r] = False
        reasons = [x.decode() if isinstance(x, bytes) else str(x) for x in p["reason"][()]]
        reasons[r] = reason
        dt = p["reason"].dtype
        del p["reason"]
        p.create_dataset("reason", data=np.array(reasons, dtype=dt))


def test_plan_path_ignores_direct_matches_through_repeated_content(
    paper_workspace, tmp_path, monkeypatch
):
    """Two path images that match only through a repeated photo (their direct relation
    150 px off the truth) are no evidence against the path: a pair build-graph's checks
    rejected is not matched again, and a fresh match that fails the conflicting-observation
    rule is set aside; the true path is written as it was. Control: with that rule off the
    same match blames a true edge."""
    import vismem.matching as matching

    path0, _, _ = read_path(Workspace(paper_workspace).path("paper"))
    names0 = [im.name for im in path0.images]
    a, c = names0[1], names0[3]  # a span of the path (not consecutive), a graph edge
    names, feats, _ = read_features(Workspace(paper_workspace).features)
    ka, kc = feats[a].keypoints_uv, feats[c].keypoints_uv
    shifted = kc + [150.0, 0.0]
    d = np.linalg.norm(shifted[:, None, :] - ka[None, :, :], axis=2)
    near = d.argmin(axis=1)
    ok = np.flatnonzero(d[np.arange(len(kc)), near] < 3.0)
    _, first = np.unique(near[ok], return_index=True)
    false_ac = np.column_stack([near[ok][first], ok[first]]).astype(np.int64)
    # a small photo seen twice: its matches gather in one patch, too small for the overlap
    # check to measure its own agreement (the prior reference applies)
    centre = np.median(ka[false_ac[:, 0]], axis=0)
    false_ac = false_ac[np.abs(ka[false_ac[:, 0]] - centre).max(axis=1) < 30]
    assert len(false_ac) >= 8
    real = matching.match_pair

    def same(f, k):
        return f.keypoints_uv.shape == k.shape and np.array_equal(f.keypoints_uv, k)

    def repeated(fa, fb, size_a, size_b, cfg, seed=0, **kw):
        if same(fa, ka) and same(fb, kc):
            return matching.PairMatch(None, false_ac, len(false_ac), True, "accepted")
        if same(fa, kc) and same(fb, ka):
            return matching.PairMatch(None, false_ac[:, ::-1], len(false_ac), True, "accepted")
        return real(fa, fb, size_a, size_b, cfg, seed, **kw)

    monkeypatch.setattr(matching, "match_pair", repeated)

    def plan(ws):
        r = runner.invoke(
            app, ["plan-path", "-w", str(ws), "--config", str(PAPER_CONFIG), "--task", "t",
                  "--json", "--overwrite"],
        )  # fmt: skip
        assert r.exit_code == 0, r.output
        return json.loads(r.stdout)

    for reason in ("conflicting observations", "too few inliers"):
        ws = tmp_path / reason.replace(" ", "_")
        shutil.copytree(paper_workspace, ws)
        _refute_pair(ws, a, c, reason)
        s = plan(ws)
        assert s["edges_removed"] == [] and s["path"] == names0, reason
    # control: the graph built without the conflicting-observation rule takes the match at
    # its word and removes a true edge of the path
    with h5py.File(Workspace(ws).graph, "r+") as f:
        cfg = str(f.attrs["config_yaml"])
        assert "conflicting: true" in cfg
        f.attrs["config_yaml"] = cfg.replace("conflicting: true", "conflicting: false")
    s = plan(ws)
    assert s["edges_removed"] and s["path"] != names0
