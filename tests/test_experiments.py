"""The paper's two experiments (§IV) on a small task: the three methods from the same view.

A (Fig. 6, 7): every method converges on it. The paper's claim that the proposed method's
principal-point path in ψ0 is shorter than both baselines' is what
``benchmarks/compare_methods.py`` measures over batches of tasks (docs/EXPERIMENT-A.md); no
test asserts an ordering between methods.
B (Fig. 8): with two intermediate path images replaced by their 180° in-plane rotations
(plan-path's ``apply_rotations``), the proposed method's 3D trajectory stays nearly the
same (mean distance ≤ 1 % of the path length, trajectories compared after arc-length
resampling), while the baselines make the useless rotations (or fail trying).

The task: a U-turn of five views over the default scene (down the left column, along
the bottom row, up into the right column), the free camera, ψ0's pose as the start.
Six closed loops: ~17 s on an idle 2-core machine, twice that under load (hence slow).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from servo_fixtures import make_path, pose, resample_by_arc_length

from vismem.servo.baselines import make_baseline
from vismem.servo.config import ServoConfig
from vismem.servo.controller import PotentialController
from vismem.servo.loop import LoopConfig, run_closed_loop
from vismem.sim import FreeCamera
from vismem.stages.plan_path import apply_rotations

#: a short U-turn over the default scene (x, y in metres, 0.3 m above the plane)
U_TURN = [(-0.24, 0.05), (-0.21, -0.09), (-0.05, -0.14), (0.12, -0.14), (0.23, -0.04)]
ROTATED = {1: 180.0, 3: 180.0}  # images b and d
#: views b, c, d moved across the corridor, alternately out of, into and out of the U
OUTWARD = [None, (-0.7071, -0.7071), (0.0, -1.0), (0.0, -1.0), None]
SHIFT_M = 0.04
METHODS = ("potential", "ibvs-sequential", "ibvs-switching")


def _run(path, sp, method):
    shared = ServoConfig()
    loop = LoopConfig(max_steps=4000)
    if method == "potential":
        ctrl = PotentialController(path, sp.renderer.K, shared)
    else:
        ctrl = make_baseline(method, path, sp.renderer.K, None, shared, loop.dt_s)
    return run_closed_loop(
        path, shared, FreeCamera(sp.poses[0]), sp.renderer, loop, sp.poses[-1], controller=ctrl
    )


@pytest.fixture(scope="module")
def task():
    return make_path([pose(x, y) for x, y in U_TURN])


@pytest.fixture(scope="module")
def runs_A(task):
    return {m: _run(task.path, task, m) for m in METHODS}


@pytest.fixture(scope="module")
def rotated_path(task):
    path = copy.deepcopy(task.path)
    gt = [p.copy() for p in task.poses]
    apply_rotations(path, [im.point_ids.copy() for im in path.images], ROTATED, gt)
    return path


@pytest.fixture(scope="module")
def runs_B(task, rotated_path):
    return {m: _run(rotated_path, task, m) for m in METHODS}


@pytest.fixture(scope="module")
def runs_shifted():
    poses = []
    for k, ((x, y), n) in enumerate(zip(U_TURN, OUTWARD, strict=True)):
        if n is not None:
            sign = 1.0 if k % 2 else -1.0
            x, y = x + sign * SHIFT_M * n[0], y + sign * SHIFT_M * n[1]
        poses.append(pose(x, y))
    sp = make_path(poses)
    return {m: _run(sp.path, sp, m) for m in METHODS}


def _positions(res) -> np.ndarray:
    return np.array([T[:3, 3] for T in res.rows["w_T_c"]])


def test_resampling_is_by_arc_length():
    P = np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 3, 0]])  # a repeated point too
    Q, length = resample_by_arc_length(P, 5)
    assert length == pytest.approx(4.0)
    assert np.allclose(Q, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 2, 0], [1, 3, 0]])


@pytest.mark.slow
def test_experiment_A_every_method_converges(runs_A):
    for m, res in runs_A.items():
        assert res.converged, (m, res.reason)
        assert res.summary["final_error_mm"] <= 1.0, m
        assert res.summary["final_error_deg"] <= 0.1, m


@pytest.mark.slow
def test_experiment_B_potential_trajectory_invariant(runs_A, runs_B):
    a, b = runs_A["potential"], runs_B["potential"]
    assert b.converged, b.reason
    A, length = resample_by_arc_length(_positions(a))
    B, _ = resample_by_arc_length(_positions(b))
    mean_dist = float(np.mean(np.linalg.norm(A - B, axis=1)))
    assert mean_dist <= 0.01 * length, (mean_dist, length)
    # nor does it turn more
    assert b.summary["rotation_deg"] <= a.summary["rotation_deg"] + 5.0


@pytest.mark.slow
def test_potential_trajectory_independent_of_the_intermediate_views_positions(runs_A, runs_shifted):
    # §IV-B's argument made for a translation: with views b, c, d moved 4 cm across the
    # corridor (start and goal unchanged) the potential's trajectory stays where it was
    # (measured 1.0 % of the path length), the baselines', which head for the views, move
    # (switching 3.0 %, sequential 3.3 %); docs/EXPERIMENT-A.md, section 3
    moved = {}
    for m in METHODS:
        assert runs_shifted[m].converged, (m, runs_shifted[m].reason)
        A, length = resample_by_arc_length(_positions(runs_A[m]))
        B, _ = resample_by_arc_length(_positions(runs_shifted[m]))
        moved[m] = float(np.mean(np.linalg.norm(A - B, axis=1))) / length
    assert moved["potential"] <= 0.015, moved
    others = min(moved["ibvs-switching"], moved["ibvs-sequential"])
    assert moved["potential"] < 0.5 * others, moved


@pytest.mark.slow
def test_experiment_B_baselines_make_the_useless_rotations(runs_A, runs_B):
    # ibvs-sequential follows its plan through both rotated views: 4 half-turns more
    a, b = runs_A["ibvs-sequential"], runs_B["ibvs-sequential"]
    assert b.converged, b.reason
    assert b.summary["rotation_deg"] >= a.summary["rotation_deg"] + 4 * 170.0
    # ibvs-switching: plain IBVS towards a view turned by 180° retreats along the optical
    # axis until the points are lost (the run fails; a run that got through would have had
    # to turn, i.e. traverse more rotation)
    a, b = runs_A["ibvs-switching"], runs_B["ibvs-switching"]
    if b.converged:
        assert b.summary["rotation_deg"] > a.summary["rotation_deg"] + 90.0
    else:
        assert b.reason.startswith(("lost", "stall", "robot", "max steps")), b.reason
        z = _positions(b)[:, 2]
        assert z.max() > z[0] + 0.1  # the retreat
