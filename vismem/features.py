"""Interest points and descriptors (paper §II-A, §II-B).

Three detectors/descriptors, chosen by :attr:`FeatureConfig.kind`:

- ``sift`` (default): OpenCV SIFT, RootSIFT-normalised (Arandjelović & Zisserman
  2012: L1-normalise, square root, so that Euclidean distance compares like the
  Hellinger kernel);
- ``orb``: OpenCV ORB, 256-bit binary descriptors packed in 32 bytes (Hamming);
- ``paper``: what the paper used: Harris corners (high grey-level curvature,
  [11]) detected at several scales, described by local-jet differential
  invariants in the spirit of Schmid & Mohr (1997) [20]: Gaussian derivatives up
  to third order combined into quantities invariant to image rotation,
  computed at several scales around the detection scale.

The ``paper`` descriptor, component by component. With scale-normalised
Gaussian derivatives ``L_ij.. = σ^n ∂^n (G_σ * I)`` and Einstein summation over
the image axes (ε the 2-D antisymmetric tensor), the Hilbert invariants up to
third order are (Schmid & Mohr eq. 2, without the zeroth-order L)::

    LiLi, LiLijLj, Lii, LijLji,
    εij (Ljkl Li Lk Ll − Ljkk Li Ll Ll), Liij Lj Lk Lk − Lijk Li Lj Lk,
    −εij Ljkl Li Lk Ll, Lijk Li Lj Lk

Each is a polynomial of degree 2, 3, 1, 2, 4, 4, 4, 4 in the grey levels; the
signed root of that degree makes every component scale like the grey levels
(``sign(v)|v|^(1/deg)``). Each component is then divided by its standard
deviation over the Harris points of natural photographs (a fixed diagonal
Mahalanobis metric, :data:`_PAPER_COMPONENT_STD`, measured on scikit-image's
bundled photos), and the whole vector is L2-normalised. Dropping L and the
final normalisation make the descriptor invariant to affine grey-level changes
``a·I + b`` (the paper's "illumination variations"); scale-normalised
derivatives measured at scales proportional to the detection scale give the
invariance to scale changes, within the range of detection scales.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from vismem.imageio import to_grey_u8
from vismem.options import option

FeatureKind = Literal["sift", "orb", "paper"]


@dataclass(frozen=True)
class FeatureConfig:
    """Interest points and descriptors of every base and query image."""

    kind: FeatureKind = option(
        "sift",
        doc="detector/descriptor: sift (default), orb (binary, fast), paper (Harris + local jet)",
    )
    max_features: int = option(
        2000, doc="keep at most this many interest points per image, strongest first", min=1
    )
    root_sift: bool = option(True, doc="RootSIFT normalisation of SIFT descriptors")
    sift_contrast_threshold: float = option(
        0.02,
        doc="SIFT contrast threshold (OpenCV's default is 0.04; lower finds more points)",
        min=0,
    )
    sift_edge_threshold: float = option(10.0, doc="SIFT edge-response threshold", min=1)
    sift_octave_layers: int = option(3, doc="SIFT layers per octave", min=1, max=10)
    sift_sigma: float = option(1.6, doc="SIFT base blur", unit="px", min=0.5)
    orb_scale_factor: float = option(1.2, doc="ORB pyramid scale factor", min=1.01, max=2.0)
    orb_levels: int = option(8, doc="ORB pyramid levels", min=1, max=20)
    orb_fast_threshold: int = option(20, doc="ORB FAST threshold", unit="grey levels", min=1)
    paper_sigma: float = option(
        1.5, doc="paper: finest differentiation scale of the Harris detector", unit="px", min=0.7
    )
    paper_scale_step: float = option(
        1.26, doc="paper: ratio between consecutive detection and descriptor scales", min=1.05
    )
    paper_detection_scales: int = option(
        6, doc="paper: number of Harris detection scales", min=1, max=10
    )
    paper_descriptor_scales: int = option(
        4, doc="paper: scales per descriptor, from the detection scale up", min=1, max=6
    )
    paper_integration_ratio: float = option(
        2.0, doc="paper: Harris integration scale / differentiation scale", min=1.0
    )
    paper_harris_k: float = option(
        0.04, doc="paper: Harris det − k·trace² constant", min=0, max=0.25
    )
    paper_quality_level: float = option(
        1e-4,
        doc="paper: keep corners whose response exceeds this fraction of the best",
        min=0,
        max=1,
    )


@dataclass
class Features:
    """The interest points of one image."""

    #: (N, 2) float32 pixel positions (u, v)
    keypoints_uv: np.ndarray
    #: (N, D) float32, or (N, 32) uint8 packed bits for ORB
    descriptors: np.ndarray
    #: (N,) float32 detection scale in pixels (SIFT/ORB keypoint size, Harris σ_D)
    scales: np.ndarray
    #: (N,) float32 orientation in radians (image axes, v down)
    orientations: np.ndarray
    #: (N,) float32 detector response
    responses: np.ndarray
    #: detector kind
    kind: str = "sift"
    #: (width, height) of the image
    image_size: tuple[int, int] = field(default=(0, 0))

    def __len__(self) -> int:
        return int(self.keypoints_uv.shape[0])

    @property
    def is_binary(self) -> bool:
        """True for packed binary descriptors (Hamming distance)."""
        return self.descriptors.dtype == np.uint8


def descriptor_shape(cfg: FeatureConfig) -> tuple[int, np.dtype]:
    """(dimension, dtype) of the descriptors that ``cfg`` produces."""
    if cfg.kind == "sift":
        return 128, np.dtype(np.float32)
    if cfg.kind == "orb":
        return 32, np.dtype(np.uint8)
    return 8 * cfg.paper_descriptor_scales, np.dtype(np.float32)


def empty_features(cfg: FeatureConfig, image_size: tuple[int, int] = (0, 0)) -> Features:
    """Features with no point, of the right descriptor shape."""
    d, dtype = descriptor_shape(cfg)
    z = np.zeros(0, np.float32)
    return Features(
        np.zeros((0, 2), np.float32), np.zeros((0, d), dtype), z, z.copy(), z.copy(), cfg.kind,
        image_size,
    )  # fmt: skip


def extract(image: np.ndarray, cfg: FeatureConfig | None = None) -> Features:
    """Detect interest points and describe them; deterministic.

    A blank (constant) image gives an empty :class:`Features`, never an error.
    """
    cfg = cfg or FeatureConfig()
    grey = to_grey_u8(image)
    size = (int(grey.shape[1]), int(grey.shape[0]))
    if grey.size == 0 or int(grey.max()) == int(grey.min()):
        return empty_features(cfg, size)
    if cfg.kind == "sift":
        feats = _extract_sift(grey, cfg)
    elif cfg.kind == "orb":
        feats = _extract_orb(grey, cfg)
    else:
        feats = _extract_paper(grey, cfg)
    feats.image_size = size
    return feats


# --- OpenCV detectors ---------------------------------------------------------------------


def _keypoint_table(kps) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6) float64 table (response, u, v, size, angle°, octave) and the canonical order:
    strongest first, ties broken by position, size, angle (OpenCV's order can vary with
    threads)."""
    T = np.array([(k.response, *k.pt, k.size, k.angle, k.octave) for k in kps], np.float64)
    order = np.lexsort((T[:, 5], T[:, 4], T[:, 3], T[:, 2], T[:, 1], -T[:, 0]))
    return T, order


