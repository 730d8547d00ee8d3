"""Fuzzing (hypothesis): whatever mapping reaches the config loader and whatever bytes reach
an artefact reader, the answer is a value or a clean VismemError, never another exception;
and homographies of random poses compose and decompose back to those poses."""

from __future__ import annotations

import contextlib
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vismem.config import SECTIONS, Config, section_class
from vismem.errors import VismemError
from vismem.geometry import decompose_homography, homography_from_pose, pose_inv, so3_exp
from vismem.yamlio import parse_yaml

FIELDS = sorted(
    {f.name for s in SECTIONS for f in dataclasses.fields(section_class(s))}
    | {"xyz", "yaw_deg", "name"}
)
scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.just(10**400)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=4), inner, max_size=4)
    ),
    max_leaves=12,
)
sections = st.dictionaries(
    st.sampled_from(list(SECTIONS)) | st.text(max_size=4) | st.integers(),
    st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=4) | st.integers(), values,
                    max_size=5) | values,
    max_size=4,
)  # fmt: skip


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sections)
def test_config_loader_gives_a_config_or_a_config_error(data):
    try:
        cfg = Config(data)
    except VismemError:
        return
    for name in SECTIONS:  # every resolved value is usable: finite numbers only
        for v in _numbers(dataclasses.asdict(getattr(cfg, name))):
            assert math.isfinite(v)


def _numbers(obj):
    if isinstance(obj, float):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            yield from _numbers(v)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=200))
def test_yaml_text_parses_or_is_a_config_error(text):
    with contextlib.suppress(VismemError):
        parse_yaml(text, "fuzz.yaml")


def _readers():
    from vismem.base import read_base, read_scene_yaml
    from vismem.features import read_features
    from vismem.path_io import read_path
    from vismem.run_io import read_run
    from vismem.stages.build_graph import read_graph
    from vismem.stages.index import open_index

    return [read_base, read_scene_yaml, read_features, read_graph, open_index, read_path, read_run]


READERS = _readers()


@pytest.mark.parametrize("reader", READERS, ids=[r.__name__ for r in READERS])
@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(data=st.binary(max_size=4096))
def test_artefact_readers_on_random_bytes(reader, data, tmp_path):
    path = tmp_path / "fuzz.h5"
    path.write_bytes(data)
    with pytest.raises(VismemError):
        reader(path)


@pytest.mark.parametrize("name", ["base.h5", "features.h5", "graph.h5", "index.h5"])
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(cut=st.floats(min_value=0.0, max_value=0.999))
def test_artefact_readers_on_truncated_artefacts(name, cut, paper_workspace, tmp_path):
    from vismem.base import read_base
    from vismem.features import read_features
    from vismem.stages.build_graph import read_graph
    from vismem.stages.index import open_index

    reader = {"base.h5": read_base, "features.h5": read_features, "graph.h5": read_graph,
              "index.h5": open_index}[name]  # fmt: skip
    data = (paper_workspace / name).read_bytes()
    path = tmp_path / name
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(VismemError):
        reader(path)


# --- homographies of random poses ------------------------------------------------------------

unit = st.floats(min_value=-1.0, max_value=1.0)


@st.composite
def poses(draw, max_angle=0.8, max_t=0.3):
    w = np.array([draw(unit), draw(unit), draw(unit)]) * max_angle / math.sqrt(3)
    t = np.array([draw(unit), draw(unit), draw(unit)]) * max_t
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = so3_exp(w), t
    return T


@st.composite
def planes(draw):
    tilt = np.array([draw(unit) * 0.4, draw(unit) * 0.4, 1.0])
    return tilt / np.linalg.norm(tilt), draw(st.floats(min_value=0.3, max_value=1.5))


@settings(max_examples=200, deadline=None)
@given(poses(), poses(), planes())
def test_homographies_compose_like_poses(a_T_b, b_T_c, plane):
    n_b, d_b = plane
    # the plane seen from c: n_c = c_R_b n_b, d_c = d_b - n_b · b_t_c (camera c in front)
    d_c = d_b - n_b @ b_T_c[:3, 3]
    if d_c < 0.1:
        return
    n_c = b_T_c[:3, :3].T @ n_b
    a_H_b = homography_from_pose(a_T_b, n_b, d_b)
    b_H_c = homography_from_pose(b_T_c, n_c, d_c)
    a_H_c = homography_from_pose(a_T_b @ b_T_c, n_c, d_c)
    np.testing.assert_allclose(a_H_b @ b_H_c, a_H_c, atol=1e-9)
    # and back: c_H_a is the inverse
    c_T_a = pose_inv(a_T_b @ b_T_c)
    n_a = (a_T_b @ b_T_c)[:3, :3] @ n_c
    d_a = d_c - n_c @ c_T_a[:3, 3]
    if d_a < 0.1:
        return
    np.testing.assert_allclose(np.linalg.inv(a_H_c), homography_from_pose(c_T_a, n_a, d_a),
                               atol=1e-7)  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(poses(), planes(), st.floats(min_value=0.2, max_value=5.0))
def test_decomposition_recovers_the_pose(a_T_b, plane, scale):
    n_b, d_b = plane
    t_over_d = a_T_b[:3, 3] / d_b
    if np.linalg.norm(t_over_d) < 0.05:  # a near pure rotation: the normal is unobservable
        return
    H = homography_from_pose(a_T_b, n_b, d_b)
    if np.linalg.det(H) < 0.2:  # det H = d_a / d_b: camera a on or behind the plane
        return
    H = H * scale  # any scale
    dec = decompose_homography(H, n_hint=n_b)
    np.testing.assert_allclose(dec.R, a_T_b[:3, :3], atol=1e-6)
    np.testing.assert_allclose(dec.t_over_d, t_over_d, atol=1e-6)
    np.testing.assert_allclose(dec.n, n_b, atol=1e-6)
