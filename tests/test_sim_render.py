"""Simulator: photos, scene, camera geometry and the planar renderer, against ground truth."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vismem.errors import BadInput
from vismem.geometry import pose_inv
from vismem.sim.camera import (
    CameraConfig,
    clip_convex,
    look_down_pose,
    plane_footprint,
    plane_homography,
    polygon_area,
    project,
    view_overlap,
)
from vismem.sim.photos import available_photos, load_photo
from vismem.sim.render import Renderer
from vismem.sim.scene import Scene, SceneConfig, _smooth_noise, default_scene_config

CAM = CameraConfig()
SIZE = (CAM.width, CAM.height)


@pytest.fixture(scope="module")
def default_scene() -> Scene:
    return Scene.from_config(default_scene_config())


def _apply(G, uv):
    p = np.c_[uv, np.ones(len(uv))] @ G.T
    return p[:, :2] / p[:, 2:3]


# -- photos -------------------------------------------------------------------------


def test_load_photo_grey_uint8_and_errors(tmp_path):
    img = load_photo("astronaut")
    assert img.dtype == np.uint8 and img.shape == (512, 512)
    assert img.std() > 20  # a real photograph, not a blank
    assert np.array_equal(load_photo("astronaut.png"), img)
    with pytest.raises(BadInput) as e:
        load_photo("no_such_photo")
    for name in available_photos():
        assert name in str(e.value)
    path = tmp_path / "mine.png"
    cv2.imwrite(str(path), np.arange(64 * 32, dtype=np.uint16).reshape(32, 64).astype(np.uint8))
    mine = load_photo(str(path))
    assert mine.shape == (32, 64) and mine[0, 5] == 5
    with pytest.raises(BadInput):
        load_photo(str(tmp_path / "missing.png"))


# -- scene --------------------------------------------------------------------------


def _poly_gap(P, Q):
    """Distance between two convex polygons (0 if they intersect)."""
    if polygon_area(clip_convex(P, Q)) > 0:
        return 0.0
    best = np.inf
    for A, B in ((P, Q), (Q, P)):
        for p in A:
            for i in range(len(B)):
                a, b = B[i], B[(i + 1) % len(B)]
                t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
                best = min(best, float(np.linalg.norm(p - (a + t * (b - a)))))
    return best


def test_default_scene_is_a_u_of_distinct_photos(default_scene):
    cfg = default_scene_config()
    names = [p.photo for p in cfg.photos]
    assert len(set(names)) == len(names) >= 6
    polys = default_scene.photo_polygons()
    allc = np.concatenate(polys)
    assert allc.min(0)[0] >= -0.325 and allc.max(0)[0] <= 0.325
    assert allc.min(0)[1] >= -0.225 and allc.max(0)[1] <= 0.225
    # the U is connected: consecutive photos (placed in order along the U) nearly touch
    for a, b in zip(polys[:-1], polys[1:], strict=True):
        assert _poly_gap(a, b) <= 0.006
    K = CAM.K
    left, right = look_down_pose((-0.24, 0.14, 0.30)), look_down_pose((0.24, 0.14, 0.30))
    assert view_overlap(K, left, SIZE, right, SIZE) == 0.0
    fa, fb = plane_footprint(K, left, *SIZE), plane_footprint(K, right, *SIZE)
    # no photo is seen by both views; the straight line between them crosses bare plane
    for P in polys:
        assert polygon_area(clip_convex(fa, P)) == 0 or polygon_area(clip_convex(fb, P)) == 0
    mid = plane_footprint(K, look_down_pose((0.0, 0.14, 0.30)), *SIZE)
    assert all(polygon_area(clip_convex(mid, P)) == 0 for P in polys)
    # views around the U (left column, bottom row, right column) always see photos
    around = [(-0.24, y) for y in np.linspace(0.14, -0.1, 5)]
    around += [(x, -0.1) for x in np.linspace(-0.24, 0.24, 7)]
    around += [(0.24, y) for y in np.linspace(-0.1, 0.14, 5)]
    for x, y in around:
        F = plane_footprint(K, look_down_pose((x, y, 0.30)), *SIZE)
        seen = sum(polygon_area(clip_convex(F, P)) for P in polys) / polygon_area(F)
        assert seen > 0.2, (x, y, seen)


def test_bare_plane_has_no_trackable_corner(default_scene):
    """The background's smooth noise is orders of magnitude below photo corners."""
    r = Renderer(default_scene, CAM)
    bare = r.render(look_down_pose((0.0, 0.14, 0.30)))
    photo = r.render(look_down_pose((-0.24, 0.14, 0.30)))
    assert bare.std() < 2.0
    e_bare = cv2.cornerMinEigenVal(bare, 3, 3).max()
    e_photo = np.percentile(cv2.cornerMinEigenVal(photo, 3, 3), 99.5)
    assert e_bare < 1e-3 * e_photo


