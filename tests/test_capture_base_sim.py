"""The simulated base: deterministic, with its ground truth kept apart, in the base's world."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from vismem.base import read_base
from vismem.config import Config, config_from_yaml
from vismem.sim.camera import plane_homography
from vismem.stages.capture_base import base_views, run_simulated

SMALL = {
    "base": {"x_range_m": [-0.2, 0.2], "y_range_m": [-0.1, 0.1], "spacing_m": 0.1, "seed": 3},
    "camera": {"width": 320, "height": 240, "fx": 300.0, "fy": 300.0, "noise_sigma_grey": 1.0},
}


def _datasets(path):
    out = {}
    with h5py.File(path) as f:
        f.visititems(
            lambda name, obj: out.__setitem__(name, obj[()]) if hasattr(obj, "shape") else None
        )
    return out


def test_same_config_same_base_bit_for_bit(tmp_path):
    cfg = Config(SMALL)
    a = _datasets(run_simulated(cfg, tmp_path / "a"))
    b = _datasets(run_simulated(cfg, tmp_path / "b"))
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    other = Config({**SMALL, "base": {**SMALL["base"], "seed": 4}})
    c = _datasets(run_simulated(other, tmp_path / "c"))
    assert not np.array_equal(
        a["ground_truth/h0_r00_c00/w_T_c"], c["ground_truth/h0_r00_c00/w_T_c"]
    )


def test_base_contents_and_ground_truth(tmp_path):
    cfg = Config(SMALL)
    base = read_base(run_simulated(cfg, tmp_path))
    assert len(base.names) == len(base_views(cfg.base)) == 15
    assert base.kind == "sim" and set(base.ground_truth_w_T_c) == set(base.names)
    for name in base.names:
        assert base.images[name].shape == (240, 320) and base.images[name].dtype == np.uint8
        assert np.allclose(base.K[name], [[300, 0, 159.5], [0, 300, 119.5], [0, 0, 1]])
        z_c_world = base.ground_truth_w_T_c[name][:3, 2]
        assert np.degrees(np.arccos(-z_c_world[2])) <= cfg.base.tilt_max_deg + 1e-9
    world = config_from_yaml(base.scene_yaml)
    assert world.camera == cfg.camera and world.scene == cfg.scene
    with h5py.File(tmp_path / "base.h5") as f:
        assert "simulator ground truth" in f["ground_truth"].attrs["note"]


def test_neighbouring_base_views_are_related_by_the_true_homography(tmp_path):
    """Two rendered views agree pixel-wise through the plane homography of their poses."""
    import cv2

    cfg = Config({**SMALL, "camera": {**SMALL["camera"], "noise_sigma_grey": 0.0}})
    base = read_base(run_simulated(cfg, tmp_path))
    a, b = "h0_r00_c00", "h0_r00_c01"
    G = plane_homography(
        base.K[a], base.ground_truth_w_T_c[a], base.K[b], base.ground_truth_w_T_c[b]
    )
    warped = cv2.warpPerspective(base.images[b], G, (320, 240), flags=cv2.INTER_LINEAR)
    mask = cv2.warpPerspective(np.ones((240, 320), np.uint8), G, (320, 240)) > 0
    mask = cv2.erode(mask.astype(np.uint8), np.ones((5, 5))) > 0
    assert mask.sum() > 5000
    diff = np.abs(warped.astype(float) - base.images[a].astype(float))[mask]
    assert np.median(diff) < 3.0


def test_route_base_is_rendered_from_the_robots_camera_and_records_the_robot(tmp_path):
    cfg = Config(
        {
            **SMALL,
            "base": {
                "mode": "route",
                "route_waypoints_m": [[-0.2, 0.1], [-0.2, -0.1], [0.1, -0.1]],
            },
            "robot": {"unicycle": {"camera_tilt_deg": 10.0, "camera_height_m": 0.25}},
        }
    )
    base = read_base(run_simulated(cfg, tmp_path))
    # start; 0.2 m every 0.04 m (4 views, then the arrival at the corner); a 90° turn in
    # 15° steps (6); 0.3 m every 0.04 m (7); the end
    assert len(base.names) == 1 + 4 + 1 + 6 + 7 + 1
    for name in base.names:
        T = base.ground_truth_w_T_c[name]
        assert abs(T[2, 3] - 0.25) < 1e-12
        assert abs(np.degrees(np.arccos(-T[2, 2])) - 10.0) < 1e-9
    with h5py.File(tmp_path / "base.h5") as f:
        stored = config_from_yaml(f.attrs["config_yaml"])
    assert stored.robot.unicycle.camera_height_m == 0.25


@pytest.mark.parametrize(
    "bad",
    [
        {"mode": "list"},
        {"x_range_m": [0.2, -0.2]},
        {"mode": "route"},
        {"mode": "route", "route_waypoints_m": [[0, 0], [0, 0]]},
        {"mode": "spiral"},
    ],
)
def test_invalid_base_views(bad):
    from vismem.errors import ConfigError

    with pytest.raises(ConfigError, match="base"):
        Config({"base": bad})
