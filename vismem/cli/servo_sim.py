"""Servo the simulated camera along a planned image path (runs/<task>/<method>.h5): the
paper's visibility potential, or a baseline. Exit 1 when the proposed method did not converge."""

from __future__ import annotations

from typing import Annotated

import typer

from vismem.cli.common import Common, stage_command


@stage_command(takes=("config",))
def command(
    common: Common,
    task: Annotated[
        str | None, typer.Option("--task", help="Task name (default: the config's task.name).")
    ] = None,
    method: Annotated[
        str,
        typer.Option(
            "--method",
            help="potential (the paper's method), ibvs-sequential, ibvs-switching, or all.",
        ),
    ] = "potential",
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            help="ur5 (default), free (ideal free-flying camera) or unicycle (differential "
            "drive on the floor, docs/mobile.md); overrides robot.kind.",
        ),
    ] = None,
    max_steps: Annotated[
        int | None,
        typer.Option("--max-steps", help="Stop after this many control steps.", min=1),
    ] = None,
) -> dict:
    from vismem.config import load_config
    from vismem.errors import BadInput, TaskFailed
    from vismem.stages import servo_sim

    if robot is not None and robot not in ("ur5", "free", "unicycle"):
        raise BadInput(f"--robot {robot!r}: expected ur5, free or unicycle.")
    cfg = load_config(common.config)
    name = task or cfg.task.name
    outs = servo_sim.run(
        cfg, common.workspace, task=name, method=method, robot=robot, max_steps=max_steps,
        overwrite=common.overwrite,
    )  # fmt: skip
    result = servo_sim.summary(name, outs)
    failed = [r for r in result["runs"] if r["method"] == "potential" and not r["converged"]]
    if failed or (method != "all" and not result["runs"][0]["converged"]):
        run = (failed or result["runs"])[0]
        raise TaskFailed(
            f"{run['method']} did not converge on task {name!r}: {run['reason']} "
            f"(after {run['steps']} steps; the run is in {run['run']}).",
            result,
        )
    return result
