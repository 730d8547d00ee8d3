"""capture-base through typer's CliRunner and through a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
from typer.testing import CliRunner

from vismem.cli.main import app

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def flat(text: str) -> str:
    """Error paragraphs are wrapped for the terminal; compare them unwrapped."""
    return " ".join(text.split())


def test_help_documents_every_option():
    result = invoke("capture-base", "--help")
    assert result.exit_code == 0
    for opt in (
        "--workspace",
        "--config",
        "--images",
        "--intrinsics",
        "--fov-deg",
        "--skip-bad",
        "--overwrite",
        "--json",
        "--verbose",
        "--quiet",
        "--debug",
    ):
        assert opt in result.output


def test_folder_import_json_summary(tmp_path, photo_folder):
    ws = tmp_path / "ws"
    result = invoke("capture-base", "-w", ws, "--images", photo_folder, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary == {
        "stage": "capture-base",
        "base": str(ws / "base.h5"),
        "images": 4,
        "skipped": [],
    }
    assert "field of view of 60 degrees" in result.stderr
    with h5py.File(ws / "base.h5") as f:
        assert f.attrs["schema"] == "vismem.base" and "ground_truth" not in f


def test_existing_base_is_kept_without_overwrite(tmp_path, photo_folder):
    ws = tmp_path / "ws"
    assert invoke("capture-base", "-w", ws, "--images", photo_folder, "-q").exit_code == 0
    before = (ws / "base.h5").read_bytes()
    result = invoke("capture-base", "-w", ws, "--images", photo_folder)
    assert result.exit_code == 2 and "--overwrite" in flat(result.stderr)
    assert (ws / "base.h5").read_bytes() == before
    assert invoke("capture-base", "-w", ws, "--images", photo_folder, "--overwrite").exit_code == 0


def test_bad_input_exit_2_one_paragraph_no_traceback(tmp_path, photo_folder):
    (photo_folder / "bad.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
    ws = tmp_path / "ws"
    result = invoke("capture-base", "-w", ws, "--images", photo_folder)
    assert result.exit_code == 2
    assert "bad.jpg" in result.stderr and "Traceback" not in result.stderr
    assert not (ws / "base.h5").exists()
    result = invoke("capture-base", "-w", ws, "--images", photo_folder, "--skip-bad", "--json")
    assert result.exit_code == 0 and json.loads(result.stdout)["skipped"] == ["bad.jpg"]
    bad_cfg = tmp_path / "c.yaml"
    bad_cfg.write_text("base:\n  heights_m: [0.3, oops]\n")
    result = invoke("capture-base", "-w", tmp_path / "ws2", "--config", bad_cfg)
    assert result.exit_code == 2 and "base.heights_m[1]: expected a number" in flat(result.stderr)


def test_real_subprocess(tmp_path, photo_folder):
    ws = tmp_path / "ws"
    proc = subprocess.run(
        [sys.executable, "-m", "vismem", "capture-base", "-w", str(ws), "--images",
         str(photo_folder), "--json", "--fov-deg", "70"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["images"] == 4
    proc = subprocess.run(
        [sys.executable, "-m", "vismem", "capture-base", "-w", str(ws / "2"), "--images",
         str(tmp_path / "nowhere")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and "nowhere: not a folder" in flat(proc.stderr)
    assert "Traceback" not in proc.stderr