def test_scene_texture_matches_photo_placement():
    """A photo pixel lands where its placement (centre, width, yaw) puts it in the world."""
    cfg = SceneConfig(
        photos=(default_scene_config().photos[0].__class__("coins", (0.01, -0.02), 0.12, 30.0),),
        background_texture_amplitude=0.0,
    )
    scene = Scene.from_config(cfg)
    (poly,) = scene.photo_polygons()
    img = load_photo("coins")
    h, w = img.shape
    assert math.isclose(np.linalg.norm(poly[1] - poly[0]), 0.12)
    assert math.isclose(np.linalg.norm(poly[3] - poly[0]), 0.12 * h / w)
    assert math.isclose(math.degrees(math.atan2(*(poly[1] - poly[0])[::-1])), 30.0)
    # the mean grey inside the polygon is the photo's mean grey
    mask = np.zeros(scene.texture.shape, np.uint8)
    uv = _apply(scene.tex_from_world, poly)
    cv2.fillConvexPoly(mask, np.round(uv).astype(np.int32), 1)
    mask = cv2.erode(mask, np.ones((5, 5), np.uint8))
    assert abs(scene.texture[mask > 0].mean() - img.mean()) < 2.0


def _texture_by_whole_passes(scene: Scene, cfg: SceneConfig) -> np.ndarray:
    """The composition's definition: each photo warped over the whole texture and blended
    through its antialiased mask (what Scene did before it worked in bounding boxes)."""
    tex = np.full(scene.texture.shape, float(cfg.background_grey), np.float32)
    h_px, w_px = tex.shape
    if cfg.background_texture_amplitude > 0:
        cell = max(cfg.background_texture_scale_m * cfg.texture_px_per_m, 2.0)
        tex += cfg.background_texture_amplitude * _smooth_noise((h_px, w_px), cell, cfg.seed)
    tex = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    for p, poly in zip(cfg.photos, scene.photo_polygons(), strict=True):
        img = load_photo(p.photo)
        dst = _apply(scene.tex_from_world, poly)
        scale = np.linalg.norm(dst[1] - dst[0]) / img.shape[1]
        if scale < 1.0:
            img = cv2.resize(img, (max(1, round(img.shape[1] * scale)),
                                   max(1, round(img.shape[0] * scale))),
                             interpolation=cv2.INTER_AREA)  # fmt: skip
        ph, pw = img.shape
        src = np.array([[-0.5, -0.5], [pw - 0.5, -0.5], [pw - 0.5, ph - 0.5], [-0.5, ph - 0.5]])
        G = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
        warped = cv2.warpPerspective(img, G, (w_px, h_px), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
        mask = np.zeros((h_px, w_px), np.uint8)
        cv2.fillConvexPoly(mask, np.round(dst * 16).astype(np.int32), 255, cv2.LINE_AA, 4)
        m = mask.astype(np.float32) / 255.0
        tex = np.rint(tex * (1.0 - m) + warped * m).astype(np.uint8)
    return tex


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_texture_composed_in_bounding_boxes_equals_whole_texture_passes(seed):
    """Overlapping, rotated photos, some on the texture's border (margin 0): the plane
    composed photo by photo in bounding boxes is the whole-texture composition, bit for bit."""
    rng = np.random.default_rng(seed)
    P = default_scene_config().photos[0].__class__
    photos = tuple(
        P(str(rng.choice(["coins", "camera", "astronaut", "rocket"])),
          tuple(rng.uniform(-0.1, 0.1, 2)), float(rng.uniform(0.03, 0.12)),
          float(rng.uniform(-180, 180)))
        for _ in range(6)
    )  # fmt: skip
    cfg = SceneConfig(photos=photos, margin_m=0.0 if seed == 0 else 0.01, seed=seed)
    scene = Scene.from_config(cfg)
    assert np.array_equal(scene.texture, _texture_by_whole_passes(scene, cfg))


# -- camera geometry ----------------------------------------------------------------


def test_look_down_pose_axes():
    T = look_down_pose((0.1, 0.2, 0.3))
    assert np.allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]))
    T = look_down_pose((0, 0, 0.3), yaw_deg=90)
    assert np.allclose(T[:3, 0], [0, 1, 0]) and np.allclose(T[:3, 2], [0, 0, -1])
    T = look_down_pose((0, 0, 0.3), yaw_deg=40, tilt_deg=25, tilt_azimuth_deg=120)
    t, az = math.radians(25), math.radians(120)
    expect = [math.sin(t) * math.cos(az), math.sin(t) * math.sin(az), -math.cos(t)]
    assert np.allclose(T[:3, 2], expect)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(T), 1)
    # seen from a yaw-0 camera, world +x is image right and world +y is image up
    uv, depth = project(CAM.K, pose_inv(look_down_pose((0, 0, 0.3))), [[0.01, 0, 0], [0, 0.01, 0]])
    cx, cy = CAM.principal_point
    assert uv[0, 0] > cx and np.isclose(uv[0, 1], cy) and uv[1, 1] < cy and np.allclose(depth, 0.3)


