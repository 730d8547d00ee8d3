"""plan-path on the simulated paper task and on a folder of real photographs."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner
from workspace_fixtures import PAPER_CONFIG, build_workspace

from vismem.base import read_base
from vismem.cli.main import app
from vismem.config import Config
from vismem.geometry import apply_homography
from vismem.path_io import read_path
from vismem.sim.camera import plane_homography, view_overlap
from vismem.stages.build_graph import read_graph
from vismem.stages.plan_path import composition_error_px
from vismem.workspace import Workspace

runner = CliRunner()


def flat(text: str) -> str:
    return " ".join(text.split())


def test_paper_path_links_initial_and_desired_through_overlapping_views(paper_workspace):
    path, gt, attrs = read_path(Workspace(paper_workspace).path("paper"))
    names = [im.name for im in path.images]
    assert names[0] == "initial" and names[-1] == "desired"
    assert len(names) >= 5  # the paper's setting: at least 5 images
    min_inliers = read_graph(Workspace(paper_workspace).graph).edge_rule
    assert "15" in min_inliers  # the default edge rule
    K, size = path.images[0].K, path.images[0].size
    for i, pair in enumerate(path.pairs):
        assert len(pair.idx_i) >= 15
        # ground truth: the two views really overlap, and M_i's points agree with the truth
        assert view_overlap(K, gt[i], size, gt[i + 1], size) > 0.05
        true_G = plane_homography(K, gt[i], K, gt[i + 1])
        uv_ip1 = path.images[i + 1].points_uv[pair.idx_ip1]
        err = np.linalg.norm(
            apply_homography(true_G, uv_ip1) - path.images[i].points_uv[pair.idx_i], axis=1
        )
        assert np.median(err) < 1.0
    # the initial and desired views share nothing (the paper's setting)
    assert view_overlap(K, gt[0], size, gt[-1], size) == 0.0
    assert not set(path.images[0].point_ids) & set(path.images[-1].point_ids)


def test_composition_accuracy_noise_free(paper_workspace):
    """ψN's points predicted into ψ0 by composed homographies vs the ground truth."""
    path, gt, attrs = read_path(Workspace(paper_workspace).path("paper"))
    err = composition_error_px(path, gt)
    assert err["median"] <= 2.0 and err["p95"] <= 5.0
    assert attrs["composition_error_px"]["median"] == pytest.approx(err["median"])


