"""The simulated closed loop: render → controller.step → robot.step, with history and scoring.

Per control period: the scene is rendered at the robot's camera pose (plus
optional sensor noise and a passing occluder), the controller turns the image
into a camera twist, the twist is saturated (uniform scaling, so its
direction is kept) and sent to the robot. The loop stops when the controller
reports convergence or failure, the robot refuses a step, or ``max_steps``
is reached; the reason is recorded. The ground-truth desired pose is used
only for the final score, never by the controller.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from vismem.control import saturate
from vismem.geometry import pose_inv, theta_u
from vismem.options import option
from vismem.path import ImagePath
from vismem.servo.perception import H_DIRECT
from vismem.servo.speed_profile import SpeedProfile, equal_speed, settle_error

TIMING_PARTS = ("render", "track", "homographies", "control", "robot")


@dataclass(frozen=True)
class LoopConfig:
    """The simulated closed loop."""

    dt_s: float = option(
        0.04, doc="control period (one camera image per period)", unit="s", min=1e-4
    )
    max_steps: int = option(3000, doc="stop (not converged) after this many steps", min=1)
    max_linear_velocity_mps: float = option(
        0.05, doc="saturation of the camera's linear speed (0: none)", unit="m/s", min=0.0
    )
    max_angular_velocity_deg_s: float = option(
        30.0, doc="saturation of the camera's angular speed (0: none)", unit="deg/s", min=0.0
    )
    speed_profile: SpeedProfile = option(
        "native",
        doc="native: each method's twist as computed; equal: every twist rescaled along its "
        "direction to the equal_* speeds, slowing near a view the controller converges onto "
        "(docs/servo.md, 'Speed profiles')",
    )
    equal_linear_speed_mps: float = option(
        0.03, doc="equal profile: the camera's linear speed", unit="m/s", min=1e-6
    )
    equal_angular_speed_deg_s: float = option(
        6.0,
        doc="equal profile: its angular speed, when the rotation is the larger part of the "
        "twist (≈ the linear one over d̂: the same image speed)",
        unit="deg/s",
        min=1e-6,
    )
    equal_ramp_error: float = option(
        0.05,
        doc="equal profile: near a view the controller converges onto, the speed falls in "
        "proportion to its error (|X_t|, or pixels / f) below this (0: no ramp)",
        min=0.0,
    )
    image_noise_sigma_grey: float = option(
        0.0,
        doc="extra Gaussian noise the loop adds to each image (on top of the camera's)",
        unit="grey level",
        min=0.0,
    )
    occluder_start_s: float = option(
        -1.0, doc="time an occluding object enters the image (negative: no occluder)", unit="s"
    )
    occluder_duration_s: float = option(
        1.0, doc="time the occluder takes to cross the image", unit="s", min=0.01
    )
    occluder_width_frac: float = option(
        0.25, doc="width of the occluding band, as a fraction of the image width", min=0.0, max=1.0
    )
    occluder_grey: int = option(40, doc="grey level of the occluder", min=0, max=255)
    opencv_threads: int = option(
        1,
        doc="OpenCV threads during the loop (restored after): its per-frame work is too "
        "small to gain from threads, which only add jitter; 0 = leave OpenCV's setting",
        min=0,
    )
    anim_every: int = option(
        5, doc="keep the tracked/attracted points of every n-th step for animations", min=1
    )
    seed: int = option(0, doc="seed of the loop's noise")


@dataclass
class RunResult:
    """One closed-loop run: per-step arrays (controller's view + ground truth) and the summary."""

    method: str
    robot: str
    converged: bool
    reason: str
    steps: int
    #: per-step lists, stacked by :meth:`to_arrays`
    rows: dict[str, list] = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    w_T_c_desired: np.ndarray | None = None
    anim_steps: list[int] = field(default_factory=list)
    anim_tracked_uv: list[np.ndarray] = field(default_factory=list)
    anim_predicted_uv: list[np.ndarray] = field(default_factory=list)
    attrs: dict = field(default_factory=dict)

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """(per-step arrays keyed as ``vismem.run_io.STEP_KEYS`` + ground truth, scalar attrs)."""
        out = {}
        for k, v in self.rows.items():
            out[k] = np.asarray(v)
        return out, {**self.summary, **self.attrs}

    def to_record(self):
        """The :class:`vismem.run_io.RunRecord` that ``write_run`` stores."""
        from vismem.run_io import SUMMARY_KEYS, RunRecord

        arrays, attrs = self.to_arrays()
        w_T_c = arrays.pop("w_T_c", None)
        arrays.pop("tilt_true_deg", None)
        summary = {k: attrs[k] for k in SUMMARY_KEYS if k in attrs}
        extra = {k: v for k, v in attrs.items() if k not in SUMMARY_KEYS}
        return RunRecord(
            summary=summary,
            steps=arrays,
            timing_parts=list(TIMING_PARTS),
            anim_steps=np.asarray(self.anim_steps, np.int64),
            anim_tracked_uv=self.anim_tracked_uv,
            anim_predicted_uv=self.anim_predicted_uv,
            w_T_c=w_T_c,
            w_T_c_desired=self.w_T_c_desired,
            extra=extra,
        )


def _occlude(img: np.ndarray, t: float, cfg: LoopConfig) -> None:
    """A vertical band crossing the image from left to right during the occluder's time."""
    if cfg.occluder_start_s < 0:
        return
    s = (t - cfg.occluder_start_s) / cfg.occluder_duration_s
    if not 0.0 <= s <= 1.0:
        return
    w = img.shape[1]
    bw = int(round(cfg.occluder_width_frac * w))
    x0 = int(round(-bw + s * (w + bw)))
    a, b = max(0, x0), min(w, x0 + bw)
    if b > a:
        img[:, a:b] = cfg.occluder_grey


def tilt_deg(w_T_c: np.ndarray) -> float:
    """Angle between the optical axis and the downward normal of the plane z = 0, degrees."""
    z = w_T_c[:3, 2]
    return float(np.degrees(np.arccos(np.clip(-z[2], -1.0, 1.0))))


def pose_error(w_T_c: np.ndarray, w_T_d: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation deg) between two poses."""
    e = pose_inv(w_T_d) @ w_T_c
    return float(np.linalg.norm(e[:3, 3]) * 1e3), float(
        np.degrees(np.linalg.norm(theta_u(e[:3, :3])))
    )


def run_closed_loop(
    path: ImagePath,
    controller_cfg,
    robot,
    renderer,
    loop_cfg: LoopConfig | None = None,
    w_T_c_desired: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    *,
    w_T_c_initial: np.ndarray | None = None,
    controller=None,
    progress=None,
    image_fault=None,
) -> RunResult:
    """Servo ``robot`` along ``path``; see the module docstring.

    Parameters
    ----------
    path
        The image path (the controller's only knowledge of the scene).
    controller_cfg
        :class:`~vismem.servo.config.ServoConfig` (ignored if ``controller`` given).
    robot
        A :class:`~vismem.sim.robot.FreeCamera` or :class:`~vismem.sim.robot.UR5Robot`,
        already at the initial pose unless ``w_T_c_initial`` is given.
    renderer
        :class:`~vismem.sim.render.Renderer` of the scene.
    w_T_c_desired
        Ground-truth desired pose, for scoring only.
    controller
        Any object with ``step(image) -> StepOutput`` and ``method`` (e.g. a baseline).
    progress
        Optional callable ``progress(step_index, StepOutput)``.
    image_fault
        Optional callable ``image_fault(image, t_s) -> image`` applied to each live image
        before the controller sees it (:mod:`vismem.sim.faults`).
    """
    cfg = loop_cfg or LoopConfig()
    rng = rng if rng is not None else np.random.default_rng(cfg.seed)
    if controller is None:
        from vismem.servo.controller import PotentialController

        controller = PotentialController(path, renderer.K, controller_cfg)
    robot_kind = getattr(robot, "kind", type(robot).__name__)
    rows: dict[str, list] = {
        k: []
        for k in (
            "t_s",
            "phase",
            "i_star",
            "segment",
            "target",
            "n_tracked",
            "visible_per_image",
            "H_source",
            "visible_selected",
            "potential",
            "final_error",
            "twist",
            "pp_in_psi0",
            "timing_ms",
            "w_T_c",
            "tilt_true_deg",
            "tilt_est_deg",
            "n_attracted",
        )
    }
    if robot_kind == "ur5":
        rows["q"] = []
    if getattr(robot, "n_commands", 6) < 6:
        rows["command"] = []
    result = RunResult(
        method=getattr(controller, "method", "?"),
        robot=robot_kind,
        converged=False,
        reason="",
        steps=0,
        rows=rows,
        w_T_c_desired=None if w_T_c_desired is None else np.array(w_T_c_desired),
    )
    if w_T_c_initial is not None:
        st = robot.reset(w_T_c_initial)
        if not st.ok:
            result.reason = f"robot: cannot reach the initial pose ({st.reason})"
            _finish(result, [], controller_cfg, cfg)
            return result
    threads = cv2.getNumThreads()
    if cfg.opencv_threads > 0:
        cv2.setNumThreads(cfg.opencv_threads)
    try:
        poses, converged, reason = _loop(
            controller, robot, renderer, cfg, rng, rows, result, progress, image_fault
        )
    finally:
        cv2.setNumThreads(threads)
    result.converged = converged
    result.reason = reason
    result.steps = len(rows["t_s"])
    _finish(result, poses, controller_cfg, cfg)
    return result


def _loop(controller, robot, renderer, cfg: LoopConfig, rng, rows, result, progress, image_fault):
    noise = np.empty(renderer.size[::-1], np.int16) if cfg.image_noise_sigma_grey > 0 else None
    w_max = math.radians(cfg.max_angular_velocity_deg_s)
    f_px = float(np.mean(np.diag(renderer.K)[:2]))
    #: commands the robot takes: 6 for a camera twist, 2 for a unicycle's (v, ω)
    n_commands = getattr(robot, "n_commands", 6)
    poses = []
    reason = f"max steps ({cfg.max_steps}) reached"
    converged = False
    for k in range(cfg.max_steps):
        t = k * cfg.dt_s
        w_T_c = np.array(robot.w_T_c, float)
        t0 = time.perf_counter()
        img = renderer.render(w_T_c, rng)
        if noise is not None:
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
            cv2.randn(noise, 0.0, cfg.image_noise_sigma_grey)
            img = cv2.add(img, noise, dtype=cv2.CV_8U)
        _occlude(img, t, cfg)
        if image_fault is not None:
            img = image_fault(img, t)
        t1 = time.perf_counter()
        out = controller.step(img)
        t2 = time.perf_counter()
        twist, _ = saturate(_profiled(out, cfg, f_px), cfg.max_linear_velocity_mps, w_max)
        st = None
        if out.status == "running":
            if n_commands < 6:
                # a robot with fewer degrees of freedom takes the law's command u, scaled as
                # the twist it makes (the profile and the saturation keep its direction); it
                # applies its own limits, and the twist recorded is the one its wheels made
                st = robot.step(_command(out, n_commands, twist), cfg.dt_s)
                twist = robot.J_r @ robot.u
            else:
                st = robot.step(twist, cfg.dt_s)
        t3 = time.perf_counter()
        tm = out.timings or {}
        rows["t_s"].append(t)
        # baselines call their first phase "ibvs": only the final law is phase 1
        final = out.phase == "final"
        rows["phase"].append(1 if final else 0)
        rows["i_star"].append(-1 if final else out.i_star)
        rows["segment"].append(-1 if final else out.segment)
        rows["target"].append(out.target)
        rows["n_tracked"].append(out.n_tracked)
        rows["visible_per_image"].append(np.asarray(out.V_sizes, np.int64))
        rows["H_source"].append(np.asarray(out.H_source, np.int8))
        rows["visible_selected"].append(out.n_visible_selected)
        rows["potential"].append(out.potential)
        rows["final_error"].append(out.final_error)
        rows["twist"].append(twist if out.status == "running" else np.zeros(6))
        rows["pp_in_psi0"].append(np.asarray(out.pp_in_psi0, float))
        rows["timing_ms"].append(
            [
                (t1 - t0) * 1e3,
                tm.get("track", 0.0),
                tm.get("homographies", 0.0),
                tm.get("control", 0.0),
                (t3 - t2) * 1e3,
            ]
        )
        rows["w_T_c"].append(w_T_c)
        rows["tilt_true_deg"].append(tilt_deg(w_T_c))
        rows["tilt_est_deg"].append(out.tilt_deg)
        rows["n_attracted"].append(out.n_attracted)
        if "q" in rows:
            rows["q"].append(np.array(robot.q, float))
        if "command" in rows:
            rows["command"].append(robot.u.copy() if st is not None else np.zeros(n_commands))
        if k % cfg.anim_every == 0:
            result.anim_steps.append(k)
            result.anim_tracked_uv.append(
                np.zeros((0, 2)) if out.tracked_uv is None else out.tracked_uv
            )
            result.anim_predicted_uv.append(
                np.zeros((0, 2)) if out.target_uv is None else out.target_uv
            )
        poses.append(w_T_c)
        if progress is not None:
            progress(k, out)
        if out.status == "converged":
            converged, reason = True, out.reason or "converged"
            break
        if out.status == "failed":
            reason = out.reason
            break
        if st is not None and not st.ok:
            reason = f"robot: {st.reason}"
            break
    poses.append(np.array(robot.w_T_c, float))
    return poses, converged, reason


def _profiled(out, cfg: LoopConfig, f_px: float) -> np.ndarray:
    """The step's twist under ``cfg.speed_profile`` (before the saturation)."""
    if cfg.speed_profile == "native":
        return out.twist
    return equal_speed(
        out.twist,
        cfg.equal_linear_speed_mps,
        math.radians(cfg.equal_angular_speed_deg_s),
        settle_error(out, f_px),
        cfg.equal_ramp_error,
    )


def _command(out, n: int, twist: np.ndarray) -> np.ndarray:
    """The law's robot command u of a step, scaled as its twist was (``twist``: after the
    speed profile and the saturation, along the same direction); a step that commands
    nothing (blind, stopped) records the zero twist instead, which is no command at all."""
    u = None if out.command is None else np.asarray(out.command, float)
    norm = float(np.linalg.norm(out.twist))
    if u is None or u.shape != (n,) or norm == 0.0:
        if norm > 0.0:
            raise ValueError(f"controller step has a twist but no ({n},) robot command")
        return np.zeros(n)
    return u * (float(np.linalg.norm(twist)) / norm)


def _finish(result: RunResult, poses: list, controller_cfg, cfg: LoopConfig) -> None:
    rows = result.rows
    s: dict = {
        "method": result.method,
        "robot": result.robot,
        "converged": result.converged,
        "reason": result.reason,
        "steps": result.steps,
    }
    if poses and result.w_T_c_desired is not None:
        e_mm, e_deg = pose_error(poses[-1], result.w_T_c_desired)
    else:
        e_mm = e_deg = math.nan
    s["final_error_mm"] = e_mm
    s["final_error_deg"] = e_deg
    P = np.array([p[:3, 3] for p in poses]) if poses else np.zeros((0, 3))
    s["path_length_m"] = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    rot = 0.0
    for a, b in zip(poses[:-1], poses[1:], strict=False):
        rot += float(np.linalg.norm(theta_u(a[:3, :3].T @ b[:3, :3])))
    s["rotation_deg"] = math.degrees(rot)
    pp = np.array(rows["pp_in_psi0"]) if rows["pp_in_psi0"] else np.zeros((0, 2))
    pp = pp[np.all(np.isfinite(pp), axis=1)] if len(pp) else pp
    s["pp_path_length_px"] = float(np.sum(np.linalg.norm(np.diff(pp, axis=0), axis=1)))
    tilts = [tilt_deg(p) for p in poses]
    s["max_tilt_deg"] = float(max(tilts)) if tilts else math.nan
    # blind steps (no direct t_H_i: an occluder, say) see nothing by definition; the
    # visibility constraint is read over the steps that had the view
    vis = np.asarray(rows["visible_selected"], np.int64).reshape(-1)
    sighted = np.array([np.any(np.asarray(h) == H_DIRECT) for h in rows["H_source"]], bool)
    s["min_visible"] = int(vis[sighted].min()) if sighted.any() else 0
    s["blind_steps"] = int(np.sum(~sighted))
    T = np.array(rows["timing_ms"]) if rows["timing_ms"] else np.zeros((0, len(TIMING_PARTS)))
    total = T.sum(axis=1) if len(T) else np.zeros(0)
    s["median_step_ms"] = float(np.median(total)) if len(total) else math.nan
    s["speed_profile"] = cfg.speed_profile
    result.summary = s
    attrs = {
        "mean_step_ms": float(np.mean(total)) if len(total) else math.nan,
        "max_step_ms": float(np.max(total)) if len(total) else math.nan,
        "dt_s": cfg.dt_s,
    }
    if cfg.speed_profile == "equal":
        attrs["equal_linear_speed_mps"] = cfg.equal_linear_speed_mps
        attrs["equal_angular_speed_deg_s"] = cfg.equal_angular_speed_deg_s
        attrs["equal_ramp_error"] = cfg.equal_ramp_error
    for i, name in enumerate(TIMING_PARTS):
        attrs[f"median_{name}_ms"] = float(np.median(T[:, i])) if len(T) else math.nan
    if hasattr(controller_cfg, "safeguards"):
        attrs["safeguards"] = controller_cfg.safeguards()
    d_hat = getattr(controller_cfg, "plane_distance_m", None)
    if d_hat is not None:
        attrs["plane_distance_estimate_m"] = float(d_hat)
        attrs["translation_note"] = (
            "translations are known up to the plane distance d; the commanded linear velocity "
            f"is the scaled one times the configured estimate d̂ = {float(d_hat):g} m"
        )
    result.attrs = attrs
