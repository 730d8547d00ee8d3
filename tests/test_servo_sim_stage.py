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

    n_m = load_config(PAPER_CONFIG).servo.perception.n_m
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
    assert result.exit_code == 2 and "expected ur5, free or unicycle" in result.stderr
    result = servo(ws, "--method", "magic")
    assert result.exit_code == 2 and "expected one of potential" in " ".join(result.stderr.split())
    result = servo(ws, "--task", "nope")
    assert result.exit_code == 2 and "plan-path" in " ".join(result.stderr.split())
    assert servo(ws, "--robot", "free", "--max-steps", "3").exit_code == 1
    result = servo(ws, "--robot", "free", "--max-steps", "3")
    assert result.exit_code == 2 and "--overwrite" in " ".join(result.stderr.split())


#: the views of seed 505 of benchmarks/batch_servo.py's supplementary "crossing" batch: with
#: the batch's occluder (a band crossing the image at t = 2-3 s) the view was lost for good
#: (docs/BENCHMARKS-servo-batch.md): the last homographies, fitted on the few points the
#: band left in one strip, predicted the hidden points ~30 px off, and the camera had moved
#: on them (i* fell back to 0) before it went blind
SEED_505_VIEWS = {
    "initial": dict(
        xyz=(-0.16426107512982363, 0.14543330383647068, 0.3122089179643221),
        yaw_deg=26.398930637293404,
        tilt_deg=1.970255519547039,
        tilt_azimuth_deg=298.79590818133187,
    ),
    "desired": dict(
        xyz=(0.2617833295764026, -0.09115691256677427, 0.29912240407286034),
        yaw_deg=8.00520352126778,
        tilt_deg=1.5092861452433888,
        tilt_azimuth_deg=202.83572383428142,
    ),
}


@pytest.mark.slow
def test_view_lost_to_an_occluder_is_reacquired(ws):
    """The camera stops while the view is lost, the last good homographies keep predicting,
    and the points enter again once the occluder has passed: the run converges."""
    import dataclasses

    from vismem.config import load_config
    from vismem.sim.views import ViewSpec
    from vismem.stages import plan_path, servo_sim

    cfg = load_config(PAPER_CONFIG)
    views = {k: ViewSpec(**v) for k, v in SEED_505_VIEWS.items()}
    cfg = cfg.replace("task", dataclasses.replace(cfg.task, name="occluded", **views))
    cfg = cfg.replace("robot", dataclasses.replace(cfg.robot, kind="ur5"))
    loop = dataclasses.replace(cfg.loop, occluder_start_s=2.0, occluder_duration_s=1.0, seed=505)
    cfg = cfg.replace("loop", loop)
    plan_path.run(cfg, ws, task="occluded")
    rec = read_run(servo_sim.run(cfg, ws, task="occluded", method="potential")[0])
    s = rec.summary
    assert s["blind_steps"] >= 3  # the view was lost: steps without any direct t_H_i
    assert s["converged"], s["reason"]
    assert s["final_error_mm"] <= 1.0 and s["final_error_deg"] <= 0.1
    # the camera stood still while blind
    blind = ~np.any(rec.steps["H_source"] == 1, axis=1)
    assert np.all(rec.steps["twist"][blind] == 0)
    assert s["min_visible"] == int(rec.steps["visible_selected"][~blind].min())
