"""The trajectory is set by geometry, not by the speed: every gain × 3 and × 1/3.

On the paper task (configs/paper.yaml, free camera, the default saturation) each method is
run with its gains as configured and with every one of them (the potential's ε and its
appearance term's two gains, IBVS's λ, the final law's ε) multiplied by 3 and by 1/3. The
camera centre's trajectory may move by at most 1 % of its length (the mean distance
between the arc-length-resampled trajectories, experiment B's measure), its orientation
by at most 1° on average, and the principal point's path in ψ0 by at most 2 %.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from servo_fixtures import trajectory_shift
from workspace_fixtures import PAPER_CONFIG

from vismem.config import load_config
from vismem.servo.loop import run_closed_loop
from vismem.sim.robot import FreeCamera
from vismem.stages.servo_sim import make_controller

METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
SCALES = (3.0, 1.0 / 3.0)


def scaled(cfg, s: float):
    """``cfg`` with every gain of the three methods multiplied by ``s``."""
    sv = cfg.servo
    pot = dataclasses.replace(
        sv.potential,
        gain=s * sv.potential.gain,
        distance_gain=s * sv.potential.distance_gain,
        tilt_gain=s * sv.potential.tilt_gain,
    )
    fin = dataclasses.replace(sv.final, gain=s * sv.final.gain)
    cfg = cfg.replace("servo", dataclasses.replace(sv, potential=pot, final=fin))
    for sec in ("ibvs_sequential", "ibvs_switching"):
        b = getattr(cfg, sec)
        cfg = cfg.replace(sec, dataclasses.replace(b, gain=s * b.gain))
    return cfg


@pytest.fixture(scope="module")
def paper_task(paper_workspace):
    from vismem.base import read_scene_yaml
    from vismem.config import config_from_yaml
    from vismem.path_io import read_path
    from vismem.sim.render import Renderer
    from vismem.sim.scene import Scene
    from vismem.workspace import Workspace

    ws = Workspace(paper_workspace)
    path, gt, _ = read_path(ws.path("paper"))
    world = config_from_yaml(read_scene_yaml(ws.base))
    return path, gt, Renderer(Scene.from_config(world.scene), world.camera), world.camera.K


def _run(task, method: str, s: float):
    path, gt, renderer, K = task
    cfg = scaled(load_config(PAPER_CONFIG), s)
    ctrl = make_controller(method, cfg, path, K)
    return run_closed_loop(
        path, cfg.servo, FreeCamera(gt[0]), renderer, cfg.loop, gt[-1],
        rng=np.random.default_rng(cfg.loop.seed), controller=ctrl,
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_gains_times_3_and_a_third_keep_the_trajectory(paper_task, method):
    ref = _run(paper_task, method, 1.0)
    assert ref.converged, ref.reason
    for s in SCALES:
        res = _run(paper_task, method, s)
        assert res.converged, (s, res.reason)
        shift, angle = trajectory_shift(ref.rows["w_T_c"], res.rows["w_T_c"])
        pp0, pp = ref.summary["pp_path_length_px"], res.summary["pp_path_length_px"]
        figures = (method, s, shift, angle, pp0, pp)
        assert shift <= 0.01, figures
        assert angle <= 1.0, figures
        assert abs(pp / pp0 - 1.0) <= 0.02, figures
