"""Whole-pipeline workspaces for tests, built with the stage functions."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np

PAPER_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"


def build_workspace(root: Path, config, *, plan: bool = True) -> Path:
    """capture-base → build-graph → index (→ plan-path) of ``config`` into ``root``."""
    import dataclasses

    from vismem.stages import build_graph, capture_base, index, plan_path

    capture_base.run_simulated(config, root)
    config = config.replace("graph", dataclasses.replace(config.graph, jobs=2))
    build_graph.run(config, root)
    index.run(config, root)
    if plan:
        plan_path.run(config, root)
    return root


def small_config(**graph):
    """Twelve base views over the left column and the bottom-left corner of the U."""
    from vismem.config import load_config

    cfg = load_config(PAPER_CONFIG)
    cfg = cfg.replace("base", replace(cfg.base, x_range_m=(-0.26, -0.02), y_range_m=(-0.16, 0.0)))
    return cfg.replace("graph", replace(cfg.graph, **graph)) if graph else cfg


def artefact_content(path: Path) -> dict:
    """Every dataset and attribute of an HDF5 file, except what depends on the run: the
    creation time, the input files' hashes (they hold their own creation times) and the
    ``timing`` group."""
    out = {}
    with h5py.File(path) as f:
        for k, v in f.attrs.items():
            if k not in ("created", "inputs_sha256"):
                out[f"@{k}"] = v

        def visit(name, obj):
            if name.startswith("timing"):
                return
            for k, v in obj.attrs.items():
                out[f"{name}@{k}"] = v
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]

        f.visititems(visit)
    return out


def assert_same_content(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        va, vb = a[k], b[k]
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape, k
            if va.dtype == object:  # strings
                assert va.tolist() == vb.tolist(), k
            else:
                assert va.tobytes() == vb.tobytes(), k  # bit-identical, NaNs included
        else:
            assert va == vb, k
