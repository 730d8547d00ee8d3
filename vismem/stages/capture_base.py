"""Stage ``capture-base``: the image base, simulated (paper §IV's plane of photographs) or
read from a user's folder of images.

``run_simulated(config, workspace)`` renders the base views of the config's scene;
``run_folder(workspace, images_dir, ...)`` ingests real photographs. Both write
``base.h5`` and return its path.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from vismem.artefacts import check_writable, write_artefact
from vismem.base import ImageBase, write_base
from vismem.config import Config
from vismem.errors import BadInput
from vismem.imageio import (
    IMAGE_SUFFIXES,
    ImageUndecodable,
    ImageUnreadable,
    printable,
    read_image,
)
from vismem.lock import locks_workspace
from vismem.log import logger
from vismem.options import option, shown
from vismem.progress import progress
from vismem.sim.views import ViewSpec
from vismem.workspace import Workspace


@dataclass(frozen=True)
class BaseViewsConfig:
    """Where the simulated base's images are taken: a jittered grid, a list of views, or a
    route driven by the unicycle (its camera mount: ``robot.unicycle``)."""

    mode: str = option(
        "grid",
        doc="'grid' (generated from the ranges below), 'list' (views) or 'route' (views along "
        "a route driven by the unicycle robot, taught as mobile robots are)",
    )
    x_range_m: tuple[float, float] = option((-0.26, 0.26), doc="grid extent along x", unit="m")
    y_range_m: tuple[float, float] = option((-0.16, 0.16), doc="grid extent along y", unit="m")
    spacing_m: float = option(0.08, doc="grid step", unit="m", min=0.005)
    heights_m: tuple[float, ...] = option(
        (0.30,), doc="camera heights above the plane, one grid layer each", unit="m", min=0.01
    )
    yaw_deg: float = option(0.0, doc="yaw of every grid view before jitter", unit="deg")
    yaw_jitter_deg: float = option(10.0, doc="uniform yaw jitter (±)", unit="deg", min=0, max=180)
    tilt_max_deg: float = option(
        5.0, doc="uniform tilt of the optical axis, up to", unit="deg", min=0, max=60
    )
    position_jitter_m: float = option(
        0.005, doc="uniform jitter of each grid position (±)", unit="m", min=0
    )
    seed: int = option(0, doc="seed of the jitter and of the sensor noise")
    views: tuple[ViewSpec, ...] = option((), doc="explicit views (mode 'list')")
    route_waypoints_m: tuple[tuple[float, float], ...] = option(
        (),
        doc="mode 'route': the floor points (x, y) the robot's axle centre drives through, in "
        "straight lines, turning in place at each",
        unit="m",
    )
    route_step_m: float = option(
        0.04, doc="mode 'route': a view every this much axle travel", unit="m", min=1e-3
    )
    route_turn_step_deg: float = option(
        15.0,
        doc="mode 'route': a view every this much turn in place at a waypoint",
        unit="deg",
        min=0.5,
        max=180.0,
    )

    def validate(self, where: str) -> None:
        from vismem.errors import ConfigError

        if self.mode not in ("grid", "list", "route"):
            raise ConfigError(
                f"{where}.mode: expected 'grid', 'list' or 'route', got {self.mode!r}."
            )
        if self.mode == "list" and not self.views:
            raise ConfigError(f"{where}.views: mode 'list' needs at least one view.")
        if self.mode == "route":
            P = np.asarray(self.route_waypoints_m, float).reshape(-1, 2)
            if len(P) < 2:
                raise ConfigError(
                    f"{where}.route_waypoints_m: mode 'route' needs at least two waypoints "
                    "[[x, y], ...] (metres)."
                )
            if np.any(np.hypot(*np.diff(P, axis=0).T) < 1e-6):
                raise ConfigError(
                    f"{where}.route_waypoints_m: two consecutive waypoints coincide; the "
                    "heading between them is undefined."
                )
        for axis, (lo, hi) in (("x", self.x_range_m), ("y", self.y_range_m)):
            if hi < lo:
                raise ConfigError(f"{where}.{axis}_range_m: expected [min, max], got [{lo}, {hi}].")


def base_views(cfg: BaseViewsConfig, mount=None) -> list[tuple[str, np.ndarray]]:
    """(name, w_T_c) of every base view, deterministic for a given config and seed.

    ``mount`` (a :class:`~vismem.sim.unicycle.UnicycleConfig`, default its defaults) is the
    camera mount of the robot that drives a route (mode 'route')."""
    if cfg.mode == "list":
        return [(v.name or f"v{i:03d}", v.w_T_c()) for i, v in enumerate(cfg.views)]
    if cfg.mode == "route":
        from vismem.sim.unicycle import UnicycleConfig, UnicycleRobot, route_poses

        robot = UnicycleRobot(mount or UnicycleConfig())
        poses = route_poses(cfg.route_waypoints_m, cfg.route_step_m, cfg.route_turn_step_deg)
        return [(f"route{i:03d}", robot.camera_pose(p)) for i, p in enumerate(poses)]
    from vismem.sim.camera import look_down_pose

    rng = np.random.default_rng(cfg.seed)
    xs = np.arange(cfg.x_range_m[0], cfg.x_range_m[1] + 1e-9, cfg.spacing_m)
    ys = np.arange(cfg.y_range_m[0], cfg.y_range_m[1] + 1e-9, cfg.spacing_m)
    views = []
    for layer, z in enumerate(cfg.heights_m):
        for row, y in enumerate(ys):
            for col, x in enumerate(xs):
                jx, jy = rng.uniform(-cfg.position_jitter_m, cfg.position_jitter_m, 2)
                yaw = cfg.yaw_deg + rng.uniform(-cfg.yaw_jitter_deg, cfg.yaw_jitter_deg)
                tilt = rng.uniform(0.0, cfg.tilt_max_deg)
                azimuth = rng.uniform(0.0, 360.0)
                w_T_c = look_down_pose(
                    (x + jx, y + jy, z), yaw_deg=yaw, tilt_deg=tilt, tilt_azimuth_deg=azimuth
                )
                views.append((f"h{layer}_r{row:02d}_c{col:02d}", w_T_c))
    return views


def scene_yaml(config: Config) -> str:
    return config.to_yaml(["scene", "camera"])


def render_views(config: Config, views: list[tuple[str, np.ndarray]], seed: int) -> ImageBase:
    """Render ``views`` of the config's scene with its camera (noise seeded by ``seed``)."""
    from vismem.sim.render import Renderer
    from vismem.sim.scene import Scene

    renderer = Renderer(Scene.from_config(config.scene), config.camera)
    K = config.camera.K
    rng = np.random.default_rng(seed)
    images, Ks, gt = {}, {}, {}
    for name, w_T_c in progress(views, desc="render base"):
        images[name] = renderer.render(w_T_c, rng=rng)
        Ks[name] = K
        gt[name] = w_T_c
    return ImageBase(
        names=[n for n, _ in views],
        images=images,
        K=Ks,
        kind="sim",
        scene_yaml=scene_yaml(config),
        ground_truth_w_T_c=gt,
    )


