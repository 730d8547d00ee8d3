"""Robots that carry the simulated camera: an ideal free-flying camera and a UR5 arm
(the differential-drive base is :mod:`vismem.sim.unicycle`).

Both share one interface: ``.w_T_c`` (the camera pose in the world, 4×4),
``reset(w_T_c) -> RobotStatus`` and ``step(v_c, dt) -> RobotStatus`` where
``v_c = (v, ω)`` is the camera twist expressed in the camera frame (the
velocity a visual-servoing law outputs). Failures of the motion itself
(unreachable pose, joint limit, collision, singularity) are statuses with a
reason, never exceptions.

UR5 (:class:`UR5Robot`): example-robot-data's ``ur5_robot.urdf`` (±2π wrist
limits), loaded by Pinocchio for kinematics and by pybullet (kinematic
stepping, no dynamics) for self-collision and table checks. The camera is a
frame fixed on ``tool0`` (optical axis = tool0's z by default). Each step maps
the camera twist to joint velocities through Pinocchio's frame Jacobian in
``LOCAL`` (rows (v, ω) in the camera frame, the twist's order) and a
pseudo-inverse that is damped only near singularities (λ² grows from 0 as the
smallest singular value falls below ``singular_value_threshold``), scales the
joint velocities uniformly to respect the velocity limit, and integrates with
``pin.integrate``. Limits and collisions are checked on the new configuration
*before* it is accepted: if a joint would leave its range, or the arm would
collide with itself or go below the table (z = 0), the arm does not move and
the step returns ``ok=False`` with the reason (``"joint limit: elbow_joint"``,
``"self-collision: upper_arm_link/wrist_2_link"``, ``"below table: wrist_3_link"``),
so the caller can stop the run and report it.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import importlib.util
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from vismem.errors import BadInput
from vismem.geometry import pose_inv, twist_exp
from vismem.log import logger
from vismem.options import option
from vismem.sim.unicycle import UnicycleConfig, UnicycleRobot

_UR5_REL = Path("example-robot-data/robots/ur_description/urdf/ur5_robot.urdf")
#: IK acceptance: the pose error left after convergence
IK_TOL_POS_M = 1e-6
IK_TOL_ROT_RAD = 1e-5


@dataclass(frozen=True)
class RobotStatus:
    """Outcome of a robot command. ``reason`` explains a failure, or notes a degraded
    but accepted step (damping near a singularity, velocity scaling)."""

    ok: bool
    reason: str = ""
    #: smallest singular value of the camera Jacobian at the start of the step (UR5)
    sigma_min: float = math.nan
    #: uniform factor applied to the joint velocities to respect their limit (UR5)
    velocity_scale: float = 1.0


@dataclass(frozen=True)
class RobotConfig:
    """The robot carrying the camera."""

    kind: Literal["ur5", "free", "unicycle"] = option(
        "ur5",
        doc="ur5: UR5 arm (Pinocchio + pybullet); free: ideal free-flying camera; unicycle: "
        "differential-drive base on the floor (robot.unicycle, docs/mobile.md)",
    )
    base_xyz: tuple[float, float, float] = option(
        (0.0, -0.40, 0.0), doc="position of the arm's base_link in the world", unit="m"
    )
    base_yaw_deg: float = option(
        90.0, doc="rotation of the arm's base about world +z (0: base x along world +x)", unit="deg"
    )
    camera_offset_xyz: tuple[float, float, float] = option(
        (0.0, 0.0, 0.0), doc="camera centre in the tool0 frame", unit="m"
    )
    camera_offset_rpy_deg: tuple[float, float, float] = option(
        (0.0, 0.0, 0.0),
        doc="camera orientation in tool0 (roll, pitch, yaw about fixed x, y, z); 0: optical "
        "axis = tool0 z",
        unit="deg",
    )
    max_joint_velocity_rad_s: float = option(
        1.5,
        doc="joint speed limit (also capped by the URDF's limits); the joint velocity vector "
        "is scaled uniformly to respect it",
        unit="rad/s",
        min=1e-3,
    )
    singular_value_threshold: float = option(
        0.03,
        doc="the pseudo-inverse is damped when the Jacobian's smallest singular value falls "
        "below this",
        unit="m or rad per rad",
        min=0.0,
    )
    damping_max: float = option(
        0.03, doc="damping λ reached at an exact singularity", unit="m or rad per rad", min=0.0
    )
    check_collisions: bool = option(
        True, doc="check self-collision and the table plane in pybullet at every step"
    )
    collision_margin_m: float = option(
        0.0, doc="links closer than this count as colliding", unit="m", min=0.0
    )
    table_z_m: float = option(
        0.0, doc="height of the table plane no link (but the base) may go below", unit="m"
    )
    urdf: str = option("", doc="path to the UR5 URDF; empty: example-robot-data's ur5_robot.urdf")
    unicycle: UnicycleConfig = option(
        default_factory=UnicycleConfig,
        doc="the differential-drive base and its camera mount (kind: unicycle)",
    )


def _rpy(rpy_deg) -> np.ndarray:
    r, p, y = (math.radians(a) for a in rpy_deg)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _rot_log_norm(R: np.ndarray) -> float:
    c = (np.trace(R) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


# -- the free-flying camera ---------------------------------------------------------


class FreeCamera:
    """An ideal camera that realises every twist exactly:
    ``w_T_c ← w_T_c @ twist_exp(dt · v_c)``."""

    kind = "free"

    def __init__(self, w_T_c: np.ndarray | None = None):
        self.w_T_c = np.eye(4) if w_T_c is None else np.array(w_T_c, float)

    def reset(self, w_T_c: np.ndarray) -> RobotStatus:
        w_T_c = np.asarray(w_T_c, float)
        if w_T_c.shape != (4, 4) or not np.isfinite(w_T_c).all():
            return RobotStatus(False, "bad pose: expected a finite 4x4 matrix")
        self.w_T_c = w_T_c.copy()
        return RobotStatus(True)

    def step(self, v_c: np.ndarray, dt: float) -> RobotStatus:
        v_c = np.asarray(v_c, float)
        if v_c.shape != (6,) or not np.isfinite(v_c).all() or not dt > 0:
            return RobotStatus(False, "bad command: expected a finite (6,) twist and dt > 0")
        self.w_T_c = self.w_T_c @ twist_exp(dt * v_c)
        return RobotStatus(True)

    def close(self) -> None:
        pass


# -- locating the UR5 ---------------------------------------------------------------


def find_ur5_urdf(path: str = "") -> Path:
    """example-robot-data's ``ur5_robot.urdf`` (the ±2π wrist-limit one)."""
    if path:
        p = Path(path).expanduser()
        if not p.is_file():
            raise BadInput(f"robot.urdf: no such file {p}.")
        return p
    candidates: list[Path] = []
    if importlib.util.find_spec("example_robot_data") is not None:
        try:
            import example_robot_data as erd  # type: ignore[import-not-found]

            candidates.append(Path(erd.getModelPath(str(_UR5_REL.parent))) / _UR5_REL)
        except Exception:  # noqa: BLE001 - any failure: fall back to the file search
            pass
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        candidates.append(Path(str(dist.locate_file(Path("cmeel.prefix/share") / _UR5_REL))))
    except importlib.metadata.PackageNotFoundError:
        pass
    for prefix in dict.fromkeys([sys.prefix, sys.base_prefix, "/opt/openrobots", "/usr"]):
        candidates.append(Path(prefix) / "share" / _UR5_REL)
        candidates.extend(
            Path(prefix).glob(f"lib/python3*/site-packages/cmeel.prefix/share/{_UR5_REL}")
        )
    for c in candidates:
        if c.is_file():
            return c
    raise BadInput(
        "robot.kind = ur5 needs example-robot-data's ur5_robot.urdf, which was not found "
        f"(looked in: {', '.join(str(c) for c in candidates[:4])} ...). Install it "
        "(pip install example-robot-data), set robot.urdf to the file, or use robot.kind: free."
    )


