"""The paper's controller closed on rendered images: convergence, and the four failure modes of
DESIGN.md §3 reproduced with the naive choice and removed by the fix."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from servo_fixtures import SMALL_TASK, U_TASK, make_path, pose

from vismem.options import from_mapping
from vismem.servo.config import ServoConfig
from vismem.servo.controller import PotentialController
from vismem.servo.loop import LoopConfig, pose_error, run_closed_loop
from vismem.servo.perception import appearance_ok
from vismem.sim.camera import look_down_pose, plane_homography
from vismem.sim.robot import FreeCamera

N_M = ServoConfig().perception.n_m
#: three safeguards off (uniform weights, no appearance term, no grazing rule); the others
#: stay on, so this is not the paper's law (configs/paper-law.yaml is)
NAIVE = {
    "potential": {"weighted": False, "appearance": False},
    "perception": {"min_local_scale": 0.0, "max_local_scale": 1e9, "min_anisotropy": 0.0},
}


def servo(**sections) -> ServoConfig:
    """A ServoConfig with some keys of its subsections changed (as a config file would)."""
    return from_mapping(ServoConfig, sections, "servo")


@cache
def _path(name: str, rotate: tuple[int, ...] = ()):
    task = {
        "small": SMALL_TASK,
        "u": U_TASK,
        "line": [(-0.16, -0.14), (0.0, -0.14), (0.16, -0.14)],
    }[name]
    return make_path([pose(x, y) for x, y in task], rotate_images=rotate)


def _run(sp, cfg=None, robot=None, loop=None):
    robot = robot or FreeCamera(sp.poses[0])
    outs = []
    res = run_closed_loop(
        sp.path, cfg or ServoConfig(), robot, sp.renderer, loop or LoopConfig(max_steps=1500),
        sp.poses[-1], np.random.default_rng(0), progress=lambda k, o: outs.append(o),
    )  # fmt: skip
    return res, outs


def _switch(res, outs, sp):
    """(step, ground-truth distance to the goal in m) when the final law starts."""
    ph = np.asarray(res.rows["phase"])
    k = int(np.flatnonzero(ph == 1)[0])
    return k, pose_error(res.rows["w_T_c"][k], sp.poses[-1])[0] / 1e3


def _check_converged(res, outs, sp):
    s = res.summary
    assert s["converged"], s["reason"]
    assert s["final_error_mm"] <= 1.0
    assert s["final_error_deg"] <= 0.1
    # at every step, at least N_M points of the selected set are visible
    assert min(o.n_visible_selected for o in outs) >= N_M
    assert s["min_visible"] >= N_M
    assert s["max_tilt_deg"] <= 45.0
    # the final law starts only near the goal: ψN mostly in view, or nothing left to attract
    k, dist = _switch(res, outs, sp)
    o = outs[k]
    assert o.overlap_N >= ServoConfig().final.switch_overlap or o.n_attracted == 0
    assert dist < 0.2


def test_closed_loop_free_camera_small_task():
    sp = _path("small")
    res, outs = _run(sp)
    _check_converged(res, outs, sp)
    # the principal point's trajectory in ψ0 starts at the principal point
    np.testing.assert_allclose(res.rows["pp_in_psi0"][0], sp.renderer.K[:2, 2], atol=0.5)
    # ... and ends where ψN's principal point is in ψ0 (true homography, for checking only)
    K = sp.renderer.K
    G0N = plane_homography(K, sp.poses[0], K, sp.poses[-1])
    end = G0N @ np.r_[K[:2, 2], 1.0]
    np.testing.assert_allclose(res.rows["pp_in_psi0"][-1], end[:2] / end[2], atol=2.0)
    # the artefact's data model
    rec = res.to_record()
    from vismem.run_io import STEP_KEYS, SUMMARY_KEYS

    assert set(STEP_KEYS) - {"q", "command"} <= set(rec.steps)
    assert set(SUMMARY_KEYS) <= set(rec.summary)
    T = res.steps
    assert rec.steps["visible_per_image"].shape == (T, sp.path.N + 1)
    assert rec.steps["timing_ms"].shape == (T, 5)
    assert rec.w_T_c.shape == (T, 4, 4)


def test_stall_naive_choice_stops_fix_converges():
    """DESIGN.md §3 'Stall': ψ0 and ψ2 share nothing; once M_0 is inside C_free the naive
    law has no force. Attracting the next set, predicted by composition, removes it."""
    sp = _path("line")
    res, outs = _run(sp, servo(potential={"next_sets": False, "escalation": False}))
    assert not res.converged
    assert res.reason.startswith("stall")
    assert res.summary["path_length_m"] < 0.05  # the camera never left ψ0
    assert all(o.i_star == 0 for o in outs)
    # escalation alone (the next set replaces M_0 once it stalls) gets there too
    res, _ = _run(sp, servo(potential={"next_sets": False}))
    assert res.converged, res.reason
    res, outs = _run(sp)
    assert res.converged, res.reason
    assert res.summary["final_error_mm"] <= 1.0 and res.summary["final_error_deg"] <= 0.1


def test_visibility_rule_rejects_grazing_views():
    sp = _path("small")
    cfg = ServoConfig().perception
    K = sp.renderer.K
    im = sp.path.images[1]
    w_T_i = sp.poses[1]
    x, y = w_T_i[:3, 3][:2]
    fractions = {}
    for tilt in (0.0, 20.0, 55.0, 70.0):
        # looking at the same plane point from 0.3 m along the tilted optical axis
        t = np.radians(tilt)
        c = (x, y - 0.3 * np.sin(t), 0.3 * np.cos(t))
        w_T_t = look_down_pose(c, tilt_deg=tilt, tilt_azimuth_deg=90.0)
        G = plane_homography(K, w_T_t, K, w_T_i)
        uv, ok, w = appearance_ok(G, im.points_uv, cfg)
        inside = (uv[:, 0] > 0) & (uv[:, 0] < 640) & (uv[:, 1] > 0) & (uv[:, 1] < 480) & (w > 0)
        fractions[tilt] = ok[inside].mean()
    assert fractions[0.0] == 1.0 and fractions[20.0] > 0.9
    # the rule is local: at 55° only the points seen under less foreshortening pass
    assert fractions[55.0] < 0.25
    assert fractions[70.0] == 0.0
    # scale: the same view from twice as high is not "visible" either
    G = plane_homography(K, look_down_pose((x, y, 0.6)), K, w_T_i)
    assert not appearance_ok(G, im.points_uv, cfg)[1].any()


def test_grazing_views_naive_law_switches_far_fix_switches_near():
    """DESIGN.md §3 'Grazing views': without those three safeguards the law climbs and tilts
    the camera to see the far photos, and the final law then starts half a metre from the
    goal; with the visibility rule, the costlier tilt/height motions and the appearance term
    it starts near ψN."""
    sp = _path("u")
    res, outs = _run(sp, servo(**NAIVE))
    _, dist = _switch(res, outs, sp)
    assert dist > 0.3
    assert res.summary["max_tilt_deg"] > 20.0
    z = np.array([T[2, 3] for T in res.rows["w_T_c"]])
    assert z.max() > 0.38
    res, outs = _run(sp)
    _check_converged(res, outs, sp)
    assert res.summary["max_tilt_deg"] < 10.0
    z = np.array([T[2, 3] for T in res.rows["w_T_c"]])
    assert z.max() < 0.33


def test_rotated_intermediate_images_leave_the_trajectory_unchanged():
    """Paper §IV-B: turning the cameras of two intermediate images by 180° about their optical
    axes changes nothing of the potential's trajectory."""
    a, _ = _run(_path("u"))
    b, _ = _run(_path("u", rotate=(1, 5)))
    assert a.converged and b.converged
    Pa = np.array([T[:3, 3] for T in a.rows["w_T_c"]])
    Pb = np.array([T[:3, 3] for T in b.rows["w_T_c"]])
    n = min(len(Pa), len(Pb))
    assert np.max(np.linalg.norm(Pa[:n] - Pb[:n], axis=1)) < 0.01
    assert abs(a.summary["rotation_deg"] - b.summary["rotation_deg"]) < 3.0


