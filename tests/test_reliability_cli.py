"""Every failure of the input or the environment, through the real CLI in a subprocess.

One row per case (docs/RELIABILITY.md lists them with their outcome). Each row asserts
the exit code, that stderr names the culprit, that no traceback is printed, that ``--json``
prints ``{"stage", "error": {"code", "message"}}``, and that the workspace's files are
unchanged byte for byte (a row on a new workspace: that it was not created).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import pytest
from reliability_support import (
    can_drop_privileges,
    copy_workspace,
    encoded,
    flat,
    nobody_cannot_run_vismem,
    png_header_only,
    textured,
    tree_hashes,
    vismem,
)
from workspace_fixtures import PAPER_CONFIG


@dataclass
class Case:
    id: str
    argv: tuple[str, ...]
    code: int
    culprit: tuple[str, ...]
    setup: Callable[[Path, Path], None] | None = None
    #: the command writes into a copy of the shared workspace (else into a new folder)
    fixture: bool = True
    not_in: tuple[str, ...] = ()
    run: dict = field(default_factory=dict)


# --- the inputs the rows make --------------------------------------------------------------


def folder(*files: tuple[str | bytes, bytes]) -> Callable[[Path, Path], None]:
    def setup(inp: Path, ws: Path) -> None:
        d = inp / "d"
        d.mkdir()
        for name, data in files:
            target = os.path.join(os.fsencode(d), os.fsencode(name))
            with open(target, "wb") as f:
                f.write(data)

    return setup


def text_file(name: str, text: str | bytes) -> Callable[[Path, Path], None]:
    def setup(inp: Path, ws: Path) -> None:
        data = text.encode() if isinstance(text, str) else text
        (inp / name).write_bytes(data)

    return setup


def both(*setups) -> Callable[[Path, Path], None]:
    def setup(inp: Path, ws: Path) -> None:
        for s in setups:
            s(inp, ws)

    return setup


PNG = encoded(textured(0), ".png")
PNG_B = encoded(textured(1), ".png")
JPG = encoded(textured(2), ".jpg")
GOOD = folder(("a.png", PNG), ("b.png", PNG_B))
K_OK = "fx: 200\nfy: 200\ncx: 80\ncy: 60\n"

# 9 levels of 9 aliases: a few hundred bytes that expand to 9**9 values
BOMB = "a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
    f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]\n" for i in range(1, 9)
)
BOMB += "base:\n  heights_m: *a8\n"


def damage_features(how: str) -> Callable[[Path, Path], None]:
    def setup(inp: Path, ws: Path) -> None:
        f5 = ws / "features.h5"
        if how == "missing":
            f5.unlink()
        elif how == "other schema":
            shutil.copy(ws / "graph.h5", f5)
        elif how in ("future version", "version text"):
            with h5py.File(f5, "a") as f:
                f.attrs["schema_version"] = 99 if how == "future version" else "one"
        elif how == "truncated":
            data = f5.read_bytes()
            f5.write_bytes(data[: len(data) // 2])
        elif how == "garbage":
            f5.write_bytes(np.random.default_rng(0).bytes(4096))
        elif how == "deleted dataset":
            with h5py.File(f5, "a") as f:
                first = sorted(f["images"])[0]
                del f["images"][first]["descriptors"]
        elif how == "overwritten block":
            data = bytearray(f5.read_bytes())
            data[2048 : 2048 + 8192] = b"\xff" * 8192  # the object headers after the superblock
            f5.write_bytes(bytes(data))
        else:
            raise AssertionError(how)

    return setup


def touch_h5(name: str) -> Callable[[Path, Path], None]:
    """Change an artefact's bytes (as a rebuild would) without breaking it."""

    def setup(inp: Path, ws: Path) -> None:
        with h5py.File(ws / name, "a") as f:
            f.attrs["rebuilt"] = 1

    return setup