def _from_table(T: np.ndarray, desc: np.ndarray, kind: str) -> Features:
    return Features(
        keypoints_uv=T[:, 1:3].astype(np.float32),
        descriptors=desc,
        scales=T[:, 3].astype(np.float32),
        orientations=np.deg2rad(T[:, 4]).astype(np.float32),
        responses=T[:, 0].astype(np.float32),
        kind=kind,
    )


def _extract_sift(grey: np.ndarray, cfg: FeatureConfig) -> Features:
    # SIFT is told the budget: it keeps the max_features strongest (ties at the boundary
    # included) before describing, so the descriptors of the points dropped below are never
    # computed. The kept points and their descriptors are those of describing every point
    # and cutting after the canonical sort (each descriptor depends only on its keypoint).
    sift = cv2.SIFT_create(
        nfeatures=cfg.max_features,
        nOctaveLayers=cfg.sift_octave_layers,
        contrastThreshold=cfg.sift_contrast_threshold,
        edgeThreshold=cfg.sift_edge_threshold,
        sigma=cfg.sift_sigma,
    )
    # one pass over the pyramid (detect then compute would build it twice); keypoints are
    # then put in a canonical order, since OpenCV's order can vary with threads
    kps, desc = sift.detectAndCompute(grey, None)
    if desc is None or not kps:
        return empty_features(cfg)
    T, order = _keypoint_table(kps)
    order = order[: cfg.max_features]
    desc = desc[order].astype(np.float32)
    if cfg.root_sift:
        desc /= np.maximum(desc.sum(axis=1, keepdims=True), 1e-12)
        np.sqrt(desc, out=desc)
    else:
        desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
    return _from_table(T[order], desc, "sift")