def test_occluder_crossing_the_image_is_survived():
    sp = _path("small")
    loop = LoopConfig(max_steps=1500, occluder_start_s=2.0, occluder_duration_s=1.0)
    res, outs = _run(sp, loop=loop)
    assert res.converged, res.reason
    assert res.summary["final_error_mm"] <= 1.0
    # the occluder did hide points while it crossed
    k0, k1 = int(2.0 / loop.dt_s), int(3.0 / loop.dt_s)
    n = np.array([o.n_tracked for o in outs])
    assert n[k0:k1].min() < 0.9 * n[k0 - 5]


def test_blank_images_fail_as_lost():
    sp = _path("small")
    ctrl = PotentialController(sp.path, sp.renderer.K, servo(perception={"max_blind_s": 0.2}))
    blank = np.full((480, 640), 128, np.uint8)
    out = None
    for _ in range(10):
        out = ctrl.step(blank)
        assert not np.any(out.twist)
    assert out.status == "failed" and out.reason.startswith("lost")


@pytest.mark.slow
def test_closed_loop_ur5_small_task():
    from vismem.sim.robot import RobotConfig, UR5Robot

    sp = _path("small")
    robot = UR5Robot(RobotConfig())
    assert robot.reset(sp.poses[0]).ok
    res, outs = _run(sp, robot=robot)
    _check_converged(res, outs, sp)
    assert np.asarray(res.rows["q"]).shape == (res.steps, 6)