def features_rebuilt_graph_updated(inp: Path, ws: Path) -> None:
    """features.h5 rebuilt and graph.h5 with it, index.h5 left from the old features."""
    from vismem.artefacts import file_sha256

    touch_h5("features.h5")(inp, ws)
    with h5py.File(ws / "graph.h5", "a") as f:
        inputs = json.loads(f.attrs["inputs_sha256"])
        inputs["features"] = file_sha256(ws / "features.h5")
        f.attrs["inputs_sha256"] = json.dumps(inputs, sort_keys=True)


WS_AS_FILE = text_file("file", "not a folder")
CFG = str(PAPER_CONFIG)

CASES = [
    # --- folders of images (capture-base --images into a new workspace) --------------------
    Case("folder empty", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("d: the folder is empty",), folder(), fixture=False),
    Case("folder of non-images", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("no image file",), folder(("notes.txt", b"hello")), fixture=False),
    Case("truncated PNG", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("a.png", "cannot be decoded", "--skip-bad"), folder(("a.png", PNG[:80])),
         fixture=False),
    Case("truncated JPEG", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("a.jpg", "cannot be decoded"), folder(("a.jpg", JPG[:200]), ("b.png", PNG)),
         fixture=False),
    Case("zero-byte image", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("a.png", "cannot be decoded"), folder(("a.png", b""), ("b.png", PNG)), fixture=False),
    Case("huge header (over OpenCV's limit)",
         ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("a.png", "100000x100000", "limit"), folder(("a.png", png_header_only(100000, 100000))),
         fixture=False),
    Case("huge header under --skip-bad, nothing left",
         ("capture-base", "-w", "{new}", "--images", "{in}/d", "--skip-bad"), 2,
         ("none of the image files could be decoded",),
         folder(("a.png", png_header_only(100000, 100000))), fixture=False),
    Case("header over vismem's 64 Mpx", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("9000x9000", "64 Mpx"), folder(("a.png", png_header_only(9000, 9000))), fixture=False),
    Case("non-UTF-8 file name", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("not valid UTF-8", "\\xff"), folder((b"\xff\xfe.png", PNG), ("b.png", PNG_B)),
         fixture=False),
    Case("same stem", ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("same name 'a'",), folder(("a.png", PNG), ("a.jpg", JPG)), fixture=False),
    # --- intrinsics -------------------------------------------------------------------------
    Case("intrinsics file missing",
         ("capture-base", "-w", "{new}", "--images", "{in}/d", "--intrinsics", "{in}/K.yaml"), 2,
         ("K.yaml: intrinsics file not found",), GOOD, fixture=False),
    Case("intrinsics key missing",
         ("capture-base", "-w", "{new}", "--images", "{in}/d", "--intrinsics", "{in}/K.yaml"), 2,
         ("K.yaml", "missing cy"), both(GOOD, text_file("K.yaml", "fx: 200\nfy: 200\ncx: 80\n")),
         fixture=False),
    Case("negative focal length",
         ("capture-base", "-w", "{new}", "--images", "{in}/d", "--intrinsics", "{in}/K.yaml"), 2,
         ("K.yaml", "must be positive"),
         both(GOOD, text_file("K.yaml", K_OK.replace("fx: 200", "fx: -200"))), fixture=False),
    Case("NaN focal length",
         ("capture-base", "-w", "{new}", "--images", "{in}/d", "--intrinsics", "{in}/K.yaml"), 2,
         ("K.yaml", "fx", "finite"),
         both(GOOD, text_file("K.yaml", K_OK.replace("fx: 200", "fx: .nan"))), fixture=False),
    Case("principal point outside the image",
         ("capture-base", "-w", "{new}", "--images", "{in}/d", "--intrinsics", "{in}/K.yaml"), 2,
         ("K.yaml", "outside image"),
         both(GOOD, text_file("K.yaml", K_OK.replace("cx: 80", "cx: 8000"))), fixture=False),
    Case("intrinsics for an unknown image",
         ("capture-base", "-w", "{new}", "--images", "{in}/d", "--intrinsics", "{in}/K.yaml"), 2,
         ("K.yaml", "images.zzz", "no image 'zzz'"),
         both(GOOD, text_file("K.yaml", K_OK + "images:\n  zzz: {fx: 1, fy: 1, cx: 1, cy: 1}\n")),
         fixture=False),
    # --- configs ----------------------------------------------------------------------------
    Case("unknown key, did you mean", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("c.yaml", "base.spacng_m: unknown key", "Did you mean 'spacing_m'"),
         text_file("c.yaml", "base:\n  spacng_m: 0.1\n"), fixture=False),
    Case("unknown section", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("c.yaml", "sevro: unknown section", "Did you mean 'servo'"),
         text_file("c.yaml", "sevro: {}\n"), fixture=False),
    Case("wrong type", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("base.spacing_m: expected a number",), text_file("c.yaml", "base:\n  spacing_m: abc\n"),
         fixture=False),
    Case("out of range", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("base.spacing_m", "below the minimum"),
         text_file("c.yaml", "base:\n  spacing_m: 1e-9\n"), fixture=False),
    Case("NaN in a config", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("base.spacing_m: expected a finite number",),
         text_file("c.yaml", "base:\n  spacing_m: .nan\n"), fixture=False),
    Case("infinity in a list", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("base.heights_m[1]: expected a finite number",),
         text_file("c.yaml", "base:\n  heights_m: [0.3, .inf]\n"), fixture=False),
    Case("duplicate key", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("c.yaml", "line 3", "duplicate key 'spacing_m'"),
         text_file("c.yaml", "base:\n  spacing_m: 0.1\n  spacing_m: 0.2\n"), fixture=False),
    Case("not YAML", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("c.yaml: not valid YAML at line",), text_file("c.yaml", "base: [0.1,\n"), fixture=False),
    Case("not a mapping", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("c.yaml", "mapping of sections"), text_file("c.yaml", "- 1\n- 2\n"), fixture=False),
    Case("binary config", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("c.yaml: not a text file",),
         text_file("c.yaml", np.random.default_rng(1).bytes(512)), fixture=False),
    Case("alias bomb", ("capture-base", "-w", "{new}", "-c", "{in}/c.yaml"), 2,
         ("c.yaml", "alias *a0 refused"), text_file("c.yaml", BOMB), fixture=False),
    Case("config file missing", ("capture-base", "-w", "{new}", "-c", "{in}/nope.yaml"), 2,
         ("nope.yaml: config file not found",), fixture=False),
    Case("task pose under the plane",
         ("plan-path", "-w", "{ws}", "-c", "{in}/c.yaml"), 2,
         ("task.initial.xyz", "above the plane"),
         text_file("c.yaml", "task:\n  name: under\n  initial: {xyz: [0.0, 0.0, -0.3]}\n")),
    Case("servo-sim with another camera than the base's",
         ("servo-sim", "-w", "{ws}", "-c", "{in}/c.yaml", "--task", "paper"), 2,
         ("c.yaml", "camera.fx", "capture-base"), text_file("c.yaml", "camera:\n  fx: 500.0\n")),
    # --- artefacts --------------------------------------------------------------------------
    Case("artefact missing", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5 does not exist", "vismem build-graph"), damage_features("missing")),
    Case("artefact of another schema", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5 has schema 'vismem.graph'",), damage_features("other schema")),
    Case("artefact of a future version", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5", "version 99"), damage_features("future version")),
    Case("schema_version not a number", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5", "version 'one'"), damage_features("version text")),
    Case("truncated artefact", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5", "build-graph"), damage_features("truncated")),
    Case("garbage artefact", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5 is not a readable HDF5 file",), damage_features("garbage")),
    Case("deleted dataset", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5 is damaged", "build-graph"), damage_features("deleted dataset")),
    Case("overwritten block", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5",), damage_features("overwritten block")),
    Case("stale features (base rebuilt)", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5 is stale", "base.h5", "vismem build-graph"), touch_h5("base.h5")),
    Case("stale graph (features rebuilt)",
         ("plan-path", "-w", "{ws}", "-c", CFG, "--overwrite"), 2,
         ("graph.h5 is stale", "features.h5", "vismem build-graph"), touch_h5("features.h5")),
    Case("stale index (features rebuilt)",
         ("plan-path", "-w", "{ws}", "-c", CFG, "--overwrite"), 2,
         ("index.h5 is stale", "vismem index"), features_rebuilt_graph_updated),
    Case("stale path (base rebuilt)", ("servo-sim", "-w", "{ws}", "--task", "paper"), 2,
         ("paths/paper.h5 is stale", "vismem plan-path"), touch_h5("base.h5")),
    # --- the workspace ----------------------------------------------------------------------
    Case("workspace is a file", ("capture-base", "-w", "{in}/file", "-c", CFG), 2,
         ("file is a file, not a folder",), WS_AS_FILE, fixture=False),
    Case("workspace under a file", ("capture-base", "-w", "{in}/file/ws", "-c", CFG), 2,
         ("file is a file, not a folder",), WS_AS_FILE, fixture=False),
    Case("empty workspace path", ("capture-base", "-w", "", "-c", CFG), 2,
         ("an empty path is not a workspace",), fixture=False),
    # --- numbers on the command line --------------------------------------------------------
    Case("--rotate-image NaN",
         ("plan-path", "-w", "{ws}", "-c", CFG, "--task", "r", "--rotate-image", "2:nan"), 2,
         ("--rotate-image", "INDEX:DEGREES", "2:nan")),
    Case("--jobs above the cores", ("build-graph", "-w", "{ws}", "--overwrite", "--jobs", "100000"),
         2, ("--jobs 100000", "at most")),
    Case("--fov-deg NaN", ("capture-base", "-w", "{new}", "--images", "{in}/d", "--fov-deg", "nan"),
         2, ("--fov-deg",), GOOD, fixture=False),
    # --- messages name only options the command has -----------------------------------------
    Case("plan-path undecodable --initial",
         ("plan-path", "-w", "{ws}", "--initial", "{in}/a.png", "--desired", "{in}/a.png"), 2,
         ("a.png", "cannot be decoded"), text_file("a.png", b"\x89PNG broken"),
         not_in=("--skip-bad",)),
    Case("index --query undecodable", ("index", "-w", "{ws}", "--query", "{in}/a.png"), 2,
         ("a.png", "cannot be decoded"), text_file("a.png", b"\x89PNG broken"),
         not_in=("--skip-bad",)),
    Case("plan-path non-UTF-8 --initial",
         ("plan-path", "-w", "{ws}", "--initial", b"{in}/\xff.png", "--desired", "{in}/a.png"), 2,
         ("not valid UTF-8",), text_file("a.png", PNG)),
    # --- a full disk (a file-size limit: every write past it fails with EFBIG) --------------
    Case("disk full: index", ("index", "-w", "{ws}", "--overwrite"), 2,
         ("index.h5", "file-size limit"), run={"fsize": 1 << 20}),
    # 1 MiB falls inside the descriptors of the second image written to features.h5, a
    # dataset written to disk as it comes (index.h5's 1 MiB: inside its one descriptor array)
    Case("disk full: build-graph (features)", ("build-graph", "-w", "{ws}", "--overwrite"), 2,
         ("features.h5", "file-size limit"), run={"fsize": 1 << 20}),
    Case("disk full: plan-path", ("plan-path", "-w", "{ws}", "-c", CFG, "--overwrite"), 2,
         ("paths/paper.h5", "file-size limit"), run={"fsize": 64 << 10}),
    Case("disk full: capture-base (simulated)", ("capture-base", "-w", "{new}", "-c", CFG), 2,
         ("base.h5", "file-size limit"), fixture=False, run={"fsize": 1 << 20}),
    Case("disk full: capture-base (folder)",
         ("capture-base", "-w", "{new}", "--images", "{in}/d"), 2,
         ("base.h5", "file-size limit"), GOOD, fixture=False, run={"fsize": 16 << 10}),
]  # fmt: skip


def _expand(arg, inp: Path, ws: Path, new: Path):
    if isinstance(arg, bytes):
        return os.fsencode(str(inp)) + arg[len(b"{in}") :] if arg.startswith(b"{in}") else arg
    return arg.replace("{in}", str(inp)).replace("{ws}", str(ws)).replace("{new}", str(new))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_refused_cleanly(case: Case, tmp_path: Path, paper_workspace: Path):
    inp = tmp_path / "in"
    inp.mkdir()
    ws = copy_workspace(paper_workspace, tmp_path / "ws") if case.fixture else tmp_path / "new"
    if case.setup is not None:
        case.setup(inp, ws)
    before = tree_hashes(ws)
    argv = [_expand(a, inp, ws, tmp_path / "new") for a in case.argv]
    argv.append("--json")
    proc = vismem(*argv, **case.run)
    err = flat(proc.stderr)
    assert proc.returncode == case.code, proc.stderr
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr
    for culprit in case.culprit:
        assert culprit in err, f"{culprit!r} not in: {err}"
    for absent in case.not_in:
        assert absent not in err
    assert len(proc.stderr) < 3000  # one paragraph, never a dump
    out = json.loads(proc.stdout)  # usage errors of the option parser included
    assert out["error"]["code"] == case.code and out["stage"] == case.argv[0]
    assert case.culprit[0] in flat(out["error"]["message"])
    assert tree_hashes(ws) == before
    if not case.fixture:
        assert not (tmp_path / "new").exists()


# --- the workspace: read-only, locked ------------------------------------------------------


def test_read_only_workspace(tmp_path: Path, paper_workspace: Path):
    import tempfile

    # under a world-readable folder: the test's tmp_path is private to its owner
    root = Path(tempfile.mkdtemp(prefix="vismem-ro-"))
    try:
        os.chmod(root, 0o755)
        ws = copy_workspace(paper_workspace, root / "ws")
        before = tree_hashes(ws)
        if can_drop_privileges():
            if why := nobody_cannot_run_vismem():
                pytest.skip(why)
            proc = vismem("index", "-w", ws, "--overwrite", "--json", as_nobody=True)
        else:
            os.chmod(ws, 0o555)
            proc = vismem("index", "-w", ws, "--overwrite", "--json")
            os.chmod(ws, 0o755)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert str(ws) in flat(proc.stderr) and "cannot write here" in flat(proc.stderr)
        assert json.loads(proc.stdout)["error"]["code"] == 2
        assert tree_hashes(ws) == before
    finally:
        shutil.rmtree(root, ignore_errors=True)


def test_locked_workspace_names_the_holder(tmp_path: Path, paper_workspace: Path):
    ws = copy_workspace(paper_workspace, tmp_path / "ws")
    lock = ws / ".vismem.lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB, 0, 0)  # as capture-base/build-graph/index
        before = tree_hashes(ws)
        for argv in (("index", "-w", ws, "--overwrite"), ("servo-sim", "-w", ws, "--task", "x")):
            proc = vismem(*argv)
            err = flat(proc.stderr)
            assert proc.returncode == 2, proc.stderr
            assert f"in use by another vismem run (pid {os.getpid()}:" in err
            assert "pytest" in err or "python" in err  # the holder's command line
        assert tree_hashes(ws) == before
    finally:
        os.close(fd)
    # released: the same command runs
    assert vismem("index", "-w", ws, "--overwrite", "-q").returncode == 0


def test_shared_writers_lock_their_own_outputs(tmp_path: Path, paper_workspace: Path):
    """plan-path, servo-sim and report share the workspace and lock each output: another
    task's run proceeds, the same output and the exclusive stages are refused."""
    from vismem.lock import claim, workspace_lock

    ws = copy_workspace(paper_workspace, tmp_path / "ws")
    with workspace_lock(ws, shared=True):
        claim(ws, ws / "paths" / "paper.h5")  # as a plan-path of task paper would
        before = tree_hashes(ws)
        proc = vismem("plan-path", "-w", ws, "-c", CFG, "--overwrite")
        assert proc.returncode == 2, proc.stderr
        assert "paths/paper.h5 is being written by another vismem run (pid" in flat(proc.stderr)
        proc = vismem("build-graph", "-w", ws, "--overwrite")
        assert proc.returncode == 2 and "in use by another vismem run" in flat(proc.stderr)
        assert tree_hashes(ws) == before
        # another task's output is free: this run is refused for its own reason only
        proc = vismem("servo-sim", "-w", ws, "--task", "nothing")
        assert proc.returncode == 2 and "paths/nothing.h5 does not exist" in flat(proc.stderr)


def test_stale_temporaries_of_dead_runs_are_removed(tmp_path: Path, paper_workspace: Path):
    ws = copy_workspace(paper_workspace, tmp_path / "ws")
    dead = 2**22 + 12345  # above pid_max's default: no such process
    leftovers = [ws / f".graph.h5.{dead}.tmp", ws / f".features.h5.{dead}.tmp",
                 ws / "paths" / f".paper.h5.{dead}.tmp"]  # fmt: skip
    for p in leftovers:
        p.write_bytes(b"half-written")
    mine = ws / f".index.h5.{os.getpid()}.tmp"  # a live process's: kept
    mine.write_bytes(b"live")
    proc = vismem("index", "-w", ws, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert not any(p.exists() for p in leftovers) and mine.exists()
    assert "left by an interrupted run" in proc.stderr


def test_images_folder_compared_by_content(tmp_path: Path):
    d = tmp_path / "d"
    folder(("a.png", PNG), ("b.png", PNG_B))(tmp_path, tmp_path)
    ws = tmp_path / "ws"
    assert vismem("build-graph", "-w", ws, "--images", d, "-q").returncode == 0
    again = vismem("build-graph", "-w", ws, "--images", d, "--overwrite")
    assert again.returncode == 0 and "reused" in again.stderr
    (d / "b.png").write_bytes(encoded(textured(7), ".png"))  # same name and folder, new image
    before = tree_hashes(ws)
    proc = vismem("build-graph", "-w", ws, "--images", d, "--overwrite")
    assert proc.returncode == 2 and "not made from the images now in" in flat(proc.stderr)
    assert tree_hashes(ws) == before
    proc = vismem("build-graph", "-w", ws, "--images", d, "--overwrite")
    assert proc.returncode == 2 and "capture-base" in flat(proc.stderr)
    assert tree_hashes(ws) == before


def test_pybullet_banner_silent_and_json_of_a_failed_task(tmp_path: Path, paper_workspace):
    ws = copy_workspace(paper_workspace, tmp_path / "ws")
    proc = vismem("servo-sim", "-w", ws, "--task", "paper", "--max-steps", "2", "-q", "--json")
    assert proc.returncode == 1, proc.stderr
    assert "pybullet build time" not in proc.stderr
    out = json.loads(proc.stdout)
    assert out["stage"] == "servo-sim" and out["error"]["code"] == 1
    assert out["runs"][0]["steps"] == 2  # the failed task's summary is kept


def test_unreadable_image_under_skip_bad_says_why(tmp_path: Path):
    import tempfile

    root = Path(tempfile.mkdtemp(prefix="vismem-perm-"))
    try:
        os.chmod(root, 0o777)  # the new workspace is made by the (unprivileged) command
        folder(("a.png", PNG), ("b.png", PNG_B), ("c.png", PNG))(root, root)
        os.chmod(root / "d", 0o755)
        (root / "d" / "c.png").chmod(0o000)
        argv = ("capture-base", "-w", root / "ws", "--images", root / "d", "--skip-bad", "--json")
        if can_drop_privileges() and (why := nobody_cannot_run_vismem()):
            pytest.skip(why)
        proc = vismem(*argv, as_nobody=True) if can_drop_privileges() else vismem(*argv)
        assert proc.returncode == 0, proc.stderr
        err = flat(proc.stderr)
        assert "c.png: cannot be read (Permission denied)" in err and "cannot be decoded" not in err
        assert json.loads(proc.stdout)["skipped"] == ["c.png"]
    finally:
        shutil.rmtree(root, ignore_errors=True)
