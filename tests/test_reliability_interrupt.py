"""Interruptions through the real CLI: a SIGKILL at a named point of every writing stage leaves
the previous artefact intact (or absent, never partial) and the next run succeeds; build-graph
resumes without redoing the pairs it had verified; SIGTERM and Ctrl-C end with one line and
exit 143 / 130 under the same guarantees. The kill points are vismem.killpoints'."""

from __future__ import annotations

import json
import re

import pytest
from reliability_support import copy_workspace, flat, tree_hashes, vismem
from workspace_fixtures import PAPER_CONFIG

CFG = str(PAPER_CONFIG)

#: a base of 3 x 3 views (36 pairs), checkpointed every 5 pairs
SMALL = """\
camera: {width: 320, height: 240, fx: 300.0, fy: 300.0}
base: {x_range_m: [-0.08, 0.08], y_range_m: [-0.08, 0.08], spacing_m: 0.08}
graph: {checkpoint_pairs: 5}
"""


def _temporaries(ws):
    return [p for p in ws.rglob(".*") if ".tmp" in p.name or p.name.endswith(".old")]


@pytest.fixture(scope="module")
def small_ws(tmp_path_factory):
    root = tmp_path_factory.mktemp("small")
    cfg = root / "small.yaml"
    cfg.write_text(SMALL)
    ws = root / "ws"
    for argv in (("capture-base", "-c", cfg), ("build-graph", "-c", cfg), ("index", "-c", cfg)):
        proc = vismem(argv[0], "-w", ws, *argv[1:], "-q")
        assert proc.returncode == 0, proc.stderr
    return ws, cfg


def _files(ws):
    """The workspace's files but the lock, which a killed holder leaves naming itself (the
    lock itself dies with its process)."""
    return {k: v for k, v in tree_hashes(ws).items() if k != ".vismem.lock"}


def _killed_then_rerun(ws, argv, artefact, rerun_code=0):
    before = _files(ws)
    proc = vismem(*argv, env={"VISMEM_KILL_AT": "before-rename"})
    assert proc.returncode == -9, proc.stderr
    after = _files(ws)
    # the previous artefact is exactly as it was (or still absent); only temporaries were added
    assert {k: v for k, v in after.items() if k in before} == before
    rel = str(artefact.relative_to(ws))
    assert (rel in after) == (rel in before)
    assert _temporaries(ws)  # the killed run's temporary file, complete but never renamed
    proc = vismem(*argv)
    assert proc.returncode == rerun_code, proc.stderr
    assert artefact.exists() and not _temporaries(ws)


def test_sigkill_capture_base_and_index(tmp_path, small_ws):
    ws = copy_workspace(small_ws[0], tmp_path / "ws")
    cfg = small_ws[1]
    capture = ("capture-base", "-w", ws, "-c", cfg, "--overwrite", "-q")
    _killed_then_rerun(ws, capture, ws / "base.h5")
    fresh = tmp_path / "fresh"
    _killed_then_rerun(fresh, ("capture-base", "-w", fresh, "-c", cfg, "-q"), fresh / "base.h5")
    # capture-base replaced the base: the index is rebuilt on features made from the same
    # rendering (the rendering is deterministic, the file's creation time is not)
    assert vismem("build-graph", "-w", ws, "-c", cfg, "--overwrite", "-q").returncode == 0
    _killed_then_rerun(ws, ("index", "-w", ws, "-c", cfg, "--overwrite", "-q"), ws / "index.h5")


@pytest.mark.slow
def test_sigkill_plan_servo_report(tmp_path, paper_workspace):
    ws = copy_workspace(paper_workspace, tmp_path / "ws")
    _killed_then_rerun(ws, ("plan-path", "-w", ws, "-c", CFG, "--overwrite", "-q"),
                       ws / "paths" / "paper.h5")  # fmt: skip
    servo = ("servo-sim", "-w", ws, "-c", CFG, "--max-steps", "3", "-q")
    _killed_then_rerun(ws, servo, ws / "runs" / "paper" / "potential.h5", rerun_code=1)
    _killed_then_rerun(ws, ("report", "-w", ws, "-q"), ws / "report" / "index.html")
    # and a full disk while the report is written: exit 2, the old report in place
    before = _files(ws)
    proc = vismem("report", "-w", ws, "--overwrite", fsize=256 << 10)
    assert proc.returncode == 2 and "file-size limit" in flat(proc.stderr), proc.stderr
    assert "Traceback" not in proc.stderr and _files(ws) == before


def _resumed(stderr: str) -> int:
    m = re.search(r"resuming: (\d+) verified pairs", stderr)
    return int(m.group(1)) if m else 0


def test_build_graph_resumes_without_redoing_pairs(tmp_path, small_ws):
    ws = copy_workspace(small_ws[0], tmp_path / "ws")
    cfg = small_ws[1]
    graph_before = tree_hashes(ws)["graph.h5"]
    argv = ("build-graph", "-w", ws, "-c", cfg, "--overwrite", "--json")
    proc = vismem(*argv, env={"VISMEM_KILL_AT": "checkpoint-chunk:3"})
    assert proc.returncode == -9
    assert tree_hashes(ws)["graph.h5"] == graph_before
    assert len(list((ws / "graph.partial").glob("chunk_*.npz"))) == 3
    proc = vismem(*argv)
    assert proc.returncode == 0, proc.stderr
    assert _resumed(proc.stderr) == 15  # 3 chunks of 5 pairs, not redone
    summary = json.loads(proc.stdout)
    assert summary["pairs_tested"] == 36 and not (ws / "graph.partial").exists()
    # the same graph as the uninterrupted build: same edges and inliers
    import h5py

    with h5py.File(small_ws[0] / "graph.h5") as a, h5py.File(ws / "graph.h5") as b:
        for key in ("i", "j", "inliers", "i_G_j"):
            assert (a["edges"][key][()] == b["edges"][key][()]).all()


@pytest.mark.parametrize(("sig", "code", "word"), [("TERM", 143, "terminated"),
                                                   ("INT", 130, "interrupted")])  # fmt: skip
def test_sigterm_and_ctrl_c(tmp_path, small_ws, sig, code, word):
    ws = copy_workspace(small_ws[0], tmp_path / "ws")
    cfg = small_ws[1]
    before = tree_hashes(ws)
    proc = vismem("build-graph", "-w", ws, "-c", cfg, "--overwrite", "-q",
                  env={"VISMEM_KILL_AT": f"checkpoint-chunk:2:{sig}"})  # fmt: skip
    assert proc.returncode == code, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith(("INFO", "WARNING"))]
    assert len(lines) == 1 and lines[0].startswith(word), proc.stderr
    assert "Traceback" not in proc.stderr
    after = tree_hashes(ws)
    assert after["graph.h5"] == before["graph.h5"] and not _temporaries(ws)
    # the checkpoint was kept: the next run resumes from it
    proc = vismem("build-graph", "-w", ws, "-c", cfg, "--overwrite")
    assert proc.returncode == 0 and _resumed(proc.stderr) == 10, flat(proc.stderr)