def test_json_summary_and_no_overwrite(paper_workspace, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(paper_workspace, ws)
    result = runner.invoke(
        app, ["plan-path", "-w", str(ws), "--config", str(PAPER_CONFIG), "--json"]
    )
    assert result.exit_code == 2 and "--overwrite" in flat(result.stderr)
    result = runner.invoke(
        app,
        ["plan-path", "-w", str(ws), "--config", str(PAPER_CONFIG), "--json", "--task", "again"],
    )
    assert result.exit_code == 0, result.output
    s = json.loads(result.stdout)
    assert s["stage"] == "plan-path" and s["task"] == "again"
    assert (
        s["path"][0] == "initial" and s["path"][-1] == "desired" and s["hops"] == len(s["path"]) - 1
    )
    assert s["cost"] > 0 and s["initial_neighbours"] and s["desired_neighbours"]
    assert s["path"][1] in s["initial_neighbours"] and s["path"][-2] in s["desired_neighbours"]


def _listing(root):
    return sorted((p.relative_to(root), p.stat().st_mtime_ns) for p in root.rglob("*"))


@pytest.mark.parametrize(
    ("task", "message"),
    [
        ({"initial": {"xyz": [0.0, 0.16, 0.3]}}, "the initial image matched none"),
        ({"desired": {"xyz": [0.0, 0.16, 0.3]}}, "the desired image matched none"),
        (
            {"initial": {"xyz": [0.0, 0.16, 0.3]}, "desired": {"xyz": [0.02, 0.16, 0.3]}},
            "neither the initial nor the desired image matched",
        ),
    ],
)
def test_no_path_when_a_request_image_matches_nothing(paper_workspace, tmp_path, task, message):
    ws = tmp_path / "ws"
    shutil.copytree(paper_workspace, ws)
    cfg = tmp_path / "task.yaml"
    cfg.write_text(json.dumps({"task": {"name": "cut", **task}}))
    before = _listing(ws)
    result = runner.invoke(app, ["plan-path", "-w", str(ws), "--config", str(cfg), "--json"])
    assert result.exit_code == 1, result.output
    assert message in flat(result.stderr)
    assert json.loads(result.stdout)["task"] == "cut"
    assert _listing(ws) == before  # nothing written


def test_no_path_between_components(tmp_path):
    """Base views only on the U's two columns: two components, with their sizes named."""
    views = [
        {"xyz": [x, y, 0.3], "name": f"{side}{k}"}
        for side, x in (("l", -0.24), ("r", 0.24))
        for k, y in enumerate((0.12, 0.04, -0.04))
    ]
    cfg = Config(
        {
            "base": {"mode": "list", "views": views},
            "task": {"initial": {"xyz": [-0.24, 0.1, 0.3]}, "desired": {"xyz": [0.24, 0.1, 0.3]}},
        }
    )
    ws = build_workspace(tmp_path / "ws", cfg, plan=False)
    before = _listing(ws)
    from vismem.errors import TaskFailed
    from vismem.stages import plan_path

    with pytest.raises(TaskFailed) as e:
        plan_path.run(cfg, ws)
    assert "different components" in str(e.value) and "has 3 base images" in str(e.value)
    assert _listing(ws) == before


def test_unreadable_request_image_is_bad_input(paper_workspace, tmp_path):
    bad = tmp_path / "x.png"
    bad.write_bytes(b"nope")
    result = runner.invoke(
        app, ["plan-path", "-w", str(paper_workspace), "--initial", str(bad), "--desired", str(bad)]
    )
    assert result.exit_code == 2 and "x.png" in flat(result.stderr)


def test_real_photos_path_follows_overlaps(tmp_path):
    """A hand-made strip of overlapping photos (not the simulator): crops of a panorama."""
    from vismem.sim.photos import load_photo

    pano = np.hstack(
        [cv2.resize(load_photo(n), (600, 450)) for n in ("coffee", "chelsea", "astronaut")]
    )
    folder = tmp_path / "photos"
    folder.mkdir()
    offsets = list(range(0, 1800 - 360, 180))
    rng = np.random.default_rng(0)
    for k, x0 in enumerate(offsets):
        crop = pano[40:400, x0 : x0 + 360].copy()
        # a small perspective change per photo, as by hand
        src = np.float32([[0, 0], [359, 0], [359, 359], [0, 359]])
        dst = src + rng.uniform(-8, 8, src.shape).astype(np.float32)
        crop = cv2.warpPerspective(crop, cv2.getPerspectiveTransform(src, dst), (360, 360))
        cv2.imwrite(str(folder / f"p{k:02d}.jpg"), crop)
    ws = tmp_path / "ws"
    for args in (
        ["build-graph", "-w", str(ws), "--images", str(folder), "--fov-deg", "60", "-q"],
        ["index", "-w", str(ws), "-q"],
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    first, last = folder / "p00.jpg", folder / f"p{len(offsets) - 1:02d}.jpg"
    result = runner.invoke(
        app,
        ["plan-path", "-w", str(ws), "--initial", str(first), "--desired", str(last),
         "--fov-deg", "60", "--json"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    s = json.loads(result.stdout)
    assert s["task"] == "task"
    inner = [int(n[1:]) for n in s["path"][1:-1]]
    positions = [0, *inner, len(offsets) - 1]
    assert positions == sorted(positions)  # the path runs along the strip
    assert all(b - a <= 1 for a, b in zip(positions[:-1], positions[1:], strict=True))  # overlaps
    base = read_base(ws / "base.h5")
    assert base.kind == "folder" and len(base.names) == len(offsets)
    path, gt, _ = read_path(ws / "paths" / "task.h5")
    assert gt is None  # no ground truth from real images
