"""The fault injectors of the reliability study do what they say (vismem.sim.faults)."""

from __future__ import annotations

import numpy as np

from vismem.geometry import apply_homography
from vismem.path import ImagePath, PathImage, PathPair
from vismem.servo.loop import LoopConfig
from vismem.sim.faults import Fault, ImageFaults, apply_path_fault, wrap_tracker


def _path(n_pairs=3):
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    img = np.zeros((480, 640), np.uint8)
    images = [PathImage(f"p{i}", img, K, np.zeros((0, 2)), np.zeros(0, np.int64))
              for i in range(n_pairs + 1)]  # fmt: skip
    G = np.array([[1.0, 0.02, 30.0], [-0.02, 1.0, 5.0], [1e-5, 0.0, 1.0]])
    pairs = [PathPair(np.zeros(0, np.int64), np.zeros(0, np.int64), G.copy(),
                      np.linalg.inv(K) @ G @ K) for _ in range(n_pairs)]  # fmt: skip
    return ImagePath(images, pairs)


def test_path_fault_shifts_one_prediction_by_20_px_and_leaves_the_rest():
    path = _path()
    bad = apply_path_fault(path, Fault(kind="path_homography"))
    uv = np.random.default_rng(0).uniform(0, 600, (50, 2))
    k = len(path.pairs) // 2
    for i, (p, q) in enumerate(zip(path.pairs, bad.pairs, strict=True)):
        moved = apply_homography(q.i_G_ip1, uv) - apply_homography(p.i_G_ip1, uv)
        d = np.linalg.norm(moved, axis=1)
        np.testing.assert_allclose(d, 20.0 if i == k else 0.0, atol=1e-9)
        K = path.images[i].K
        np.testing.assert_allclose(q.i_H_ip1, np.linalg.inv(K) @ q.i_G_ip1 @ K)
    assert path.pairs[k].i_G_ip1[0, 2] == 30.0  # the original path is untouched


def test_image_faults():
    img = np.full((40, 60), 100, np.uint8)
    img[:, 30:] = 250
    lit = ImageFaults(Fault(kind="illumination"))(img, 0.0)
    assert lit[0, 0] == 90 and lit[0, 59] == 180  # 0.6 * 100 + 30, 0.6 * 250 + 30
    blurred = ImageFaults(Fault(kind="blur", blur_px=9))(img, 0.0)
    assert blurred[0, 0] == 100 and 100 < blurred[0, 30] < 250 and blurred[0, 59] == 250
    loop = LoopConfig()
    assert Fault(kind="noise").loop_config(loop).image_noise_sigma_grey == 5.0
    occ = Fault(kind="occluder").loop_config(loop)
    assert (occ.occluder_start_s, occ.occluder_duration_s) == (2.0, 1.0)
    assert Fault(kind="blur").loop_config(loop) == loop


def test_drop_tracks_loses_80_percent_once():
    class Tracker:
        def track(self, image, uv):
            return uv, np.ones(len(uv), bool)

    class Controller:
        tracker = Tracker()

    c = Controller()
    wrap_tracker(c, Fault(kind="drop_tracks", start_s=0.08), dt_s=0.04)
    uv = np.zeros((100, 2))
    assert c.tracker.track(None, uv)[1].all()  # frame 1 (t = 0.04 s)
    assert c.tracker.track(None, uv)[1].sum() == 20  # frame 2: 80 of 100 lost
    assert c.tracker.track(None, uv)[1].all()  # once
