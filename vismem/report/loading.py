"""What the report reads: the workspace's tasks, their paths and runs, and the potential's
parameters a run was made with.

Experiment B's task (Fig. 8) is, unless ``rotated_task`` is given: the task
``<task>-rotated`` if it exists, else the only task in ``paths/`` whose
``rotations`` attribute is non-empty and whose path has the same image names as
``<task>``, else (if several) the first of them by name. If ``<task>`` is itself
the rotated one, its unrotated partner is found by the same rules reversed.
"""

from __future__ import annotations

import contextlib
import shlex
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from vismem.artefacts import check_inputs, open_artefact, read_attrs
from vismem.errors import ArtefactError
from vismem.log import logger
from vismem.path import ImagePath
from vismem.path_io import read_path
from vismem.run_io import RunRecord, read_run
from vismem.workspace import Workspace

#: methods in display order; the first is the proposed one the others are compared to
METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
PROPOSED = "potential"
#: paper-faithful defaults of the potential, used when the run does not store them
DEFAULT_K = 0.05
DEFAULT_T = 0.5
DEFAULT_MARGIN_PX = 40.0


@dataclass
class TaskData:
    """One task's path and runs, as read from the workspace."""

    name: str
    file: Path
    path: ImagePath
    gt: np.ndarray | None
    attrs: dict
    fig5: dict[str, np.ndarray]
    runs: dict[str, RunRecord] = field(default_factory=dict)
    run_files: dict[str, Path] = field(default_factory=dict)

    @property
    def rotations(self) -> dict:
        return dict(self.attrs.get("rotations") or {})


def list_tasks(ws: Workspace) -> list[str]:
    """Names of the tasks with a path in ``paths/``."""
    folder = ws.root / "paths"
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.h5") if not p.name.startswith("."))


def _path_attrs(file: Path) -> dict:
    """Root attributes of a path artefact (JSON values decoded), without reading the images."""
    with open_artefact(file, "vismem.path") as f:
        out = read_attrs(f)
        out["_names"] = (
            [v.decode() if isinstance(v, bytes) else str(v) for v in f["names"][()]]
            if "names" in f
            else []
        )
        return out


def ws_arg(ws: Workspace) -> str:
    return shlex.quote(str(ws.root))


def resolve_task(ws: Workspace, task: str | None) -> str:
    """The task to report: ``task``, or the workspace's only unrotated task (first by name)."""
    tasks = list_tasks(ws)
    if task is not None:
        if not ws.path(task).exists():
            known = f" Tasks in this workspace: {', '.join(tasks)}." if tasks else ""
            raise ArtefactError(
                f"{ws.path(task)} does not exist: there is no path for task {task!r}.{known} "
                f"Make it with `vismem plan-path -w {ws_arg(ws)} --config CONFIG --task {task}`."
            )
        return task
    if not tasks:
        raise ArtefactError(
            f"{ws.root / 'paths'} holds no path (paths/<task>.h5). Make one with "
            f"`vismem plan-path -w {ws_arg(ws)} --config CONFIG`, then "
            f"`vismem servo-sim -w {ws_arg(ws)} --config CONFIG`."
        )
    plain = [t for t in tasks if not _path_attrs(ws.path(t)).get("rotations")]
    with_runs = [t for t in (plain or tasks) if (ws.root / "runs" / t).is_dir()]
    chosen = (with_runs or plain or tasks)[0]
    if len(tasks) > 1:
        logger.info(
            "reporting task %s (others: %s; pick one with --task)",
            chosen,
            ", ".join(t for t in tasks if t != chosen),
        )
    return chosen


def find_partner(
    ws: Workspace, task: str, rotated_task: str | None = None
) -> tuple[str, str] | None:
    """(unrotated, rotated) task names for Fig. 8, by the rule in the module docstring."""
    attrs = {t: _path_attrs(ws.path(t)) for t in list_tasks(ws)}
    if rotated_task is not None:
        if rotated_task not in attrs:
            raise ArtefactError(
                f"{ws.path(rotated_task)} does not exist (--rotated-task {rotated_task}). Make it "
                f"with `vismem plan-path -w {ws_arg(ws)} --config CONFIG --task {rotated_task} "
                "--rotate-image 1:180 --rotate-image 5:180`."
            )
        return task, rotated_task
    me = attrs.get(task, {})
    if me.get("rotations"):  # the reported task is experiment B's: find the plain one
        base_name = task.removesuffix("-rotated")
        if base_name != task and base_name in attrs and not attrs[base_name].get("rotations"):
            return base_name, task
        same = [
            t for t, a in attrs.items() if not a.get("rotations") and a["_names"] == me["_names"]
        ]
        return (same[0], task) if same else None
    if f"{task}-rotated" in attrs:
        return task, f"{task}-rotated"
    same = [
        t
        for t, a in attrs.items()
        if t != task and a.get("rotations") and a["_names"] == me.get("_names")
    ]
    return (task, same[0]) if same else None


def _read_fig5(file: Path, path: ImagePath) -> dict[str, np.ndarray]:
    with open_artefact(file, "vismem.path") as f:
        if "fig5" in f:
            return {k: f["fig5"][k][()] for k in f["fig5"]}
    from vismem.path_io import fig5_data

    return fig5_data(path)