def test_footprint_and_overlap():
    K = CAM.K
    T = look_down_pose((0.05, -0.02, 0.3))
    F = plane_footprint(K, T, *SIZE)
    half_w, half_h = 320 * 0.3 / 600, 240 * 0.3 / 600
    expect = np.array([[-half_w, half_h], [half_w, half_h], [half_w, -half_h], [-half_w, -half_h]])
    assert np.allclose(F, expect + [0.05, -0.02])
    assert math.isclose(polygon_area(F), 4 * half_w * half_h)
    assert math.isclose(view_overlap(K, T, SIZE, T, SIZE), 1.0)
    far = look_down_pose((0.05 + 3 * half_w, -0.02, 0.3), yaw_deg=70)
    assert view_overlap(K, T, SIZE, far, SIZE) == 0.0
    shifted = look_down_pose((0.05 + half_w, -0.02, 0.3))
    assert math.isclose(view_overlap(K, T, SIZE, shifted, SIZE), 0.5)
    # a camera twice as high sees 4x the area and contains the low one: overlap 1
    high = look_down_pose((0.05, -0.02, 0.6), yaw_deg=10)
    assert math.isclose(view_overlap(K, T, SIZE, high, SIZE), 1.0)
    # a view looking at the horizon has no bounded footprint
    with pytest.raises(BadInput):
        plane_footprint(K, look_down_pose((0, 0, 0.3), tilt_deg=80), *SIZE)


def test_plane_homography_agrees_with_projections():
    rng = np.random.default_rng(3)
    K_a = CAM.K
    K_b = np.array([[500.0, 0, 300], [0, 520.0, 250], [0, 0, 1]])
    for _ in range(5):
        w_T_a = look_down_pose(
            (*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.2, 0.5)),
            *rng.uniform(-180, 180, 1),
            *rng.uniform(0, 30, 1),
            *rng.uniform(-180, 180, 1),
        )
        w_T_b = look_down_pose(
            (*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.2, 0.5)),
            *rng.uniform(-180, 180, 1),
            *rng.uniform(0, 30, 1),
            *rng.uniform(-180, 180, 1),
        )
        X = np.c_[rng.uniform(-0.3, 0.3, (50, 2)), np.zeros(50)]
        uv_a, _ = project(K_a, pose_inv(w_T_a), X)
        uv_b, _ = project(K_b, pose_inv(w_T_b), X)
        a_G_b = plane_homography(K_a, w_T_a, K_b, w_T_b)
        assert np.abs(_apply(a_G_b, uv_b) - uv_a).max() < 1e-8
        # DESIGN.md §2: a_H_b = a_R_b + (a_t_b / d_b) n_b^T, n_b pointing away from camera b
        a_T_b = pose_inv(w_T_a) @ w_T_b
        b_T_w = pose_inv(w_T_b)
        n_b = b_T_w[:3, :3] @ np.array([0.0, 0.0, -1.0])
        d_b = float(n_b @ b_T_w[:3, 3])
        assert n_b[2] > 0 and d_b > 0
        a_H_b = a_T_b[:3, :3] + np.outer(a_T_b[:3, 3] / d_b, n_b)
        G = K_a @ a_H_b @ np.linalg.inv(K_b)
        assert np.allclose(G / G[2, 2], a_G_b, atol=1e-9)


