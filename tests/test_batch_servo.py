"""The task generator of ``benchmarks/batch_servo.py``: the drawn tasks obey its rules,
checked against independent Monte-Carlo estimates on the rendered geometry."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from vismem.config import load_config
from vismem.sim.camera import look_down_pose, pixels_to_plane, project
from vismem.sim.scene import Scene

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location(
        "batch_servo", ROOT / "benchmarks" / "batch_servo.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


bs = _load()


@pytest.fixture(scope="module")
def world():
    cfg = load_config(ROOT / "configs" / "paper.yaml")
    return cfg.camera.K, cfg.camera.size, Scene.from_config(cfg.scene).photo_polygons()


def _in_photos(xy, photos):
    return np.any([MplPath(P).contains_points(xy) for P in photos], axis=0)


def _footprint_samples(K, w_T_c, size, n=300):
    """Area-uniform plane points of the view's footprint: a regular grid over its bounding
    box, kept where they project inside the image."""
    w, h = size
    corners = pixels_to_plane(K, w_T_c, np.array([[0, 0], [w, 0], [w, h], [0, h]], float))
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    xy = np.c_[gx.ravel(), gy.ravel()]
    return xy[_sees(K, w_T_c, size, xy)]


def _sees(K, w_T_c, size, xy):
    uv, z = project(K, np.linalg.inv(w_T_c), np.c_[xy, np.zeros(len(xy))])
    w, h = size
    return (
        (z > 0)
        & (uv[:, 0] >= -0.5)
        & (uv[:, 0] <= w - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] <= h - 0.5)
    )


def test_textured_area_known_answers(world):
    _, _, photos = world
    P = photos[0]  # x ∈ [-0.32, -0.18], y ∈ [0.02, 0.16]
    inside = np.array([[-0.30, 0.04], [-0.20, 0.04], [-0.20, 0.14], [-0.30, 0.14]])
    assert bs.textured_area(inside, [P]) == pytest.approx(0.01, rel=1e-9)
    straddle = inside + [0.07, 0.0]  # x ∈ [-0.23, -0.13]: half on the photo
    assert bs.textured_area(straddle, [P]) == pytest.approx(0.005, rel=1e-9)
    bare = np.array([[-0.1, 0.0], [0.1, 0.0], [0.1, 0.1], [-0.1, 0.1]])  # inside the U
    assert bs.textured_area(bare, photos) == 0.0


def test_drawn_tasks_obey_the_rules(world):
    K, size, photos = world
    rules = bs.DrawRules()
    tasks = [bs.draw_task(s, photos, K, size, rules) for s in range(12)]
    assert all(t is not None for t in tasks)
    for t in tasks:
        for v in (t.initial, t.desired):
            x, y, z = v.xyz
            assert rules.x_range_m[0] <= x <= rules.x_range_m[1]
            assert rules.y_range_m[0] <= y <= rules.y_range_m[1]
            assert rules.z_range_m[0] <= z <= rules.z_range_m[1]
            assert abs(v.yaw_deg) <= rules.yaw_max_deg and 0 <= v.tilt_deg <= rules.tilt_max_deg
        a, b = t.initial.w_T_c(), t.desired.w_T_c()
        assert np.linalg.norm(a[:3, 3] - b[:3, 3]) >= rules.min_distance_m
        xa, xb = _footprint_samples(K, a, size), _footprint_samples(K, b, size)
        ta, tb = _in_photos(xa, photos), _in_photos(xb, photos)
        # each view sees texture: the Monte-Carlo fraction agrees with the exact one
        assert ta.mean() == pytest.approx(t.texture_frac[0], abs=0.01)
        assert tb.mean() == pytest.approx(t.texture_frac[1], abs=0.01)
        assert min(ta.mean(), tb.mean()) >= rules.min_texture_frac - 0.01
        # far apart: (almost) none of a's textured points is in b's view
        shared = (ta & _sees(K, b, size, xa)).sum() / max(ta.sum(), 1)
        assert shared <= rules.max_shared_texture_frac + 0.02
    # the draw is a function of the seed alone
    again = bs.draw_task(5, photos, K, size, rules)
    assert again.initial == tasks[5].initial and again.desired == tasks[5].desired


def test_crossing_rule_puts_the_bare_plane_on_the_straight_line(world):
    K, size, photos = world
    rules = bs.DrawRules(max_straight_texture_frac=0.02)
    for seed in range(500, 504):
        t = bs.draw_task(seed, photos, K, size, rules)
        fr = []
        for s in np.linspace(0, 1, 41):
            xyz = (1 - s) * np.asarray(t.initial.xyz) + s * np.asarray(t.desired.xyz)
            yaw = (1 - s) * t.initial.yaw_deg + s * t.desired.yaw_deg
            xy = _footprint_samples(K, look_down_pose(xyz, yaw_deg=yaw), size, 40)
            fr.append(_in_photos(xy, photos).mean())
        assert min(fr) <= 0.04
    # without the rule the first tasks of the batch mostly stay over photos
    plain = [bs.draw_task(s, photos, K, size).straight_min_texture_frac for s in range(6)]
    assert max(plain) > 0.1


def test_unreachable_views_are_redrawn_and_counted(world):
    K, size, photos = world
    rules = dataclasses.replace(bs.DrawRules(), max_draws=30)
    calls = []

    def never(w_T_c):
        calls.append(w_T_c)
        return False, "unreachable"

    assert bs.draw_task(0, photos, K, size, rules, never) is None
    assert calls  # the geometric rules passed at least once, then the robot rejected

    def left_only(w_T_c):  # a fake robot reaching only x < 0: tasks stay on that side
        return w_T_c[0, 3] < 0, "x >= 0"

    t = bs.draw_task(1, photos, K, size, bs.DrawRules(), left_only)
    assert t.initial.xyz[0] < 0 and t.desired.xyz[0] < 0
    assert t.draws_rejected.get("robot cannot reach a view (x >= 0)", 0) > 0