def _extract_orb(grey: np.ndarray, cfg: FeatureConfig) -> Features:
    # ORB's own retention keeps the best per level; detect generously, then keep the best overall.
    orb = cv2.ORB_create(
        nfeatures=cfg.max_features * 2,
        scaleFactor=cfg.orb_scale_factor,
        nlevels=cfg.orb_levels,
        fastThreshold=cfg.orb_fast_threshold,
    )
    kps = orb.detect(grey, None)
    if not kps:
        return empty_features(cfg)
    _, order = _keypoint_table(kps)
    kps, desc = orb.compute(grey, [kps[i] for i in order[: cfg.max_features]])
    if desc is None or not kps:
        return empty_features(cfg)
    # compute() may drop points near the border and reorder them: sort again
    T, order = _keypoint_table(kps)
    return _from_table(T[order], np.ascontiguousarray(desc[order], np.uint8), "orb")


# --- the paper's detector and descriptor --------------------------------------------------

#: std of each signed-root invariant over Harris points of natural photographs (grey levels
#: in [0, 1]); see the module docstring and ``tests/test_features.py``.
_PAPER_COMPONENT_STD = np.array(
    [0.0414, 0.0515, 0.0927, 0.0432, 0.0447, 0.0398, 0.0383, 0.0444], np.float32
)
#: grey-level degree of each invariant, for the signed root
_PAPER_DEGREE = np.array([2, 3, 1, 2, 4, 4, 4, 4], np.float32)
#: the scale above which a jet is computed on a half-resolution image (speed)
_OCTAVE_SIGMA = 2.0


