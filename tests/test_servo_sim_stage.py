"""servo-sim on the paper task planned by the real pipeline (issue 5's acceptance)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner
from workspace_fixtures import PAPER_CONFIG

from vismem.cli.main import app
from vismem.run_io import STEP_KEYS, SUMMARY_KEYS, read_run

runner = CliRunner()


@pytest.fixture
def ws(paper_workspace, tmp_path):
    out = tmp_path / "ws"
    shutil.copytree(paper_workspace, out)
    return out


def servo(ws, *args):
    return runner.invoke(
        app, ["servo-sim", "-w", str(ws), "--config", str(PAPER_CONFIG), "--json", *args]
    )


def _check_converged_run(ws, robot):
    from vismem.config import load_config

    n_m = load_config(PAPER_CONFIG).servo.n_m
    rec = read_run(ws / "runs" / "paper" / "potential.h5")
    s = rec.summary
    assert s["converged"] and s["robot"] == robot
    assert s["final_error_mm"] <= 1.0 and s["final_error_deg"] <= 0.1
    assert s["min_visible"] >= n_m  # the visibility constraint held at every step
    assert s["max_tilt_deg"] <= 45.0
    assert np.all(rec.steps["visible_selected"] >= n_m)
    # the run really went through the final 2.5D phase, and i* climbed the path
    assert rec.steps["phase"][-1] == 1 and rec.steps["i_star"].max() >= 4
    assert rec.w_T_c is not None and rec.w_T_c.shape == (s["steps"], 4, 4)
    assert "plane distance" in rec.extra["translation_note"]
    return s


def test_free_camera_converges_on_the_paper_task(ws):
    result = servo(ws, "--robot", "free")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["stage"] == "servo-sim" and summary["task"] == "paper"
    (run,) = summary["runs"]
    assert set(SUMMARY_KEYS) <= set(run)
    s = _check_converged_run(ws, "free")
    assert run["steps"] == s["steps"] and run["final_error_mm"] == pytest.approx(
        s["final_error_mm"]
    )
    rec = read_run(ws / "runs" / "paper" / "potential.h5")
    assert set(rec.steps) <= set(STEP_KEYS)


@pytest.mark.slow
def test_ur5_converges_on_the_paper_task(ws):
    result = servo(ws)
    assert result.exit_code == 0, result.output
    _check_converged_run(ws, "ur5")
    rec = read_run(ws / "runs" / "paper" / "potential.h5")
    assert rec.steps["q"].shape == (rec.summary["steps"], 6)


def test_not_converged_is_exit_1_with_the_run_written(ws):
    result = servo(ws, "--robot", "free", "--max-steps", "5")
    assert result.exit_code == 1
    out = json.loads(result.stdout)
    assert out["runs"][0]["converged"] is False and "max steps" in out["runs"][0]["reason"]
    assert "did not converge" in " ".join(result.stderr.split())
    assert read_run(ws / "runs" / "paper" / "potential.h5").summary["steps"] == 5


def test_bad_input(ws):
    result = servo(ws, "--robot", "kuka")
    assert result.exit_code == 2 and "expected ur5 or free" in result.stderr
    result = servo(ws, "--method", "magic")
    assert result.exit_code == 2 and "expected one of potential" in " ".join(result.stderr.split())
    result = servo(ws, "--task", "nope")
    assert result.exit_code == 2 and "plan-path" in " ".join(result.stderr.split())
    assert servo(ws, "--robot", "free", "--max-steps", "3").exit_code == 1
    result = servo(ws, "--robot", "free", "--max-steps", "3")
    assert result.exit_code == 2 and "--overwrite" in " ".join(result.stderr.split())