@locks_workspace
def run_simulated(config: Config, workspace: Path, *, overwrite: bool = False) -> Path:
    """Render the simulated base of ``config`` into ``workspace/base.h5``."""
    out = Workspace(workspace).base
    check_writable(out, overwrite)
    base = render_views(config, base_views(config.base, config.robot.unicycle), config.base.seed)
    # a route's views depend on the robot that drove it
    sections = ["scene", "camera", "base"] + (["robot"] if config.base.mode == "route" else [])
    with write_artefact(
        out,
        "vismem.base",
        config_yaml=config.to_yaml(sections),
        overwrite=overwrite,
    ) as f:
        write_base(f, base)
    logger.info("rendered %d base views into %s", len(base.names), out)
    return out


# --- a folder of real images -------------------------------------------------------------------


def read_intrinsics_file(path: Path) -> dict:
    """Parse ``--intrinsics``: fx, fy, cx, cy (pixels), optionally per image under ``images:``."""
    from vismem.yamlio import load_yaml

    path = Path(path)
    data = load_yaml(path, "intrinsics file")

    def parse(entry, where):
        if not isinstance(entry, dict):
            raise BadInput(f"{path}: {where}: expected a mapping with fx, fy, cx, cy (pixels).")
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in entry]
        unknown = sorted(str(k) for k in entry if k not in ("fx", "fy", "cx", "cy"))
        if missing or unknown:
            what = f"missing {', '.join(missing)}" if missing else f"unknown key {unknown[0]}"
            raise BadInput(f"{path}: {where}: {what}; expected fx, fy, cx, cy in pixels.")
        vals = {}
        for k in ("fx", "fy", "cx", "cy"):
            v = entry[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise BadInput(
                    f"{path}: {where}.{k}: expected a finite number of pixels, got {shown(v)}."
                )
            vals[k] = float(v)
        if vals["fx"] <= 0 or vals["fy"] <= 0:
            raise BadInput(f"{path}: {where}: fx and fy must be positive.")
        return np.array([[vals["fx"], 0, vals["cx"]], [0, vals["fy"], vals["cy"]], [0, 0, 1.0]])

    if not isinstance(data, dict):
        raise BadInput(f"{path}: expected a mapping with fx, fy, cx, cy (pixels).")
    per_image = data.pop("images", None)
    if per_image is not None and not isinstance(per_image, dict):
        raise BadInput(f"{path}: images: expected a mapping of image name to fx, fy, cx, cy.")
    result = {"default": parse(data, "top level") if data else None, "images": {}}
    for stem, entry in (per_image or {}).items():
        result["images"][str(stem)] = parse(entry, f"images.{stem}")
    result["source"] = path
    return result


def intrinsics_for(K_file: dict, stem: str, width: int, height: int) -> np.ndarray:
    """The K of image ``stem`` (width × height) from a parsed intrinsics file, checked against
    the image: a principal point outside it is a mistyped file, not a camera."""
    path = K_file["source"]
    K = K_file["images"].get(stem, K_file["default"])
    where = f"images.{stem}" if stem in K_file["images"] else "top level"
    if K is None:
        raise BadInput(
            f"{path}: no intrinsics for image {stem!r}; add it under images: or give top-level "
            "fx, fy, cx, cy."
        )
    cx, cy = K[0, 2], K[1, 2]
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise BadInput(
            f"{path}: {where}: principal point ({cx:g}, {cy:g}) is outside image {stem!r} of "
            f"{width}x{height} pixels; cx, cy are pixel coordinates (about half the size)."
        )
    return K


def K_from_fov(width: int, height: int, fov_deg: float) -> np.ndarray:
    """Pinhole K with square pixels and the principal point at the image centre."""
    f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])