def _package_root(urdf: Path) -> Path | None:
    """The folder that ``package://example-robot-data/...`` URIs refer to."""
    for parent in urdf.parents:
        if parent.name == "example-robot-data":
            return parent
    return None


def _srdf_disabled_pairs(urdf: Path) -> set[frozenset[str]]:
    srdf = urdf.parent.parent / "srdf" / "ur5.srdf"
    pairs: set[frozenset[str]] = set()
    if srdf.is_file():
        text = srdf.read_text()
        for a, b in re.findall(r'disable_collisions\s+link1="([^"]+)"\s+link2="([^"]+)"', text):
            pairs.add(frozenset((a, b)))
    return pairs


# -- the UR5 ------------------------------------------------------------------------


class UR5Robot:
    """A UR5 arm carrying the camera on its tool flange (see the module docstring)."""

    kind = "ur5"

    def __init__(self, cfg: RobotConfig | None = None):
        import pinocchio as pin

        self.cfg = cfg = cfg or RobotConfig()
        self._pin = pin
        self.urdf = find_ur5_urdf(cfg.urdf)
        self.model = pin.buildModelFromUrdf(str(self.urdf))
        if self.model.nq != 6 or not self.model.existFrame("tool0"):
            raise BadInput(f"robot.urdf: {self.urdf} is not a 6-joint arm with a tool0 frame.")
        tool = self.model.getFrameId("tool0")
        tool_frame = self.model.frames[tool]
        off = pin.SE3(_rpy(cfg.camera_offset_rpy_deg), np.asarray(cfg.camera_offset_xyz, float))
        self.camera_frame = self.model.addFrame(
            pin.Frame(
                "camera",
                tool_frame.parentJoint,
                tool,
                tool_frame.placement * off,
                pin.FrameType.OP_FRAME,
            )
        )
        self.data = self.model.createData()
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        self.v_max = np.minimum(self.model.velocityLimit, cfg.max_joint_velocity_rad_s)
        yaw = math.radians(cfg.base_yaw_deg)
        self.w_T_base = np.eye(4)
        self.w_T_base[:3, :3] = np.array(
            [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
        )
        self.w_T_base[:3, 3] = cfg.base_xyz
        self.base_T_w = pose_inv(self.w_T_base)
        self._bullet = _BulletArm(self.urdf, self.w_T_base, self.joint_names, cfg)
        self.q = self.nominal_q()
        self._fk()
        self._bullet.set_q(self.q)

    # -- kinematics -----------------------------------------------------------------

    def nominal_q(self, pan: float = 0.0) -> np.ndarray:
        """Elbow up, wrist down (tool z along −z), the arm turned by ``pan``."""
        return np.array([pan, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])

    def _fk(self) -> None:
        self.w_T_c = self.camera_pose(self.q)

    def camera_pose(self, q: np.ndarray) -> np.ndarray:
        """Forward kinematics: ``w_T_c`` at joint angles ``q`` (Pinocchio)."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.w_T_base @ self.data.oMf[self.camera_frame].homogeneous

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Camera-frame Jacobian (6×6), rows (v, ω) in the camera frame (Pinocchio LOCAL)."""
        pin = self._pin
        return pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, float), self.camera_frame, pin.LOCAL
        )

    def _damped_pinv_apply(self, J: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float, bool]:
        U, s, Vt = np.linalg.svd(J)
        smin = float(s[-1])
        eps, lam_max = self.cfg.singular_value_threshold, self.cfg.damping_max
        lam2 = 0.0
        if smin < eps:
            lam2 = (1.0 - (smin / eps) ** 2) * lam_max**2
        gain = s / (s**2 + lam2) if lam2 > 0 else 1.0 / s
        return Vt.T @ (gain * (U.T @ v)), smin, lam2 > 0

    # -- the robot interface --------------------------------------------------------

    def step(self, v_c: np.ndarray, dt: float) -> RobotStatus:
        """Move for ``dt`` seconds with the camera twist ``v_c`` (camera frame)."""
        v_c = np.asarray(v_c, float)
        if v_c.shape != (6,) or not np.isfinite(v_c).all() or not dt > 0:
            return RobotStatus(False, "bad command: expected a finite (6,) twist and dt > 0")
        J = self.jacobian(self.q)
        qd, smin, damped = self._damped_pinv_apply(J, v_c)
        if not np.isfinite(qd).all():
            return RobotStatus(False, "singularity: the Jacobian is rank-deficient", smin)
        peak = np.max(np.abs(qd) / self.v_max)
        scale = 1.0 if peak <= 1.0 else float(1.0 / peak)
        qd = qd * scale
        q_new = self._pin.integrate(self.model, self.q, qd * dt)
        notes = []
        if damped:
            notes.append(f"near singularity: damped (sigma_min={smin:.3g})")
        if scale < 1.0:
            notes.append(f"joint velocity limit: scaled by {scale:.3g}")
        bad, w_T_c = self._admissible(q_new)
        if bad:
            self._bullet.set_q(self.q)
            return RobotStatus(False, bad, smin, scale)
        self.q = q_new
        # the forward kinematics the check just did at q_new, if it did
        self.w_T_c = w_T_c if w_T_c is not None else self.camera_pose(q_new)
        return RobotStatus(True, "; ".join(notes), smin, scale)

    def set_joints(self, q: np.ndarray) -> RobotStatus:
        """Put the arm at joint angles ``q`` (6,) if they are admissible."""
        q = np.asarray(q, float)
        if q.shape != (6,) or not np.isfinite(q).all():
            return RobotStatus(False, "bad joints: expected 6 finite angles")
        reason = self._check(q)
        if reason:
            self._bullet.set_q(self.q)
            return RobotStatus(False, reason)
        self.q = q.copy()
        self._fk()
        return RobotStatus(True, sigma_min=float(np.linalg.svd(self.jacobian(q))[1][-1]))

    def configuration_problem(self, q: np.ndarray) -> str:
        """Why joint angles ``q`` are inadmissible (limit, self-collision, below table),
        or "" if they are fine. The arm does not move."""
        reason = self._check(np.asarray(q, float))
        self._bullet.set_q(self.q)
        return reason

    def _check(self, q: np.ndarray) -> str:
        """Empty if ``q`` is admissible, else the reason. Leaves pybullet's arm at ``q``
        (if within limits): the caller puts it back at ``self.q`` when ``q`` is refused."""
        return self._admissible(q)[0]

    def _admissible(self, q: np.ndarray) -> tuple[str, np.ndarray | None]:
        """:meth:`_check`'s reason, and ``w_T_c`` at ``q`` when the check computed it."""
        out = np.flatnonzero((q < self.lower) | (q > self.upper))
        if out.size:
            return f"joint limit: {self.joint_names[out[0]]}", None
        if not self.cfg.check_collisions:
            return "", None
        # the camera is not a pybullet body: keep its centre above the table too
        w_T_c = self.camera_pose(q)
        if w_T_c[2, 3] <= self.cfg.table_z_m + self.cfg.collision_margin_m:
            return "below table: camera", w_T_c
        self._bullet.set_q(q)
        return self._bullet.collision(), w_T_c

    def reset(self, w_T_c: np.ndarray) -> RobotStatus:
        """Put the camera at ``w_T_c`` by numerical IK (damped least squares on the SE(3)
        log error) from several elbow-up, wrist-down seeds; the first admissible
        (within limits, collision-free) solution in seed order wins. The arm does not
        move if none is found."""
        w_T_c = np.asarray(w_T_c, float)
        if w_T_c.shape != (4, 4) or not np.isfinite(w_T_c).all():
            return RobotStatus(False, "bad pose: expected a finite 4x4 matrix")
        base_T_c = self.base_T_w @ w_T_c
        converged_but = ""
        for seed in self._ik_seeds(base_T_c):
            q = self.ik(base_T_c, seed)
            if q is None:
                continue
            reason = self._check(q)
            if reason:
                converged_but = converged_but or reason
                continue
            self.q = q
            self._fk()
            self._bullet.set_q(q)
            return RobotStatus(True, sigma_min=float(np.linalg.svd(self.jacobian(q))[1][-1]))
        self._bullet.set_q(self.q)
        if converged_but:
            return RobotStatus(
                False, f"unreachable: every IK solution is inadmissible ({converged_but})"
            )
        return RobotStatus(False, "unreachable")

    def _ik_seeds(self, base_T_c: np.ndarray) -> list[np.ndarray]:
        p = base_T_c[:3, 3]
        r = math.hypot(p[0], p[1])
        # the tool sits ~0.109 m to the side of the arm's plane
        pan = math.atan2(p[1], p[0]) - (math.asin(min(0.109 / r, 1.0)) if r > 1e-6 else 0.0)
        # yaw of the camera about the vertical, relative to the pan
        R = base_T_c[:3, :3]
        yaw = math.atan2(R[1, 0], R[0, 0])
        seeds = []
        for lift, elbow in ((-1.2, 1.6), (-1.8, 1.9), (-0.8, 1.0), (-2.2, 2.4)):
            q = np.array([pan, lift, elbow, -math.pi / 2 - lift - elbow, -math.pi / 2, 0.0])
            q[5] = math.remainder(pan - yaw - math.pi / 2, 2 * math.pi)
            seeds.append(q)
        return seeds

    def ik(self, base_T_c: np.ndarray, q0: np.ndarray, max_iter: int = 100) -> np.ndarray | None:
        """Joint angles putting the camera at ``base_T_c`` (in the base frame), or None."""
        pin = self._pin
        target = pin.SE3(base_T_c[:3, :3].copy(), base_T_c[:3, 3].copy())
        q = np.array(q0, float)
        for _ in range(max_iter):
            pin.framesForwardKinematics(self.model, self.data, q)
            e = pin.log6(self.data.oMf[self.camera_frame].actInv(target)).vector
            if np.linalg.norm(e[:3]) < 1e-10 and np.linalg.norm(e[3:]) < 1e-10:
                break
            J = pin.computeFrameJacobian(self.model, self.data, q, self.camera_frame, pin.LOCAL)
            # Levenberg-Marquardt: damping grows with the error, vanishes at convergence
            mu = 1e-8 + 1e-3 * float(e @ e)
            dq = J.T @ np.linalg.solve(J @ J.T + mu * np.eye(6), e)
            n = np.linalg.norm(dq)
            if n > 0.5:
                dq *= 0.5 / n
            q = pin.integrate(self.model, q, dq)
        M = self.camera_pose(q)
        target_w = self.w_T_base @ base_T_c
        if (
            np.linalg.norm(M[:3, 3] - target_w[:3, 3]) > IK_TOL_POS_M
            or _rot_log_norm(M[:3, :3].T @ target_w[:3, :3]) > IK_TOL_ROT_RAD
        ):
            return None
        # joints with a ±2π range: pick the turn closest to zero (most margin both ways)
        for i in range(6):
            if self.upper[i] - self.lower[i] > 2 * math.pi:
                q[i] = math.remainder(q[i], 2 * math.pi)
        return q

    def link_pose_bullet(self, link: str) -> np.ndarray:
        """World pose of a URDF link as pybullet holds it at the current joints (for
        cross-checks)."""
        self._bullet.set_q(self.q)
        return self._bullet.link_pose(link)

    def close(self) -> None:
        self._bullet.close()

    def __del__(self):
        with contextlib.suppress(Exception):  # interpreter shutdown
            self.close()