def test_summary_reads_min_visible_over_the_steps_with_the_view():
    """Blind steps (no direct t_H_i) see nothing by definition: they are counted as
    ``blind_steps``, and ``min_visible`` is the least over the other steps."""
    from vismem.servo.loop import RunResult, _finish

    H = [[1, 2], [0, 0], [0, 0], [2, 1], [2, 2]]  # 0 none, 1 direct, 2 composed
    vis = [25, 0, 0, 21, 3]
    rows = {
        "visible_selected": vis,
        "H_source": [np.array(h, np.int8) for h in H],
        "pp_in_psi0": [np.zeros(2)] * 5,
        "timing_ms": [[1.0] * 5] * 5,
    }
    res = RunResult(method="potential", robot="free", converged=False, reason="", steps=5)
    res.rows = rows
    _finish(res, [np.eye(4)] * 6, None, LoopConfig())
    assert res.summary["blind_steps"] == 3
    assert res.summary["min_visible"] == 21
    empty = RunResult(method="potential", robot="free", converged=False, reason="", steps=0)
    empty.rows = {k: [] for k in rows}
    _finish(empty, [], None, LoopConfig())
    assert empty.summary["blind_steps"] == 0 and empty.summary["min_visible"] == 0


def test_perceive_is_the_front_end_of_step():
    """A fresh controller's perception part sees what its step sees."""
    sp = _path("small")
    img = sp.renderer.render(sp.poses[0])
    a = PotentialController(sp.path, sp.renderer.K, ServoConfig()).perception
    b = PotentialController(sp.path, sp.renderer.K, ServoConfig())
    p = a.perceive(img, 0, False)
    out = b.step(img)
    assert not p.blind and p.visible.shape == (len(a.trk_g), sp.path.N + 1)
    assert np.array_equal(p.V_sizes, out.V_sizes)
    assert int(p.visible_in_M[out.i_star]) == out.n_visible_selected >= N_M
    assert np.array_equal(a.trk_uv, b.perception.trk_uv) and np.array_equal(a.H_src, out.H_source)
    blank = np.full_like(img, 128)
    q = a.perceive(blank, 0, False)
    assert q.blind and q.visible.shape == (0, sp.path.N + 1) and not np.any(a.H_src)


def test_paper_law_preset_turns_every_safeguard_off():
    """configs/paper-law.yaml: each safeguard is one named switch, and the preset turns
    them all off; the defaults have them all on."""
    from pathlib import Path

    from vismem.config import load_config

    on = ServoConfig().safeguards()
    assert on == {
        "potential.damped": True,
        "potential.attract": "outside",
        "potential.weighted": True,
        "potential.appearance": True,
        "potential.next_sets": True,
        "potential.escalation": True,
        "final.hold": True,
        "perception.visibility_rule": True,
    }
    cfg = load_config(Path(__file__).resolve().parent.parent / "configs" / "paper-law.yaml")
    off = cfg.servo.safeguards()
    assert off.keys() == on.keys()
    assert off.pop("potential.attract") == "all"
    assert not any(off.values()), off


def test_switches_change_what_the_law_computes():
    """With the paper's sum (attract: all) the visible points of M_{i*} are in V too, and the
    plain pseudo-inverse, uniform weights and no appearance term give -ε L⁺ ∇V alone; the
    run artefact records the switches."""
    sp = _path("small")
    img = sp.renderer.render(sp.poses[0])
    paper = servo(**{"potential": {"attract": "all", "damped": False, "weighted": False,
                                   "appearance": False}})  # fmt: skip
    a = PotentialController(sp.path, sp.renderer.K, ServoConfig())
    b = PotentialController(sp.path, sp.renderer.K, paper)
    oa, ob = a.step(img), b.step(img)
    # every tracked point of M_{i*} (all inside C_free) is in the sum, where it is tracked
    in_M0 = b.parts.points.in_M[ob.i_star, b.perception.trk_g]
    tracked = b.perception.trk_uv[in_M0]
    assert len(tracked) >= N_M and ob.n_attracted > len(tracked)
    rows = {tuple(r) for r in ob.target_uv}
    assert all(tuple(r) in rows for r in tracked)
    assert a.perception.in_C_free(a.history[0].target_uv).sum() == 0  # default: outside only
    assert not np.allclose(oa.twist, ob.twist)
    res, _ = _run(sp, paper, loop=LoopConfig(max_steps=3))
    assert res.to_record().extra["safeguards"]["potential.attract"] == "all"
