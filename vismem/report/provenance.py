"""What was run: one row per artefact (file, schema, creation, version, config hash and the
command that made it, rebuilt from the artefact when it stores none), and the environment
building the report."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import shlex
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np
import yaml

from vismem import __version__
from vismem.artefacts import open_artefact
from vismem.errors import ArtefactError
from vismem.report.loading import TaskData, ws_arg
from vismem.workspace import Workspace


def _attrs_of(file: Path, schema: str) -> dict:
    try:
        with open_artefact(file, schema) as f:
            return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
    except ArtefactError as e:
        return {"_error": str(e)}


def _stored_command(attrs: dict) -> str | None:
    for key in ("command", "cli", "argv"):
        v = attrs.get(key)
        if v is None or (isinstance(v, str) and not v):  # library callers store ""
            continue
        if isinstance(v, str) and v.startswith("["):
            with contextlib.suppress(json.JSONDecodeError):
                v = json.loads(v)
        if isinstance(v, list | tuple | np.ndarray):
            return shlex.join(str(x) for x in v)
        return str(v)
    return None


def provenance(ws: Workspace, tasks: list[TaskData]) -> list[dict]:
    """One row per artefact: file, schema, created, vismem version, config sha256, command."""
    # (file, schema, the stage that made it, its task and method where it has them)
    entries: list[tuple[Path, str, str, TaskData | None, str | None]] = [
        (file, schema, stage, None, None)
        for file, schema, stage in (
            (ws.base, "vismem.base", "capture-base"),
            (ws.features, "vismem.features", "build-graph"),
            (ws.graph, "vismem.graph", "build-graph"),
            (ws.index, "vismem.index", "index"),
        )
        if file.exists()
    ]
    for td in tasks:
        entries.append((td.file, "vismem.path", "plan-path", td, None))
        for m, rf in td.run_files.items():
            entries.append((rf, "vismem.run", "servo-sim", td, m))
    rows = []
    seen_graph_cmd = False
    for file, schema, stage, td, method in entries:
        attrs = _attrs_of(file, schema)
        cmd = _stored_command(attrs)
        reconstructed = cmd is None
        if cmd is None:
            if stage == "build-graph" and seen_graph_cmd:  # features.h5 and graph.h5: one run
                cmd = "(same command)"
            else:
                cmd = _rebuilt_command(stage, ws_arg(ws), attrs, td, method)
            seen_graph_cmd |= stage == "build-graph"
        rows.append(
            {
                "file": str(file.relative_to(ws.root))
                if file.is_relative_to(ws.root)
                else str(file),
                "schema": schema,
                "created": str(attrs.get("created", "")),
                "vismem_version": str(attrs.get("vismem_version", "")),
                "config_sha256": str(attrs.get("config_sha256", "")),
                "command": cmd,
                "reconstructed": reconstructed,
                "error": attrs.get("_error", ""),
            }
        )
    return rows


def _rebuilt_command(
    stage: str, W: str, attrs: dict, td: TaskData | None, method: str | None
) -> str:
    """The command that made an artefact which stores none, from what the artefact holds;
    CONFIG stands for the config file."""
    if stage == "capture-base":
        src = "--config CONFIG"
        with contextlib.suppress(yaml.YAMLError, AttributeError, TypeError):
            rec = yaml.safe_load(attrs.get("config_yaml") or "") or {}
            if isinstance(rec, dict) and rec.get("images_dir"):
                src = f"--images {shlex.quote(str(rec['images_dir']))}"
        return f"vismem capture-base -w {W} {src}"
    if stage in ("build-graph", "index"):
        return f"vismem {stage} -w {W} --config CONFIG"
    task = shlex.quote(td.name)
    if stage == "plan-path":
        cmd = f"vismem plan-path -w {W} --config CONFIG --task {task}"
        for i, a in sorted(td.rotations.items(), key=lambda kv: int(kv[0])):
            cmd += f" --rotate-image {i}:{float(a):g}"
        return cmd
    robot = td.runs[method].summary.get("robot") if method in td.runs else None
    return f"vismem servo-sim -w {W} --config CONFIG --task {task} --method {method}" + (
        f" --robot {robot}" if robot else ""
    )


def _version(*dists: str) -> str:
    for d in dists:
        with contextlib.suppress(metadata.PackageNotFoundError):
            return metadata.version(d)
    return "not installed"


def environment() -> dict:
    """Versions and machine of the environment building the report."""
    return {
        "vismem": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": _version("opencv-python-headless", "opencv-python", "opencv-contrib-python"),
        "pinocchio": _version("pin", "pinocchio", "cmeel-pinocchio"),
        "pybullet": _version("pybullet"),
        "matplotlib": _version("matplotlib"),
        "h5py": h5py.__version__,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or "unknown",
        "cpu_count": os.cpu_count(),
    }