def _import_pybullet():
    """pybullet, imported without the build-time banner its C code prints on stderr (noise
    under -q and in every log)."""
    if "pybullet" not in sys.modules:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 2)
                import pybullet  # noqa: F401
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    return sys.modules["pybullet"]


class _BulletArm:
    """The arm in a pybullet DIRECT world: kinematic state, self-collision, table."""

    def __init__(self, urdf: Path, w_T_base: np.ndarray, joint_names: list[str], cfg: RobotConfig):
        p = _import_pybullet()

        self.p = p
        self.cfg = cfg
        self.cid = p.connect(p.DIRECT)
        pos = w_T_base[:3, 3].tolist()
        quat = _quat_xyzw(w_T_base[:3, :3])
        self.body = self._load(urdf, pos, quat)
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=self.cid)):
            info = p.getJointInfo(self.body, j, physicsClientId=self.cid)
            self.joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        self.joints = [self.joint_index[n] for n in joint_names]
        has_geom = [
            name
            for name, j in self.link_index.items()
            if p.getCollisionShapeData(self.body, j, physicsClientId=self.cid)
        ]
        disabled = _srdf_disabled_pairs(urdf)
        self.pairs = [
            (a, b)
            for i, a in enumerate(has_geom)
            for b in has_geom[i + 1 :]
            if frozenset((a, b)) not in disabled and not self._adjacent(a, b)
        ]
        self.table_links = [n for n in has_geom if n not in ("base_link", "world")]
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.cid)
        self.table = p.createMultiBody(
            0.0, plane, basePosition=[0, 0, cfg.table_z_m], physicsClientId=self.cid
        )

    def _adjacent(self, a: str, b: str) -> bool:
        p = self.p
        ia, ib = self.link_index[a], self.link_index[b]
        pa = p.getJointInfo(self.body, ia, physicsClientId=self.cid)[16]
        pb = p.getJointInfo(self.body, ib, physicsClientId=self.cid)[16]
        return pa == ib or pb == ia

    def _load(self, urdf: Path, pos, quat) -> int:
        p = self.p
        try:
            return p.loadURDF(str(urdf), pos, quat, useFixedBase=True, physicsClientId=self.cid)
        except p.error:
            pass
        # pybullet could not resolve package:// URIs: load a copy with absolute paths
        root = _package_root(urdf)
        text = urdf.read_text()
        if root is not None:
            text = text.replace("package://example-robot-data/", f"{root.as_posix()}/")
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d) / urdf.name
            tmp.write_text(text)
            try:
                return p.loadURDF(str(tmp), pos, quat, useFixedBase=True, physicsClientId=self.cid)
            except p.error:
                pass
            # last resort: kinematics only, no meshes (no collision checks possible)
            stripped = re.sub(r"<(visual|collision)>.*?</\1>", "", text, flags=re.S)
            tmp.write_text(stripped)
            logger.warning(
                "pybullet could not load the UR5 meshes of %s: loaded without visuals and "
                "collisions, so self-collision is not checked",
                urdf,
            )
            return p.loadURDF(str(tmp), pos, quat, useFixedBase=True, physicsClientId=self.cid)

    def set_q(self, q: np.ndarray) -> None:
        for j, qi in zip(self.joints, q, strict=True):
            self.p.resetJointState(self.body, j, float(qi), physicsClientId=self.cid)

    def collision(self) -> str:
        p, m = self.p, self.cfg.collision_margin_m
        for a, b in self.pairs:
            if p.getClosestPoints(
                self.body,
                self.body,
                m,
                self.link_index[a],
                self.link_index[b],
                physicsClientId=self.cid,
            ):
                return f"self-collision: {a}/{b}"
        for name in self.table_links:
            if p.getClosestPoints(
                self.body, self.table, m, self.link_index[name], -1, physicsClientId=self.cid
            ):
                return f"below table: {name}"
        return ""

    def link_pose(self, link: str) -> np.ndarray:
        p = self.p
        st = p.getLinkState(
            self.body,
            self.link_index[link],
            computeForwardKinematics=True,
            physicsClientId=self.cid,
        )
        T = np.eye(4)
        T[:3, :3] = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        T[:3, 3] = st[4]
        return T

    def close(self) -> None:
        if self.cid is not None and self.p.isConnected(self.cid):
            self.p.disconnect(self.cid)
        self.cid = None


def _quat_xyzw(R: np.ndarray) -> list[float]:
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return [x, y, z, w]


def make_robot(cfg: RobotConfig | None = None) -> FreeCamera | UR5Robot | UnicycleRobot:
    """The robot of ``cfg.kind``."""
    cfg = cfg or RobotConfig()
    if cfg.kind == "free":
        return FreeCamera()
    if cfg.kind == "unicycle":
        return UnicycleRobot(cfg.unicycle)
    return UR5Robot(cfg)
