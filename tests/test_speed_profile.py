"""The loop's speed profiles: under ``equal`` every method travels at the configured speed.

Ground truth (the fixture's poses) only scores the runs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from servo_fixtures import small_path

from vismem.config import Config
from vismem.servo.loop import LoopConfig, run_closed_loop
from vismem.servo.speed_profile import (
    equal_speed,
    method_options,
    ramp,
    settle_error,
    twist_speed,
)
from vismem.sim import FreeCamera
from vismem.stages.servo_sim import make_controller

METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
EQUAL = LoopConfig(max_steps=2500, speed_profile="equal")
V_EQ, W_EQ = EQUAL.equal_linear_speed_mps, math.radians(EQUAL.equal_angular_speed_deg_s)


def test_equal_speed_keeps_the_direction_and_sets_the_speed():
    rng = np.random.default_rng(3)
    for _ in range(50):
        tw = rng.normal(size=6) * rng.choice([1e-4, 1e-2, 1.0], size=6)
        out = equal_speed(tw, V_EQ, W_EQ, math.nan, 0.05)
        # same direction: a positive multiple of the input
        c = float(out @ tw / (tw @ tw))
        assert c > 0
        np.testing.assert_allclose(out, c * tw, rtol=1e-12, atol=1e-15)
        # travelling: the larger of |v| / v_eq and |ω| / ω_eq is exactly 1
        assert twist_speed(out, V_EQ, W_EQ) == pytest.approx(1.0, rel=1e-12)
        # near a view: the speed is the ramp of the error
        near = equal_speed(tw, V_EQ, W_EQ, 0.01, 0.05)
        assert twist_speed(near, V_EQ, W_EQ) == pytest.approx(0.2, rel=1e-12)
    # the controller stopping stays stopped
    np.testing.assert_array_equal(equal_speed(np.zeros(6), V_EQ, W_EQ, math.nan, 0.05), 0.0)
    assert ramp(math.nan, 0.05) == 1.0 and ramp(0.2, 0.05) == 1.0 and ramp(0.01, 0.0) == 1.0


def test_only_sequential_is_replanned_and_only_under_equal():
    cfg = Config()
    seq = cfg.ibvs_sequential
    assert method_options("ibvs-sequential", seq, LoopConfig()) is seq
    assert method_options("ibvs-switching", cfg.ibvs_switching, EQUAL) is cfg.ibvs_switching
    re = method_options("ibvs-sequential", seq, EQUAL)
    assert (re.linear_speed_mps, re.angular_speed_deg_s) == (
        EQUAL.equal_linear_speed_mps,
        EQUAL.equal_angular_speed_deg_s,
    )
    assert re.profile == "linear" and re.min_duration_s == 0.0


@pytest.fixture(scope="module")
def sp():
    return small_path()


def _run(sp, method: str, loop: LoopConfig):
    cfg = Config().replace("loop", loop)
    ctrl = make_controller(method, cfg, sp.path, sp.renderer.K)
    outs = []
    res = run_closed_loop(
        sp.path, cfg.servo, FreeCamera(sp.poses[0]), sp.renderer, loop, sp.poses[-1],
        np.random.default_rng(0), controller=ctrl, progress=lambda k, o: outs.append(o),
    )  # fmt: skip
    return res, outs


@pytest.fixture(scope="module")
def equal_runs(sp):
    return {m: _run(sp, m, EQUAL) for m in METHODS}


@pytest.mark.parametrize("method", METHODS)
def test_equal_profile_travels_at_the_configured_speed_and_converges(sp, equal_runs, method):
    res, outs = equal_runs[method]
    s = res.summary
    assert s["converged"], s["reason"]
    assert s["final_error_mm"] <= 1.0 and s["final_error_deg"] <= 0.1
    assert s["speed_profile"] == "equal"
    f_px = float(np.mean(np.diag(sp.renderer.K)[:2]))
    sent = np.asarray(res.rows["twist"])
    speed = np.array([twist_speed(t, V_EQ, W_EQ) for t in sent])
    err = np.array([settle_error(o, f_px) for o in outs])
    moving = np.array([np.any(o.twist != 0) and o.status == "running" for o in outs])
    final = np.array([o.phase == "final" for o in outs])
    travel = moving & ~final & ~np.isfinite(err)
    assert travel.sum() > 100
    # every travelling step (before the final law) at the configured speed: |v| = v_eq,
    # or |ω| = ω_eq where the rotation is the larger part (both below the saturation)
    np.testing.assert_allclose(speed[travel], 1.0, rtol=1e-9)
    v = np.linalg.norm(sent[travel, :3], axis=1)
    assert np.median(v) == pytest.approx(V_EQ, rel=1e-9)
    # near a view the speed follows the ramp of the controller's own error, never above
    near = moving & np.isfinite(err)
    assert np.any(near & final)
    np.testing.assert_allclose(speed[near], np.minimum(1.0, err[near] / 0.05), rtol=1e-9)
    # the steps that stop (view lost) stay stopped
    assert np.all(speed[~moving] == 0.0)


def test_equal_profile_changes_the_speed_not_the_switching_path(sp, equal_runs):
    """ibvs-switching ran at the 0.05 m/s saturation: at 0.03 m/s it takes ~5/3 the steps
    before the final law along nearly the same camera path."""
    native, _ = _run(sp, "ibvs-switching", dataclasses.replace(EQUAL, speed_profile="native"))
    equal, _ = equal_runs["ibvs-switching"]
    assert native.summary["speed_profile"] == "native"
    pre = [int(np.sum(np.asarray(r.rows["phase"]) == 0)) for r in (native, equal)]
    assert 1.4 < pre[1] / pre[0] < 1.9
    assert equal.summary["path_length_m"] == pytest.approx(
        native.summary["path_length_m"], rel=0.05
    )