# -- renderer -----------------------------------------------------------------------


def _dot_scene(spacing=60, px_per_m=2000.0):
    """Black texture with small bright Gaussian dots on a grid (known texture positions)."""
    h, w = 1401, 1801
    tex = np.zeros((h, w), np.float32)
    uu, vv = np.meshgrid(np.arange(spacing, w - spacing, spacing), np.arange(spacing, h, spacing))
    centres = np.c_[uu.ravel(), vv.ravel()].astype(float)
    yy, xx = np.mgrid[-6:7, -6:7]
    blob = 255.0 * np.exp(-(xx**2 + yy**2) / (2 * 1.8**2))
    for u, v in centres.astype(int):
        if v + 7 < h:
            tex[v - 6 : v + 7, u - 6 : u + 7] = blob
    scene = Scene.from_texture(np.rint(tex).astype(np.uint8), px_per_m, background_grey=0)
    centres = centres[centres[:, 1] + 7 < h]
    X = np.c_[_apply(scene.world_from_tex, centres), np.zeros(len(centres))]
    return scene, X


@pytest.mark.parametrize("antialias", ["pyramid", "none", "supersample"])
def test_render_puts_points_where_the_pinhole_projects_them(antialias):
    scene, X = _dot_scene()
    cam = CameraConfig(antialias=antialias)
    r = Renderer(scene, cam)
    rng = np.random.default_rng(7)
    poses = [
        look_down_pose((0.0, 0.0, 0.3)),
        look_down_pose((0.01, -0.02, 0.9), yaw_deg=33, tilt_deg=15, tilt_azimuth_deg=-70),
    ]
    for _ in range(5):
        poses.append(
            look_down_pose(
                (*rng.uniform(-0.05, 0.05, 2), rng.uniform(0.22, 0.5)),
                yaw_deg=rng.uniform(-180, 180),
                tilt_deg=rng.uniform(0, 30),
                tilt_azimuth_deg=rng.uniform(-180, 180),
            )
        )
    levels = []
    for w_T_c in poses:
        img = r.render(w_T_c).astype(float)
        levels.append(r.mip_level(w_T_c))
        uv, _ = project(cam.K, pose_inv(w_T_c), X)
        inside = (uv[:, 0] > 12) & (uv[:, 0] < cam.width - 13)
        inside &= (uv[:, 1] > 12) & (uv[:, 1] < cam.height - 13)
        assert inside.sum() >= 20
        errs = []
        for u, v in uv[inside]:
            u0, v0 = round(u), round(v)
            win = img[v0 - 8 : v0 + 9, u0 - 8 : u0 + 9]
            yy, xx = np.mgrid[v0 - 8 : v0 + 9, u0 - 8 : u0 + 9]
            m = win.sum()
            errs.append(np.hypot((win * xx).sum() / m - u, (win * yy).sum() / m - v))
        assert max(errs) <= 0.5, (antialias, w_T_c[:3, 3], max(errs))
        assert np.median(errs) <= 0.1
    if antialias == "pyramid":
        assert max(levels) > 1.0  # the poses exercise blended coarse levels too