def load_task(ws: Workspace, task: str, *, require_proposed: bool = True) -> TaskData:
    """Read ``paths/<task>.h5`` and every ``runs/<task>/<method>.h5`` that exists."""
    file = ws.path(task)
    path, gt, attrs = read_path(file)
    data = TaskData(task, file, path, gt, attrs, _read_fig5(file, path))
    for m in METHODS:
        rf = ws.run(task, m)
        if rf.exists():
            check_inputs(rf, "vismem.run", {"path": file})
            data.runs[m] = read_run(rf)
            data.run_files[m] = rf
    folder = ws.root / "runs" / task
    if folder.is_dir():  # methods beyond the three known ones are shown too
        for rf in sorted(folder.glob("*.h5")):
            if rf.stem not in data.runs and not rf.name.startswith("."):
                check_inputs(rf, "vismem.run", {"path": file})
                data.runs[rf.stem] = read_run(rf)
                data.run_files[rf.stem] = rf
    if require_proposed and PROPOSED not in data.runs:
        raise ArtefactError(
            f"{ws.run(task, PROPOSED)} does not exist: the report needs the proposed method's "
            f"run. Make it with `vismem servo-sim -w {ws_arg(ws)} --config CONFIG --task {task} "
            f"--method {PROPOSED}` (or --method all for the baselines too)."
        )
    return data


def plain_and_rotated(td: TaskData, partner: TaskData) -> tuple[TaskData, TaskData]:
    """Experiment B's two tasks, the one without rotated images first."""
    return (td, partner) if not td.rotations else (partner, td)


def load_base(ws: Workspace):
    """The workspace's image base (for the scene and the animation's frames), or None."""
    if not ws.base.exists():
        logger.warning(
            "%s not found: the 3D plot has no scene and the animation no images", ws.base
        )
        return None
    from vismem.base import read_base

    return read_base(ws.base)


# ---------------------------------------------------------------- the run's parameters
def _stored_config(run: RunRecord) -> dict:
    """The config the run stored (its YAML), or {} when it has none or it does not parse."""
    cfg = {}
    with contextlib.suppress(yaml.YAMLError, AttributeError):
        cfg = yaml.safe_load(run.extra.get("config_yaml") or "") or {}
    return cfg if isinstance(cfg, dict) else {}


def servo_params(run: RunRecord, size: tuple[int, int]) -> tuple[float, float, tuple, str]:
    """(k, t, C_free = (u_m, u_M, v_m, v_M), where they came from) for Fig. 3 and the animation.

    Looked up in the run's attributes (``C_free``, ``potential_k``, ``potential_t``), then in
    the ``servo`` section of its stored config or its parts' subsections (``k``, ``t``,
    ``C_free`` or a margin key such as ``C_free_margin_px``), else the defaults k = 0.05,
    t = 0.5, margin 40 px.
    """
    w, h = size
    cfg = _stored_config(run)
    sections = [cfg.get(s) for s in ("servo", "potential", "control")]
    sections = [s for s in sections if isinstance(s, dict)] + servo_subsections(cfg)

    def lookup(keys, attr_keys=()):
        for key in attr_keys:
            if key in run.extra and run.extra[key] is not None:
                return run.extra[key], "the run's attributes"
        for sec in sections:
            for key in keys:
                if key in sec and sec[key] is not None:
                    return sec[key], "the run's config"
        return None, None

    k, src_k = lookup(("k", "potential_k", "k_potential"), ("potential_k",))
    t, src_t = lookup(("t", "potential_t", "t_potential"), ("potential_t",))
    C, src_c = lookup(("C_free", "C_free_px", "c_free_px", "free_area_px"), ("C_free", "C_free_px"))
    if C is None:
        margin, src_c = lookup(
            ("C_free_margin_px", "c_free_margin_px", "margin_px", "free_margin_px", "C_free_margin")
        )
        if margin is not None:
            m = (
                np.broadcast_to(np.asarray(margin, float).ravel(), (4,))
                if np.size(margin) in (1, 4)
                else np.repeat(np.asarray(margin, float).ravel()[:2], 2)
            )
            C = (m[0], w - 1 - m[1], m[2], h - 1 - m[3])
    used = [s for s in (src_k, src_t, src_c) if s]
    source = ", ".join(sorted(set(used))) if used else ""
    defaults = []
    if k is None:
        k, _ = DEFAULT_K, defaults.append(f"k = {DEFAULT_K}")
    if t is None:
        t, _ = DEFAULT_T, defaults.append(f"t = {DEFAULT_T}")
    if C is None:
        m = DEFAULT_MARGIN_PX
        C = (m, w - 1 - m, m, h - 1 - m)
        defaults.append(f"C_free margin {m:g} px")
    if defaults:
        source = (f"from {source}; " if source else "") + "defaults: " + ", ".join(defaults)
    else:
        source = f"from {source}"
    return float(k), float(t), tuple(float(c) for c in C), source


def servo_subsections(cfg: dict) -> list[dict]:
    """The parts' subsections of a stored ``servo`` section (perception, potential, final):
    where k, t, the C_free margins and N_M live since the servo config follows its parts."""
    servo = cfg.get("servo")
    if not isinstance(servo, dict):
        return []
    subs = (servo.get(k) for k in ("perception", "potential", "final"))
    return [s for s in subs if isinstance(s, dict)]


def lookup_int(run: RunRecord, keys) -> int | None:
    """The first integer under one of ``keys`` in the run's attributes, then in the ``servo``
    section (or its parts' subsections, or ``potential``) of its stored config; None if
    there is none."""
    cfg = _stored_config(run)
    for sec in (run.extra, cfg.get("servo"), cfg.get("potential"), *servo_subsections(cfg)):
        if isinstance(sec, dict):
            for key in keys:
                v = sec.get(key)
                if isinstance(v, int | np.integer) and not isinstance(v, bool):
                    return int(v)
    return None
