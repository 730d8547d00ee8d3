"""The simulated scene: photographs laid on the plane z = 0.

The whole plane is one grey uint8 texture: texture pixel (u, v) (pixel centres
at integers, OpenCV's convention) and world point (x, y, 0) are related by the
affine map ``tex_from_world`` (3×3), with u growing along world +x and v along
world −y, so that the texture looks like the plane seen from above by a camera
of yaw 0 (:func:`vismem.sim.camera.look_down_pose`). Outside the texture the
plane is ``background_grey``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vismem.errors import BadInput, ConfigError
from vismem.options import option
from vismem.sim.photos import load_photo, resolve_photo


@dataclass(frozen=True)
class PhotoPlacement:
    """One photograph on the plane."""

    photo: str = option(doc="photo name (scikit-image sample, see PHOTOS.md) or image path")
    center_m: tuple[float, float] = option(doc="centre of the photo on the plane (x, y)", unit="m")
    width_m: float = option(
        0.14, doc="printed width of the photo; its height follows the aspect", unit="m", min=1e-3
    )
    yaw_deg: float = option(
        0.0, doc="rotation of the photo about the plane normal (+z), counter-clockwise", unit="deg"
    )


def _u_shape() -> tuple[PhotoPlacement, ...]:
    # In order along the U (top left, down, across, up to top right), over
    # x in [-0.32, 0.32], y in [-0.22, 0.22]; neighbours overlap by <= 5 mm or leave
    # a gap of <= 4 mm. The columns' inner edges are at |x| = 0.18, so a view from
    # 0.3 m centred at (0, 0.14) (footprint +-0.16 m in x) sees no photo: the top
    # middle is bare.
    P = PhotoPlacement
    return (
        P("astronaut", (-0.25, 0.09), 0.14),  # top left, y in [0.020, 0.160]
        P("coins", (-0.25, -0.0298), 0.14),  # left, y in [-0.085, 0.025]
        P("camera", (-0.25, -0.15), 0.14),  # bottom left, y in [-0.220, -0.080]
        P("chelsea", (-0.0895, -0.1618), 0.175),  # bottom, x in [-0.177, -0.002]
        P("coffee", (0.0895, -0.1617), 0.175),  # bottom, x in [0.002, 0.177]
        P("hubble_deep_field", (0.25, -0.159), 0.14),  # bottom right, y in [-0.220, -0.098]
        P("retina", (0.25, -0.033), 0.14),  # right, y in [-0.103, 0.037]
        P("rocket", (0.25, 0.0787), 0.14),  # top right, y in [0.032, 0.125]
    )


@dataclass(frozen=True)
class SceneConfig:
    """A plane z = 0 textured with photographs."""

    photos: tuple[PhotoPlacement, ...] = option(
        default_factory=_u_shape, doc="the photographs laid on the plane"
    )
    background_grey: int = option(
        128, doc="grey level of the bare plane", unit="grey level", min=0, max=255
    )
    background_texture_amplitude: float = option(
        2.0,
        doc="amplitude of the smooth, seeded noise on the bare plane (too weak and smooth "
        "to give trackable corners)",
        unit="grey level",
        min=0.0,
        max=20.0,
    )
    background_texture_scale_m: float = option(
        0.03, doc="correlation length of the bare plane's noise", unit="m", min=1e-3
    )
    texture_px_per_m: float = option(
        2000.0, doc="resolution of the plane texture", unit="px/m", min=100.0, max=20000.0
    )
    margin_m: float = option(
        0.02, doc="bare plane kept around the photos' bounding box", unit="m", min=0.0
    )
    seed: int = option(0, doc="seed of the bare plane's noise")

    def validate(self, where: str = "") -> None:
        label = where or "scene"
        if not self.photos:
            raise ConfigError(f"{label}.photos: at least one photo is needed.")
        for i, p in enumerate(self.photos):
            try:
                resolve_photo(p.photo)
            except BadInput as e:
                raise ConfigError(f"{label}.photos[{i}].photo: {e}") from None


def default_scene_config() -> SceneConfig:
    """The U-shaped scene of the paper experiment (DESIGN.md §4)."""
    return SceneConfig()


def _photo_corners(p: PhotoPlacement, aspect_h_over_w: float) -> np.ndarray:
    """World (4, 2) corners: top-left, top-right, bottom-right, bottom-left of the photo."""
    w, h = p.width_m, p.width_m * aspect_h_over_w
    local = np.array([[-w / 2, h / 2], [w / 2, h / 2], [w / 2, -h / 2], [-w / 2, -h / 2]])
    c, s = math.cos(math.radians(p.yaw_deg)), math.sin(math.radians(p.yaw_deg))
    R = np.array([[c, -s], [s, c]])
    return local @ R.T + np.asarray(p.center_m, float)


def _smooth_noise(shape: tuple[int, int], cell_px: float, seed: int) -> np.ndarray:
    """Zero-mean, unit-peak smooth noise: a coarse random grid, bicubically upsampled."""
    h, w = shape
    gh, gw = int(math.ceil(h / cell_px)) + 3, int(math.ceil(w / cell_px)) + 3
    grid = np.random.default_rng(seed).uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
    big = cv2.resize(grid, (int(gw * cell_px), int(gh * cell_px)), interpolation=cv2.INTER_CUBIC)[
        :h, :w
    ]
    # the bicubic kernel overshoots a little: renormalise to a peak of 1
    big = big - float(big.mean())
    return big / max(float(np.abs(big).max()), 1e-6)


class Scene:
    """The composed plane texture and the photos' outlines, in world metres."""

    def __init__(
        self,
        texture: np.ndarray,
        tex_from_world: np.ndarray,
        background_grey: int,
        polygons: list[np.ndarray],
        names: list[str],
    ):
        self.texture = texture
        self.tex_from_world = tex_from_world
        self.world_from_tex = np.linalg.inv(tex_from_world)
        self.background_grey = int(background_grey)
        self._polygons = polygons
        self.photo_names = names

    @classmethod
    def from_config(cls, cfg: SceneConfig) -> Scene:
        """Compose the texture of the plane from the config's photographs."""
        s = float(cfg.texture_px_per_m)
        photos = [load_photo(p.photo) for p in cfg.photos]
        polygons = [
            _photo_corners(p, img.shape[0] / img.shape[1])
            for p, img in zip(cfg.photos, photos, strict=True)
        ]
        allc = np.concatenate(polygons)
        lo = allc.min(axis=0) - cfg.margin_m
        hi = allc.max(axis=0) + cfg.margin_m
        w_px = int(math.ceil((hi[0] - lo[0]) * s)) + 1
        h_px = int(math.ceil((hi[1] - lo[1]) * s)) + 1
        # u = s (x - x_min), v = s (y_max - y): pixel (0, 0) is centred at (x_min, y_max)
        tex_from_world = np.array([[s, 0.0, -s * lo[0]], [0.0, -s, s * hi[1]], [0.0, 0.0, 1.0]])

        tex = np.full((h_px, w_px), float(cfg.background_grey), np.float32)
        if cfg.background_texture_amplitude > 0:
            cell = max(cfg.background_texture_scale_m * s, 2.0)
            tex += cfg.background_texture_amplitude * _smooth_noise((h_px, w_px), cell, cfg.seed)
        tex = np.clip(np.rint(tex), 0, 255).astype(np.uint8)

        for img, poly in zip(photos, polygons, strict=True):
            ph, pw = img.shape
            # photo pixel centres: (0, 0) at the top-left corner's half-pixel inside
            src = np.array([[-0.5, -0.5], [pw - 0.5, -0.5], [pw - 0.5, ph - 0.5], [-0.5, ph - 0.5]])
            dst = _apply(tex_from_world, poly)
            tex_G_photo = cv2.getPerspectiveTransform(
                src.astype(np.float32), dst.astype(np.float32)
            )
            # photos are downsampled to the texture resolution: prefilter with INTER_AREA
            # where the photo is finer than the texture, so that it does not alias
            scale = np.linalg.norm(dst[1] - dst[0]) / pw
            if scale < 1.0:
                small = cv2.resize(
                    img,
                    (max(1, round(pw * scale)), max(1, round(ph * scale))),
                    interpolation=cv2.INTER_AREA,
                )
                sh, sw = small.shape
                src = np.array(
                    [[-0.5, -0.5], [sw - 0.5, -0.5], [sw - 0.5, sh - 0.5], [-0.5, sh - 0.5]]
                )
                tex_G_photo = cv2.getPerspectiveTransform(
                    src.astype(np.float32), dst.astype(np.float32)
                )
                img = small
            # warp and blend only the photo's bounding box (plus the antialiased edge): a
            # whole-texture pass per photo made composing a large base's plane quadratic
            x0, y0 = (max(0, int(np.floor(v)) - 2) for v in dst.min(axis=0))
            x1 = min(w_px, int(np.ceil(dst[:, 0].max())) + 3)
            y1 = min(h_px, int(np.ceil(dst[:, 1].max())) + 3)
            if x1 <= x0 or y1 <= y0:
                continue
            roi_G_tex = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            warped = cv2.warpPerspective(
                img,
                roi_G_tex @ tex_G_photo,
                (x1 - x0, y1 - y0),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            corners = np.round(dst * 16).astype(np.int32) - np.array([x0 * 16, y0 * 16], np.int32)
            cv2.fillConvexPoly(mask, corners, 255, cv2.LINE_AA, 4)
            m = mask.astype(np.float32) / 255.0
            roi = tex[y0:y1, x0:x1]
            tex[y0:y1, x0:x1] = np.rint(roi * (1.0 - m) + warped * m).astype(np.uint8)
        tex.setflags(write=False)
        return cls(
            tex, tex_from_world, cfg.background_grey, polygons, [p.photo for p in cfg.photos]
        )

    def photo_polygons(self) -> list[np.ndarray]:
        """Each photo's (4, 2) corners in world metres (TL, TR, BR, BL as printed)."""
        return [p.copy() for p in self._polygons]

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the photos (of the texture if none), in metres."""
        if not self._polygons:
            return self.texture_bounds_m
        allc = np.concatenate(self._polygons)
        return (*allc.min(axis=0).tolist(), *allc.max(axis=0).tolist())

    @property
    def texture_bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the texture (pixel borders), in world metres."""
        h, w = self.texture.shape
        c = _apply(self.world_from_tex, np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]))
        return (float(c[0, 0]), float(c[1, 1]), float(c[1, 0]), float(c[0, 1]))

    @classmethod
    def from_texture(
        cls,
        texture: np.ndarray,
        px_per_m: float,
        origin_xy_m: tuple[float, float] = (0.0, 0.0),
        background_grey: int = 128,
    ) -> Scene:
        """A scene made of one given texture (e.g. a synthetic test pattern).

        The texture's centre lies at ``origin_xy_m``; it has no photo polygons.
        """
        texture = np.ascontiguousarray(texture, dtype=np.uint8)
        h, w = texture.shape
        s = float(px_per_m)
        x0 = origin_xy_m[0] - (w - 1) / 2 / s
        y1 = origin_xy_m[1] + (h - 1) / 2 / s
        tex_from_world = np.array([[s, 0.0, -s * x0], [0.0, -s, s * y1], [0.0, 0.0, 1.0]])
        return cls(texture, tex_from_world, background_grey, [], [])


def _apply(G: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.asarray(xy, float) @ G[:, :2].T + G[:, 2]
    return p[:, :2] / p[:, 2:3]