def ingest_folder(
    images_dir: Path,
    *,
    intrinsics: Path | None = None,
    fov_deg: float | None = None,
    skip_bad: bool = False,
) -> ImageBase:
    """Read every image of ``images_dir`` (sorted by name; names are file stems)."""
    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise BadInput(f"{images_dir}: not a folder. --images expects a folder of images.")
    files = sorted(p for p in images_dir.iterdir() if not p.name.startswith(".") and p.is_file())
    if not files:
        raise BadInput(f"{images_dir}: the folder is empty; expected image files ({_suffixes()}).")
    stems: dict[str, Path] = {}
    candidates = []
    for p in files:
        if p.suffix.lower() not in IMAGE_SUFFIXES:
            logger.warning("%s: not an image file (by its ending), skipped", printable(p))
            continue
        if p.stem in stems:
            raise BadInput(
                f"{stems[p.stem]} and {p} have the same name {p.stem!r}: image names are file "
                "stems and must be unique. Rename or remove one of them."
            )
        stems[p.stem] = p
        candidates.append(p)
    if not candidates:
        raise BadInput(
            f"{images_dir}: no image file in the folder; expected files ending in {_suffixes()}."
        )
    K_file = read_intrinsics_file(intrinsics) if intrinsics else None
    if K_file is not None:
        unknown = sorted(set(K_file["images"]) - set(stems))
        if unknown:
            raise BadInput(
                f"{intrinsics}: images.{unknown[0]}: no image {unknown[0]!r} in {images_dir} "
                "(names are file stems). Fix the name or remove the entry."
            )
    if K_file is None and fov_deg is None:
        fov_deg = 60.0
        logger.warning(
            "no --intrinsics given: assuming a horizontal field of view of 60 degrees for every "
            "image (pass --intrinsics K.yaml or --fov-deg to set it)"
        )
    images, Ks, skipped = {}, {}, []
    for p in progress(candidates, desc="read images"):
        try:
            image = read_image(p)
        except (ImageUnreadable, ImageUndecodable) as e:
            if not skip_bad:
                raise type(e)(f"{e} Remove it, or pass --skip-bad to skip such images.") from None
            logger.warning("%s Skipped (--skip-bad).", e)
            skipped.append(printable(p.name))
            continue
        h, w = image.shape[:2]
        if K_file is not None:
            K = intrinsics_for(K_file, p.stem, w, h)
        else:
            K = K_from_fov(w, h, fov_deg)
        images[p.stem], Ks[p.stem] = image, K
    if not images:
        raise BadInput(f"{images_dir}: none of the image files could be decoded.")
    names = sorted(images)
    return ImageBase(names=names, images=images, K=Ks, kind="folder", skipped=skipped)