def _gauss_kernels(sigma: float) -> list[np.ndarray]:
    """1-D correlation kernels of G, G', G'', G''' normalised on polynomials."""
    r = max(1, int(np.ceil(4.0 * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    g /= g.sum()
    # correlation kernels: k_n(x) = (-1)^n g^(n)(x), rescaled so the n-th derivative of x^n/n!
    # is exactly 1 on the discrete grid
    k1 = x * g
    k1 /= np.sum(x * k1)
    k2 = (x**2 - sigma**2) * g
    k2 -= g * k2.sum()
    k2 /= np.sum(0.5 * x**2 * k2)
    k3 = (x**3 - 3 * sigma**2 * x) * g
    k3 -= k1 * np.sum(x * k3)
    k3 /= np.sum(x**3 / 6.0 * k3)
    return [k.astype(np.float32) for k in (g, k1, k2, k3)]


#: (order in x, order in y) of the 10 jet components, in the order of :func:`local_jet`
JET_ORDERS = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3)]


def local_jet(img: np.ndarray, sigma: float, normalise: bool = True) -> np.ndarray:
    """The local jet to third order of a float32 image at scale σ: (10, h, w).

    Components in :data:`JET_ORDERS` order (L, Lx, Ly, Lxx, Lxy, Lyy, Lxxx, Lxxy, Lxyy, Lyyy),
    x along u (columns), y along v (rows); multiplied by σ^order when ``normalise``.
    """
    ks = _gauss_kernels(sigma)
    rows = [cv2.filter2D(img, cv2.CV_32F, k.reshape(1, -1), borderType=cv2.BORDER_REFLECT)
            for k in ks]  # fmt: skip
    out = np.empty((10,) + img.shape, np.float32)
    for c, (ox, oy) in enumerate(JET_ORDERS):
        out[c] = cv2.filter2D(rows[ox], cv2.CV_32F, ks[oy].reshape(-1, 1),
                              borderType=cv2.BORDER_REFLECT)  # fmt: skip
        if normalise and ox + oy:
            out[c] *= sigma ** (ox + oy)
    return out


def jet_invariants(J: np.ndarray) -> np.ndarray:
    """The 8 rotation invariants (module docstring) from jets ``J`` of shape (10, ...)."""
    L, Lx, Ly, Lxx, Lxy, Lyy, Lxxx, Lxxy, Lxyy, Lyyy = J
    del L
    LiLi = Lx * Lx + Ly * Ly
    LiLijLj = Lx * Lx * Lxx + 2 * Lx * Ly * Lxy + Ly * Ly * Lyy
    Lii = Lxx + Lyy
    LijLji = Lxx * Lxx + 2 * Lxy * Lxy + Lyy * Lyy
    # third-order tensor contractions with the gradient
    # T(a,b,c) = Labc a b c summed; Ljkl Li Lk Ll with ε: use the gradient rotated by 90°
    gx, gy = Lx, Ly
    px, py = -Ly, Lx  # ε_ij L_i: the gradient turned by +90°
    # Ljkl p_j g_k g_l
    t_pgg = (
        Lxxx * px * gx * gx + Lxxy * (px * (2 * gx * gy) + py * gx * gx)
        + Lxyy * (px * gy * gy + py * (2 * gx * gy)) + Lyyy * py * gy * gy
    )  # fmt: skip
    # Ljkk p_j (LiLi): the Laplacian-gradient Ljkk = (Lxxx + Lxyy, Lxxy + Lyyy)
    lap_x, lap_y = Lxxx + Lxyy, Lxxy + Lyyy
    inv5 = t_pgg - (lap_x * px + lap_y * py) * LiLi
    inv6 = (lap_x * gx + lap_y * gy) * LiLi
    t_ggg = Lxxx * gx**3 + 3 * Lxxy * gx * gx * gy + 3 * Lxyy * gx * gy * gy + Lyyy * gy**3
    inv6 = inv6 - t_ggg
    inv7 = -t_pgg
    inv8 = t_ggg
    return np.stack([LiLi, LiLijLj, Lii, LijLji, inv5, inv6, inv7, inv8])


def _signed_root(v: np.ndarray) -> np.ndarray:
    deg = _PAPER_DEGREE.reshape((-1,) + (1,) * (v.ndim - 1))
    return np.sign(v) * np.abs(v) ** (1.0 / deg)


def _bilinear(A: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Sample (C, h, w) at float pixel positions: (C, N)."""
    h, w = A.shape[1:]
    u = np.clip(u, 0, w - 1.001)
    v = np.clip(v, 0, h - 1.001)
    u0, v0 = np.floor(u).astype(np.intp), np.floor(v).astype(np.intp)
    fu, fv = (u - u0).astype(np.float32), (v - v0).astype(np.float32)
    a = A[:, v0, u0] * (1 - fu) + A[:, v0, u0 + 1] * fu
    b = A[:, v0 + 1, u0] * (1 - fu) + A[:, v0 + 1, u0 + 1] * fu
    return a * (1 - fv) + b * fv


class _Pyramid:
    """Half-resolution copies of the image, so that large scales stay cheap."""

    def __init__(self, img: np.ndarray):
        self.levels = [img]

    def level(self, o: int) -> np.ndarray:
        while len(self.levels) <= o:
            prev = self.levels[-1]
            h, w = prev.shape
            self.levels.append(
                cv2.resize(prev, (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)
            )
        return self.levels[o]


def _octave(sigma: float) -> int:
    return (
        max(0, int(np.floor(np.log2(sigma / _OCTAVE_SIGMA))) + 1) if sigma >= _OCTAVE_SIGMA else 0
    )


def _extract_paper(grey: np.ndarray, cfg: FeatureConfig) -> Features:
    img = grey.astype(np.float32) * (1.0 / 255.0)
    pyr = _Pyramid(img)
    n_det, n_desc = cfg.paper_detection_scales, cfg.paper_descriptor_scales
    sigmas = [cfg.paper_sigma * cfg.paper_scale_step**j for j in range(n_det + n_desc - 1)]
    jets: dict[int, tuple[np.ndarray, int]] = {}

    def jet(j: int) -> tuple[np.ndarray, int]:
        if j not in jets:
            o = _octave(sigmas[j])
            jets[j] = (local_jet(pyr.level(o), sigmas[j] / 2**o), o)
        return jets[j]

    cands = []  # (response, level, u, v)
    for lvl in range(n_det):
        J, o = jet(lvl)
        s = sigmas[lvl] / 2**o
        Lx, Ly = J[1], J[2]
        si = cfg.paper_integration_ratio * s
        ksz = 2 * int(np.ceil(3 * si)) + 1
        Mxx = cv2.GaussianBlur(Lx * Lx, (ksz, ksz), si, borderType=cv2.BORDER_REFLECT)
        Mxy = cv2.GaussianBlur(Lx * Ly, (ksz, ksz), si, borderType=cv2.BORDER_REFLECT)
        Myy = cv2.GaussianBlur(Ly * Ly, (ksz, ksz), si, borderType=cv2.BORDER_REFLECT)
        R = Mxx * Myy - Mxy * Mxy - cfg.paper_harris_k * (Mxx + Myy) ** 2
        nms = 2 * max(1, int(round(s))) + 1
        peak = (cv2.dilate(R, np.ones((nms, nms), np.uint8)) <= R) & (R > 0)
        # the descriptor's largest scale must fit inside the image
        border = int(np.ceil(3.0 * sigmas[lvl + n_desc - 1] / 2**o))
        hh, ww = R.shape
        if 2 * border + 2 >= min(hh, ww):
            continue
        peak[:border], peak[hh - border :] = False, False
        peak[:, :border], peak[:, ww - border :] = False, False
        vv, uu = np.nonzero(peak)
        if vv.size == 0:
            continue
        r0 = R[vv, uu]
        # sub-pixel peak by a separable quadratic fit
        rl, rr = R[vv, uu - 1], R[vv, uu + 1]
        ru, rd = R[vv - 1, uu], R[vv + 1, uu]
        cu, cv_ = rl - 2 * r0 + rr, ru - 2 * r0 + rd
        with np.errstate(divide="ignore", invalid="ignore"):
            du = np.where(cu < 0, 0.5 * (rl - rr) / cu, 0.0)
            dv = np.where(cv_ < 0, 0.5 * (ru - rd) / cv_, 0.0)
        du, dv = np.clip(du, -0.5, 0.5), np.clip(dv, -0.5, 0.5)
        f = 2.0**o
        u = (uu + du + 0.5) * f - 0.5
        v = (vv + dv + 0.5) * f - 0.5
        cands.append(
            np.stack([r0.astype(np.float64), np.full(r0.shape, lvl, np.float64), u, v], axis=1)
        )
    if not cands:
        return empty_features(cfg)
    C = np.concatenate(cands)
    C = C[C[:, 0] > cfg.paper_quality_level * C[:, 0].max()]
    order = np.lexsort((C[:, 2], C[:, 3], C[:, 1], -C[:, 0]))[: cfg.max_features]
    C = C[order]
    n = C.shape[0]
    levels = C[:, 1].astype(int)
    desc = np.zeros((n, 8 * n_desc), np.float32)
    ori = np.zeros(n, np.float32)
    for lvl in np.unique(levels):
        sel = np.nonzero(levels == lvl)[0]
        for m in range(n_desc):
            J, o = jet(lvl + m)
            f = 2.0**o
            S = _bilinear(J, (C[sel, 2] + 0.5) / f - 0.5, (C[sel, 3] + 0.5) / f - 0.5)
            comp = _signed_root(jet_invariants(S)) / _PAPER_COMPONENT_STD[:, None]
            desc[sel, 8 * m : 8 * m + 8] = comp.T
            if m == 0:
                ori[sel] = np.arctan2(S[2], S[1])
    desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
    return Features(
        keypoints_uv=C[:, 2:4].astype(np.float32),
        descriptors=desc,
        scales=np.asarray(sigmas, np.float32)[levels],
        orientations=ori,
        responses=C[:, 0].astype(np.float32),
        kind="paper",
    )


# --- features.h5 --------------------------------------------------------------------------

FEATURES_SCHEMA = "vismem.features"


def write_features(f, names: list[str], feats: dict[str, Features], cfg: FeatureConfig) -> None:
    """Write the features of every image into the open ``vismem.features`` artefact ``f``."""
    images = begin_features(f, names, cfg)
    for name in names:
        write_image_features(images, name, feats[name], cfg)


def begin_features(f, names: list[str], cfg: FeatureConfig):
    """The header of a ``vismem.features`` artefact; returns the group that
    :func:`write_image_features` fills image by image (so that a base's features need not
    all be in memory at once)."""
    from vismem.artefacts import write_str_list

    d, dtype = descriptor_shape(cfg)
    f.attrs["kind"] = cfg.kind
    f.attrs["descriptor_dim"] = d
    f.attrs["descriptor_dtype"] = str(dtype)
    write_str_list(f, "names", names)
    return f.create_group("images")


def write_image_features(images, name: str, ft: Features, cfg: FeatureConfig) -> None:
    _, dtype = descriptor_shape(cfg)
    g = images.create_group(name)
    g.attrs["width"], g.attrs["height"] = int(ft.image_size[0]), int(ft.image_size[1])
    g.create_dataset("keypoints_uv", data=ft.keypoints_uv.astype(np.float32))
    g.create_dataset("descriptors", data=ft.descriptors.astype(dtype))
    g.create_dataset("scales", data=ft.scales.astype(np.float32))
    g.create_dataset("orientations", data=ft.orientations.astype(np.float32))
    g.create_dataset("responses", data=ft.responses.astype(np.float32))


def _read_image_features(f, name: str) -> Features:
    g = f["images"][name]
    return Features(
        keypoints_uv=g["keypoints_uv"][()],
        descriptors=g["descriptors"][()],
        scales=g["scales"][()],
        orientations=g["orientations"][()],
        responses=g["responses"][()],
        kind=str(f.attrs["kind"]),
        image_size=(int(g.attrs["width"]), int(g.attrs["height"])),
    )


def _stored_config(f) -> FeatureConfig:
    import yaml

    from vismem.options import from_mapping

    plain = yaml.safe_load(str(f.attrs["config_yaml"]) or "{}") or {}
    return from_mapping(FeatureConfig, plain.get("features", {}), "features")


def read_features(path) -> tuple[list[str], dict[str, Features], FeatureConfig]:
    """Names, per-image :class:`Features` and the :class:`FeatureConfig` of ``features.h5``."""
    from vismem.artefacts import open_artefact, read_str_list

    with open_artefact(path, FEATURES_SCHEMA) as f:
        names = read_str_list(f, "names")
        cfg = _stored_config(f)
        feats = {name: _read_image_features(f, name) for name in names}
    return names, feats, cfg


class FeatureReader:
    """``features.h5`` read image by image, for bases whose features do not all fit in
    memory: the ``cache`` images read last are kept. Use as a context manager (or
    :meth:`close`)."""

    def __init__(self, path, cache: int = 64):
        import collections

        from vismem.artefacts import open_artefact, read_str_list

        self.path = path
        self._f = open_artefact(path, FEATURES_SCHEMA)
        self.names = read_str_list(self._f, "names")
        self.cfg = _stored_config(self._f)
        self._cache: collections.OrderedDict[str, Features] = collections.OrderedDict()
        self._size = cache

    def __getitem__(self, name: str) -> Features:
        ft = self._cache.get(name)
        if ft is None:
            ft = _read_image_features(self._f, name)
            self._cache[name] = ft
            if len(self._cache) > self._size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(name)
        return ft

    def count(self, name: str) -> int:
        """Number of interest points of ``name`` (nothing read but the shape)."""
        return int(self._f["images"][name]["descriptors"].shape[0])

    def descriptors(self, name: str, m: int | None = None) -> np.ndarray:
        """The ``m`` strongest descriptors of ``name`` (all when None), read alone."""
        d = self._f["images"][name]["descriptors"]
        return d[()] if m is None else d[:m]

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        f, self._f = self._f, None
        if f is not None:  # closes it; a read error of a damaged file names the file
            return f.__exit__(*exc)
        return False
