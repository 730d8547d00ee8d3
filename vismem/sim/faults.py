"""Faults a real camera meets, injected into the simulated closed loop (reliability study).

Each fault changes only what the controller is given — the live images, its tracker's
output, or the path artefact's data — never the controller's code or what it may read:

- ``illumination``: every live image is ``gain · I + offset`` (clipped), while the path
  images keep the base's lighting (a sudden change between the base and the run);
- ``blur``: every live image is blurred by a linear motion kernel of ``blur_px`` pixels along
  ``blur_angle_deg``;
- ``noise``: Gaussian noise of σ ``noise_sigma`` grey levels on every live image (the loop's
  own ``image_noise_sigma_grey``);
- ``drop_tracks``: at ``start_s``, ``drop_fraction`` of the tracked points are lost at once
  (the tracker reports them failed);
- ``path_homography``: one ``i_H_{i+1}`` of the path is wrong, so that it predicts the points
  of image i+1 ``shift_px`` pixels away from where they are in image i;
- ``occluder``: a band crossing the image from ``start_s`` for ``duration_s`` (the loop's own
  occluder).

:meth:`Fault.loop_config` sets the loop's noise and occluder; :func:`apply_path_fault` edits
the path before the controller is made; :func:`wrap_tracker` wraps the controller's tracker;
:meth:`ImageFaults.__call__` is the loop's ``image_fault`` hook (illumination, blur).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

FaultKind = Literal[
    "none", "illumination", "blur", "noise", "drop_tracks", "path_homography", "occluder"
]
FAULTS: tuple[str, ...] = (
    "illumination", "blur", "noise", "drop_tracks", "path_homography", "occluder",
)  # fmt: skip


@dataclass(frozen=True)
class Fault:
    kind: FaultKind = "none"
    gain: float = 0.6
    offset: float = 30.0
    blur_px: int = 9
    blur_angle_deg: float = 0.0
    noise_sigma: float = 5.0
    drop_fraction: float = 0.8
    start_s: float = 2.0
    duration_s: float = 1.0
    occluder_width_frac: float = 0.25
    occluder_grey: int = 40
    shift_px: float = 20.0
    #: the path pair whose homography is perturbed (None: the middle one)
    pair: int | None = None

    def loop_config(self, loop):
        """``loop`` (a :class:`~vismem.servo.loop.LoopConfig`) with this fault's noise or
        occluder, which the loop already knows how to make."""
        import dataclasses

        if self.kind == "noise":
            return dataclasses.replace(loop, image_noise_sigma_grey=self.noise_sigma)
        if self.kind == "occluder":
            return dataclasses.replace(
                loop,
                occluder_start_s=self.start_s,
                occluder_duration_s=self.duration_s,
                occluder_width_frac=self.occluder_width_frac,
                occluder_grey=self.occluder_grey,
            )
        return loop

    def describe(self) -> str:
        return {
            "none": "no fault",
            "illumination": f"live images gain {self.gain:g}, offset {self.offset:+g} grey "
            "levels (path images as captured)",
            "blur": f"linear motion blur of {self.blur_px} px on every live image",
            "noise": f"Gaussian noise σ = {self.noise_sigma:g} grey levels on every live image",
            "drop_tracks": f"{self.drop_fraction:.0%} of the tracked points lost at once at "
            f"t = {self.start_s:g} s",
            "path_homography": f"one i_H_(i+1) of the path (the middle pair) predicts "
            f"{self.shift_px:g} px off",
            "occluder": f"a band of {self.occluder_width_frac:.0%} of the width crossing the "
            f"image in {self.duration_s:g} s from t = {self.start_s:g} s",
        }[self.kind]


class ImageFaults:
    """The loop's ``image_fault(image, t) -> image`` for the illumination and blur faults."""

    def __init__(self, fault: Fault):
        self.fault = fault
        self.kernel = None
        if fault.kind == "blur":
            n = max(1, int(fault.blur_px))
            k = np.zeros((n, n), np.float32)
            k[n // 2, :] = 1.0 / n
            if fault.blur_angle_deg:
                R = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), fault.blur_angle_deg, 1)
                k = cv2.warpAffine(k, R, (n, n))
                k /= k.sum()
            self.kernel = k

    def __call__(self, image: np.ndarray, t: float) -> np.ndarray:
        f = self.fault
        if f.kind == "illumination":
            return cv2.convertScaleAbs(image, alpha=f.gain, beta=f.offset)
        if f.kind == "blur":
            return cv2.filter2D(image, -1, self.kernel, borderType=cv2.BORDER_REFLECT)
        return image


def apply_path_fault(path, fault: Fault):
    """A copy of ``path`` with the ``path_homography`` fault applied (else ``path`` itself):
    ``i_G_{i+1}`` composed with a shift of ``shift_px`` pixels along x, and ``i_H_{i+1}``
    recomputed from it with the images' K."""
    if fault.kind != "path_homography" or not path.pairs:
        return path
    out = copy.deepcopy(path)
    k = len(out.pairs) // 2 if fault.pair is None else fault.pair
    pair = out.pairs[k]
    T = np.array([[1.0, 0.0, fault.shift_px], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    pair.i_G_ip1 = T @ pair.i_G_ip1
    K_i, K_ip1 = out.images[k].K, out.images[k + 1].K
    pair.i_H_ip1 = np.linalg.inv(K_i) @ pair.i_G_ip1 @ K_ip1
    return out


def wrap_tracker(controller, fault: Fault, dt_s: float, seed: int = 0) -> None:
    """For ``drop_tracks``: the controller's tracker reports ``drop_fraction`` of its points
    lost on the first frame at or after ``start_s`` (frames are counted, one per period)."""
    if fault.kind != "drop_tracks":
        return
    tracker = getattr(controller, "tracker", None)
    for part in vars(controller).values() if tracker is None else ():
        tracker = getattr(part, "tracker", None)  # the controller's perception part
        if tracker is not None:
            break
    if tracker is None or not hasattr(tracker, "track"):
        raise TypeError(f"{type(controller).__name__} has no tracker to inject the fault into")
    inner = tracker.track
    rng = np.random.default_rng(seed)
    state = {"frame": 0, "done": False}
    drop_frame = int(np.ceil(fault.start_s / dt_s))

    def track(image, uv, *args, **kwargs):
        out_uv, ok = inner(image, uv, *args, **kwargs)
        state["frame"] += 1
        if not state["done"] and state["frame"] >= drop_frame and len(ok):
            ok = np.array(ok, copy=True)
            alive = np.flatnonzero(ok)
            lost = rng.choice(alive, int(round(fault.drop_fraction * len(alive))), replace=False)
            ok[lost] = False
            state["done"] = True
        return out_uv, ok

    tracker.track = track