def folder_digest(images_dir: Path) -> str:
    """sha256 over the (name, size, sha256) of every visible file of ``images_dir``: what
    tells whether a base is still the folder it was made from (its path alone does not)."""
    import hashlib

    from vismem.artefacts import file_sha256

    h = hashlib.sha256()
    for p in sorted(Path(images_dir).iterdir()):
        if p.name.startswith(".") or not p.is_file():
            continue
        try:
            content = file_sha256(p)
        except OSError:  # skipped under --skip-bad; its name and size still count
            content = "unreadable"
        h.update(os.fsencode(p.name) + b"\0")
        h.update(f"{p.stat().st_size}:{content}\n".encode())
    return h.hexdigest()


def _suffixes() -> str:
    return ", ".join(IMAGE_SUFFIXES)


@locks_workspace
def run_folder(
    workspace: Path,
    images_dir: Path,
    *,
    intrinsics: Path | None = None,
    fov_deg: float | None = None,
    skip_bad: bool = False,
    overwrite: bool = False,
) -> Path:
    """Ingest ``images_dir`` into ``workspace/base.h5`` and return its path."""
    out = Workspace(workspace).base
    check_writable(out, overwrite)
    base = ingest_folder(images_dir, intrinsics=intrinsics, fov_deg=fov_deg, skip_bad=skip_bad)
    record = yaml.safe_dump(
        {
            "images_dir": str(images_dir),
            "images_sha256": folder_digest(images_dir),
            "intrinsics": str(intrinsics) if intrinsics else None,
            "fov_deg": fov_deg,
            "skip_bad": skip_bad,
        },
        sort_keys=False,
    )
    with write_artefact(out, "vismem.base", config_yaml=record, overwrite=overwrite) as f:
        write_base(f, base)
    logger.info("read %d images into %s", len(base.names), out)
    return out


def summary(path: Path) -> dict:
    """The ``--json`` summary of a written base."""
    from vismem.artefacts import open_artefact, read_str_list

    with open_artefact(path, "vismem.base") as f:
        return {
            "stage": "capture-base",
            "base": str(path),
            "images": len(read_str_list(f, "names")),
            "skipped": read_str_list(f, "skipped"),
        }