def test_render_is_deterministic_and_noise_is_seeded(default_scene):
    w_T_c = look_down_pose((-0.2, -0.1, 0.3), yaw_deg=20, tilt_deg=10)
    r = Renderer(default_scene, CAM)
    a, b = r.render(w_T_c), r.render(w_T_c)
    assert a.dtype == np.uint8 and a.shape == (480, 640)
    assert np.array_equal(a, b)
    noisy = Renderer(default_scene, CameraConfig(noise_sigma_grey=3.0))
    n1 = noisy.render(w_T_c, np.random.default_rng(5))
    n2 = noisy.render(w_T_c, np.random.default_rng(5))
    n3 = noisy.render(w_T_c, np.random.default_rng(6))
    assert np.array_equal(n1, n2) and not np.array_equal(n1, n3)
    # the noise is zero-mean Gaussian of the configured sigma (away from saturation)
    d = n1.astype(float) - a
    ok = (a > 15) & (a < 240)
    assert abs(d[ok].std() - 3.0) < 0.1 and abs(d[ok].mean()) < 0.05
    # the renderer's own generator is used without an rng: successive frames differ
    assert not np.array_equal(noisy.render(w_T_c), noisy.render(w_T_c))


def test_background_outside_texture_and_behind_horizon():
    tex = np.full((201, 201), 255, np.uint8)
    scene = Scene.from_texture(tex, 2000.0, background_grey=40)
    r = Renderer(scene, CAM)
    img = r.render(look_down_pose((0.0, 0.0, 0.3)))  # texture is 0.1 m wide: 200 px
    assert img[240, 320] == 255 and img[10, 10] == 40 and img[240, 100] == 40
    # looking at the horizon: rays above it must not sample a mirrored texture
    img = r.render(look_down_pose((0.0, 0.0, 0.3), tilt_deg=85, tilt_azimuth_deg=90))
    assert (img == 40).all() or (img[:200] == 40).all()


def test_pyramid_antialiasing_beats_plain_sampling():
    """A fine random texture seen from far: pyramid ≈ 4× supersampled reference."""
    rng = np.random.default_rng(0)
    tex = (rng.random((1500, 1500)) > 0.5).astype(np.uint8) * 255
    scene = Scene.from_texture(tex, 2000.0)
    w_T_c = look_down_pose((0.0, 0.0, 1.1), yaw_deg=17, tilt_deg=12, tilt_azimuth_deg=40)
    ref = Renderer(scene, CameraConfig(antialias="supersample", supersample_factor=4))
    pyr = Renderer(scene, CameraConfig(antialias="pyramid"))
    raw = Renderer(scene, CameraConfig(antialias="none"))
    assert pyr.mip_level(w_T_c) > 1.5
    R = ref.render(w_T_c).astype(float)
    inside = R != 128
    rms_pyr = np.sqrt(np.mean((pyr.render(w_T_c).astype(float) - R)[inside] ** 2))
    rms_raw = np.sqrt(np.mean((raw.render(w_T_c).astype(float) - R)[inside] ** 2))
    assert rms_pyr < 0.4 * rms_raw, (rms_pyr, rms_raw)


def test_render_matches_true_homography_between_views(default_scene):
    """Two renders of the plane are related by plane_homography (photometric check)."""
    r = Renderer(default_scene, CAM)
    K = CAM.K
    w_T_a = look_down_pose((-0.22, -0.12, 0.3), yaw_deg=10)
    w_T_b = look_down_pose((-0.19, -0.1, 0.32), yaw_deg=-25, tilt_deg=12, tilt_azimuth_deg=60)
    a, b = r.render(w_T_a), r.render(w_T_b)
    a_G_b = plane_homography(K, w_T_a, K, w_T_b)
    b_in_a = cv2.warpPerspective(b, a_G_b, SIZE, flags=cv2.INTER_LINEAR, borderValue=0)
    valid = cv2.warpPerspective(np.full_like(b, 255), a_G_b, SIZE, borderValue=0) == 255
    valid = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    diff = np.abs(b_in_a.astype(float) - a)[valid]
    assert valid.mean() > 0.5 and np.median(diff) < 3.0
    # a one-pixel shift of the homography makes it markedly worse
    T = np.array([[1.0, 0, 1.0], [0, 1.0, 0], [0, 0, 1.0]])
    shifted = cv2.warpPerspective(b, T @ a_G_b, SIZE, flags=cv2.INTER_LINEAR, borderValue=0)
    assert np.mean(np.abs(shifted.astype(float) - a)[valid]) > 1.5 * np.mean(diff)
