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
