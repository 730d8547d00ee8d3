"""Stage ``servo-sim`` (paper §III, §IV): close the loop on rendered images.

The camera starts where ψ0 was taken and is servoed along the image path by the
chosen method — the paper's visibility potential (``potential``) or a baseline
(``ibvs-sequential``, ``ibvs-switching``) — on a simulated UR5 or a free-flying
camera. The controller sees only the rendered images, the path artefact, the
intrinsics and its config; the simulator's ground truth (the start pose, the
desired pose) places the robot and scores the run, nothing else.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from vismem.artefacts import check_inputs, check_writable, write_artefact
from vismem.config import Config, config_from_yaml
from vismem.errors import BadInput
from vismem.lock import claim, locks_workspace
from vismem.log import logger
from vismem.progress import bar
from vismem.workspace import Workspace

METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
#: method → config section of its controller
METHOD_SECTIONS = {
    "potential": "servo",
    "ibvs-sequential": "ibvs_sequential",
    "ibvs-switching": "ibvs_switching",
}


def make_controller(method: str, config: Config, path, K: np.ndarray, robot=None):
    """The controller of ``method``, configured from its section of ``config``.

    The baselines share the potential's front end (tracking, homographies, the
    visibility rule) and its final 2.5D law, so they also read the ``servo`` section.
    ``robot`` (optional) is the robot the commands go to: a unicycle's Jacobian J_r makes
    every law command its wheels, and its final law is the posture law (docs/mobile.md).
    """
    J_r = getattr(robot, "J_r", None)
    if method == "potential":
        from vismem.servo.controller import PotentialController

        ctrl = PotentialController(path, K, config.servo, J_r, dt_s=config.loop.dt_s)
    else:
        from vismem.servo.baselines import make_baseline
        from vismem.servo.speed_profile import method_options

        section = method_options(method, getattr(config, METHOD_SECTIONS[method]), config.loop)
        ctrl = make_baseline(method, path, K, section, config.servo, config.loop.dt_s, J_r)
    if getattr(robot, "kind", "") == "unicycle":
        from vismem.servo.posture_law import PostureFinalLaw

        parts = ctrl.parts
        ctrl.set_final_law(
            PostureFinalLaw(
                config.servo.final,
                parts.points.n_final_eff,
                parts.dt_s,
                config.servo.posture,
                robot.b_T_c,
                config.servo.plane_distance_m,
                parts.J_s,
            )  # fmt: skip
        )
    return ctrl


def _methods(method: str) -> list[str]:
    if method == "all":
        return list(METHODS)
    if method not in METHODS:
        raise BadInput(f"--method {method!r}: expected one of {', '.join(METHODS)} or all.")
    return [method]


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


@locks_workspace(shared=True)
def run(
    config: Config,
    workspace: Path,
    *,
    task: str | None = None,
    method: str = "potential",
    robot: str | None = None,
    max_steps: int | None = None,
    overwrite: bool = False,
) -> list[Path]:
    """Servo every requested method on ``paths/<task>.h5``; returns the run artefacts written."""
    from vismem.base import read_scene_yaml
    from vismem.path_io import read_path
    from vismem.run_io import write_run
    from vismem.servo.loop import run_closed_loop
    from vismem.sim.render import Renderer
    from vismem.sim.robot import make_robot
    from vismem.sim.scene import Scene

    ws = Workspace(workspace)
    task = task or config.task.name
    methods = _methods(method)
    if robot is not None:
        config = config.replace("robot", dataclasses.replace(config.robot, kind=robot))
    if max_steps is not None:
        config = config.replace("loop", dataclasses.replace(config.loop, max_steps=max_steps))
    outs = [ws.run(task, m) for m in methods]
    for out in outs:
        check_writable(out, overwrite)
        claim(ws.root, out)
    check_inputs(ws.path(task), "vismem.path", {"base": ws.base})
    path, gt, _attrs = read_path(ws.path(task))
    if gt is None:
        raise BadInput(
            f"{ws.path(task)} was planned from real images: servo-sim needs a simulated task "
            "(plan-path --config with a task) so the camera can be placed and rendered."
        )
    world = config_from_yaml(read_scene_yaml(ws.base))
    config.check_same_world(world, ws.base)
    renderer = Renderer(Scene.from_config(world.scene), world.camera)
    K = world.camera.K
    written = []
    for m, out in zip(methods, outs, strict=True):
        robot_model = make_robot(config.robot)
        start = robot_model.reset(gt[0])
        if not start.ok:
            raise BadInput(
                f"robot {config.robot.kind}: the task's initial camera pose is not reachable "
                f"({start.reason}); move the task or the robot's base (robot.base_xyz)."
            )
        controller = make_controller(m, config, path, K, robot_model)
        pbar = bar(f"servo {m}", total=config.loop.max_steps)

        def tick(k, step_out, pbar=pbar):
            pbar.update(1)
            if k % 25 == 0:
                pbar.set_postfix(phase=step_out.phase, i_star=step_out.i_star)

        try:
            result = run_closed_loop(
                path,
                config.servo,
                robot_model,
                renderer,
                config.loop,
                w_T_c_desired=gt[-1],
                rng=np.random.default_rng(config.loop.seed),
                controller=controller,
                progress=tick,
            )
        finally:
            pbar.close()
        record = result.to_record()
        record.extra.update({"task": task, "controller_section": METHOD_SECTIONS[m]})
        sections = list(dict.fromkeys(["servo", METHOD_SECTIONS[m], "loop", "robot"]))
        with write_artefact(
            out,
            "vismem.run",
            config_yaml=config.to_yaml(sections),
            inputs={"path": ws.path(task), "base": ws.base},
            overwrite=overwrite,
        ) as f:
            write_run(f, record)
        s = record.summary
        logger.info(
            "%s on %s: %s (%s) after %d steps, final error %.3f mm / %.3f deg",
            m, config.robot.kind, "converged" if s["converged"] else "NOT converged",
            s["reason"], s["steps"], s["final_error_mm"], s["final_error_deg"],
        )  # fmt: skip
        written.append(out)
    return written


def summary(task: str, outs: list[Path]) -> dict:
    """The ``--json`` summary of the runs written."""
    from vismem.run_io import SUMMARY_KEYS, read_run

    runs = []
    for out in outs:
        rec = read_run(out)
        runs.append({k: _json_safe(rec.summary.get(k)) for k in SUMMARY_KEYS})
        runs[-1]["run"] = str(out)
    return {"stage": "servo-sim", "task": task, "runs": runs}
