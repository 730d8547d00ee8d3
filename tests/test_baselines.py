"""The IBVS baselines: the plan of ibvs-sequential against ground truth, and closed loops.

Ground truth (the fixture's camera poses) is used only here, to score; the
controllers see the images, the path and K.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from servo_fixtures import small_path

from vismem.geometry import (
    apply_homography,
    pixel_to_normalised,
    pose_inv,
    slerp_rotation,
    theta_u,
    twist_exp,
)
from vismem.servo.baselines import (
    IBVSSequentialConfig,
    IBVSSequentialController,
    IBVSSwitchingConfig,
    IBVSSwitchingController,
    make_baseline,
    plan_segments,
)
from vismem.servo.config import ServoConfig
from vismem.servo.loop import LoopConfig, pose_error, run_closed_loop
from vismem.servo.record import StepOutput
from vismem.sim import FreeCamera, plane_homography
from vismem.stages.plan_path import apply_rotations

D_TRUE = 0.3  # the fixture's cameras are 0.3 m above the plane


@pytest.fixture(scope="module")
def sp():
    return small_path()


@pytest.fixture(scope="module")
def sp_rot(sp):
    """The small path with ψ1 replaced by its 180° in-plane rotation (experiment B's edit)."""
    path = copy.deepcopy(sp.path)
    gt = [p.copy() for p in sp.poses]
    apply_rotations(path, [im.point_ids.copy() for im in path.images], {1: 180.0}, gt)
    return path, gt


def _run(path, K, poses0, poses_goal, renderer, method, max_steps=3000, cfg=None):
    shared = ServoConfig()
    loop = LoopConfig(max_steps=max_steps)
    ctrl = make_baseline(method, path, K, cfg, shared, loop.dt_s)
    res = run_closed_loop(
        path, shared, FreeCamera(poses0), renderer, loop, poses_goal, controller=ctrl
    )
    return res, ctrl


@pytest.fixture(scope="module")
def runs(sp):
    return {
        m: _run(sp.path, sp.renderer.K, sp.poses[0], sp.poses[-1], sp.renderer, m)
        for m in ("ibvs-sequential", "ibvs-switching")
    }


@pytest.fixture(scope="module")
def runs_rot(sp, sp_rot):
    path, gt = sp_rot
    out = {
        m: _run(path, sp.renderer.K, gt[0], gt[-1], sp.renderer, m)
        for m in ("ibvs-sequential", "ibvs-switching")
    }
    # ψ0 already sees N_M points of M_1, so by default switching leaves ψ1 at once; with
    # half of M_1 required it has to servo towards the rotated ψ1 first
    half = IBVSSwitchingConfig(switch_min_fraction=0.5)
    out["ibvs-switching-half"] = _run(
        path, sp.renderer.K, gt[0], gt[-1], sp.renderer, "ibvs-switching", cfg=half
    )
    return out


def _closest(W: list[np.ndarray], T: np.ndarray) -> tuple[int, float, float]:
    """Step index and (mm, deg) of the pose of W closest to T (mm + deg as the measure)."""
    e = np.array([pose_error(w, T) for w in W])
    k = int(np.argmin(e[:, 0] + e[:, 1]))
    return k, float(e[k, 0]), float(e[k, 1])


# --------------------------------------------------------------------------- the plan
def test_plan_matches_ground_truth_interpolation(sp):
    """s*(σ) of the plan = the projection seen from the truly interpolated camera; the
    feed-forward integrates to the true relative pose."""
    segs = plan_segments(sp.path, D_TRUE, 0.02, 15.0, 1.0)
    K = sp.renderer.K
    for i, seg in enumerate(segs):
        Ta, Tb = sp.poses[i], sp.poses[i + 1]
        a_T_b = pose_inv(Ta) @ Tb
        uv_b = sp.path.images[i + 1].points_uv
        for sigma in (0.0, 0.3, 0.7, 1.0):
            # ground-truth planned camera: slerp rotation, straight translation
            Ts = Ta.copy()
            Ts[:3, :3] = Ta[:3, :3] @ slerp_rotation(np.eye(3), a_T_b[:3, :3], sigma)
            Ts[:3, 3] = Ta[:3, 3] + sigma * (Tb[:3, 3] - Ta[:3, 3])
            G_true = plane_homography(K, Ts, K, Tb)
            H = seg.s_H_b(sigma)
            G = K @ H @ np.linalg.inv(K)
            err = np.linalg.norm(apply_homography(G, uv_b) - apply_homography(G_true, uv_b), axis=1)
            assert np.percentile(err, 95) < 0.5, (i, sigma, np.percentile(err, 95))
            # ρ of the plan = Z_s / d at the planned points
            xy = pixel_to_normalised(K, apply_homography(G_true, uv_b))
            Z = D_TRUE / np.abs(Ts[2, 2]) * np.ones(len(xy))  # fronto-parallel: Z = height
            rho = seg.rho(sigma, xy)
            assert np.allclose(rho * D_TRUE, Z, rtol=5e-3)
        # integrate the body twist σ̇ (v/d, ω) · d over σ: lands on ψ_{i+1}'s true pose
        T = np.eye(4)
        n = 400
        for s in (np.arange(n) + 0.5) / n:
            xi = seg.twist(s, 1.0) / n
            T = T @ twist_exp(np.r_[xi[:3] * D_TRUE, xi[3:]])
        assert np.linalg.norm(T[:3, 3] - a_T_b[:3, 3]) < 1e-3
        assert np.linalg.norm(theta_u(T[:3, :3].T @ a_T_b[:3, :3])) < np.radians(0.1)
        # duration: the translation at the configured mean speed (no rotation here)
        assert seg.duration_s == pytest.approx(np.linalg.norm(a_T_b[:3, 3]) / 0.02, rel=0.02)


def test_plan_of_a_rotated_image_turns_by_180(sp_rot):
    path, gt = sp_rot
    segs = plan_segments(path, D_TRUE, 0.02, 15.0, 1.0)
    for i in (0, 1):  # ψ0 → ψ1 (rotated) and ψ1 → ψ2 both turn by 180° about the axis
        tu = segs[i].theta_u
        assert np.degrees(np.linalg.norm(tu)) == pytest.approx(180.0, abs=0.5)
        assert abs(tu[2]) / np.linalg.norm(tu) > 0.999
        assert segs[i].duration_s == pytest.approx(180.0 / 15.0, rel=0.01)
    assert np.degrees(np.linalg.norm(segs[2].theta_u)) < 1.0
    # the half turn back is planned the other way round: the wrist unwinds
    assert np.degrees(abs(segs[0].theta_u[2] + segs[1].theta_u[2])) < 1.0


# --------------------------------------------------------------------------- closed loops
@pytest.mark.parametrize("method", ["ibvs-sequential", "ibvs-switching"])
def test_baseline_converges_on_an_easy_path(runs, method):
    res, ctrl = runs[method]
    assert res.method == method
    assert res.converged, res.reason
    assert res.summary["final_error_mm"] <= 1.0
    assert res.summary["final_error_deg"] <= 0.1
    # the same per-step record as the potential, ending with the shared final law
    out = ctrl.history[-1]
    assert isinstance(out, StepOutput)
    assert out.phase == "final" and out.status == "converged"
    assert all(h.phase in ("ibvs", "final") for h in ctrl.history)
    # the record says what each field means: a segment, no i* and no potential
    ibvs = [h for h in ctrl.history if h.phase == "ibvs"]
    assert all(h.i_star == -1 and np.isnan(h.potential) and h.n_attracted == 0 for h in ibvs)
    assert [h.target for h in ibvs] == [h.segment + 1 for h in ibvs]
    assert np.array_equal(res.rows["segment"][: len(ibvs)], [h.segment for h in ibvs])
    assert np.isfinite(np.array(res.rows["pp_in_psi0"])).all()
    assert len(res.rows["twist"]) == res.steps
    # the potential's own perception and final law (parts, not inheritance), convergence
    # rule included: the mean of the estimates over hold_s within both tolerances
    from vismem.servo.final_law import FinalLaw
    from vismem.servo.perception import Perception

    assert type(ctrl.perception) is Perception and type(ctrl.final) is FinalLaw
    assert not any(c.__name__ == "PotentialController" for c in type(ctrl).__mro__)
    cfg = ctrl.cfg.final
    X = np.mean(ctrl.final.X, axis=0)
    assert len(ctrl.final.X) == ctrl.final.hold_steps == round(cfg.hold_s / 0.04)
    assert np.linalg.norm(X[:3]) <= cfg.tol_translation
    assert np.degrees(np.linalg.norm(X[3:])) <= cfg.tol_rotation_deg


def test_sequential_reaches_each_intermediate_image_in_turn(sp, runs):
    res, ctrl = runs["ibvs-sequential"]
    W = res.rows["w_T_c"]
    ks = []
    for i in range(1, len(sp.poses) - 1):
        k, e_mm, e_deg = _closest(W, sp.poses[i])
        assert e_mm <= 1.0 and e_deg <= 0.2, (i, e_mm, e_deg)
        ks.append(k)
        # the controller's own record says it reached ψi at about that time
        reached = ctrl.segment_log[i - 1][2]
        assert reached >= 0 and abs(reached - k) <= 15, (i, reached, k)
    assert ks == sorted(ks)
    # IBVS error stays small while following the plan
    errs = np.array([h.ibvs_error_px for h in ctrl.history if h.phase == "ibvs"])
    assert np.nanpercentile(errs, 95) < 2.0


def test_switching_does_not_reach_the_intermediate_images(sp, runs):
    res, ctrl = runs["ibvs-switching"]
    W = res.rows["w_T_c"]
    dists = [_closest(W, sp.poses[i])[1] for i in range(1, len(sp.poses) - 1)]
    assert min(dists) > 10.0, dists  # it cuts every corner by more than a centimetre
    assert [s[0] for s in ctrl.segment_log] == list(range(len(sp.poses) - 1))


def test_180_degree_rotation_sequential_turns_switching_retreats(sp_rot, runs_rot):
    """Plain IBVS towards a view turned by 180° about the optical axis moves back along the
    axis instead of turning (Chaumette 1998) until the points are lost; the planned
    trajectory of ibvs-sequential makes the rotation and converges."""
    path, gt = sp_rot
    seq, seq_ctrl = runs_rot["ibvs-sequential"]
    assert seq.converged, seq.reason
    assert seq.summary["final_error_mm"] <= 1.0 and seq.summary["final_error_deg"] <= 0.1
    assert seq.summary["rotation_deg"] == pytest.approx(360.0, abs=5.0)
    k, e_mm, e_deg = _closest(seq.rows["w_T_c"], gt[1])  # the rotated ψ1 is reached
    assert e_mm <= 1.0 and e_deg <= 0.3, (e_mm, e_deg)
    W = np.array(seq.rows["w_T_c"])
    yaw = np.degrees(np.unwrap(np.arctan2(W[:, 1, 0], W[:, 0, 0])))
    assert np.abs(yaw - yaw[0]).max() == pytest.approx(180.0, abs=5.0)  # there and back
    # by default switching skips the rotated ψ1 (ψ0 already sees N_M points of M_1) and
    # so does not turn
    sw, sw_ctrl = runs_rot["ibvs-switching"]
    assert sw.converged, sw.reason
    assert sw_ctrl.segment_log[0][:2] == [0, 0] and sw_ctrl.segment_log[1][1] == 0
    assert sw.summary["rotation_deg"] < 5.0
    # made to servo towards ψ1, it shows IBVS's classic failure
    sw, sw_ctrl = runs_rot["ibvs-switching-half"]
    assert not sw.converged
    assert sw.reason.startswith("lost"), sw.reason
    W = np.array(sw.rows["w_T_c"])
    z0 = W[0, 2, 3]
    assert W[:, 2, 3].max() > z0 + 0.15  # the retreat: up by more than 15 cm
    yaw = np.degrees(np.unwrap(np.arctan2(W[:, 1, 0], W[:, 0, 0])))
    assert np.abs(yaw - yaw[0]).max() < 5.0  # ... without turning
    assert sw.summary["rotation_deg"] < 5.0
    assert sw_ctrl.segment == 0  # never got past ψ1


def test_options_and_names():
    from vismem.options import from_mapping

    c = from_mapping(IBVSSequentialConfig, {"gain": 0.5, "profile": "linear"}, "ibvs_sequential")
    assert c.gain == 0.5 and c.profile == "linear"
    from vismem.errors import ConfigError

    with pytest.raises(ConfigError, match="ibvs_switching.switch_min_fraction"):
        from_mapping(IBVSSwitchingConfig, {"switch_min_fraction": 2.0}, "ibvs_switching")
    # keys of the earlier layout name their new place
    from vismem.config import Config

    with pytest.raises(ConfigError, match=r"servo.stall_steps moved to servo.progress.stall_s"):
        Config({"servo": {"stall_steps": 5}})
    with pytest.raises(ConfigError, match=r"servo.progress.stall_steps moved to .*stall_s"):
        Config({"servo": {"progress": {"stall_steps": 5}}})
    with pytest.raises(ConfigError, match=r"servo.final_gain moved to servo.final.gain"):
        Config({"servo": {"final_gain": 1.0}})
    with pytest.raises(ConfigError, match=r"ibvs_switching.stall_steps moved to servo.progress"):
        Config({"ibvs_switching": {"stall_steps": 5}})
    assert Config({"servo": {"progress": {"stall_s": 5.0}}}).servo.progress.stall_s == 5.0
    assert IBVSSequentialController.method == "ibvs-sequential"
    assert IBVSSwitchingController.method == "ibvs-switching"


def test_sequential_plan_waits_while_blind(sp, runs):
    """An occluder hiding the whole image for 1 s: the camera stops, the plan pauses, and the
    run goes on to converge through ψ1 and ψ2 as without it."""
    shared = ServoConfig()
    loop = LoopConfig(
        max_steps=3000, occluder_start_s=2.0, occluder_duration_s=1.0, occluder_width_frac=1.0
    )
    ctrl = make_baseline("ibvs-sequential", sp.path, sp.renderer.K, None, shared, loop.dt_s)
    res = run_closed_loop(
        sp.path, shared, FreeCamera(sp.poses[0]), sp.renderer, loop, sp.poses[-1], controller=ctrl
    )
    assert res.converged, res.reason
    blind = sum(1 for h in ctrl.history if not np.any(h.H_source))
    assert blind >= 5
    ref = runs["ibvs-sequential"][1].segment_log[0][2]
    assert abs(ctrl.segment_log[0][2] - (ref + blind)) <= 3  # ψ1 reached `blind` steps later
    k, e_mm, e_deg = _closest(res.rows["w_T_c"], sp.poses[1])
    assert e_mm <= 1.0 and e_deg <= 0.2
