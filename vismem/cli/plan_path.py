"""Extract the image path between an initial and a desired image (paths/<task>.h5): real
images with --initial/--desired, or the config's simulated task rendered in the base's world."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vismem.cli.common import Common, stage_command


@stage_command(takes=("config", "intrinsics", "fov_deg"), result_key="artefact")
def command(
    common: Common,
    initial: Annotated[
        Path | None,
        typer.Option(
            "--initial", help="Initial image file (ψ0), a view from the start pose.", dir_okay=False
        ),
    ] = None,  # fmt: skip
    desired: Annotated[
        Path | None,
        typer.Option(
            "--desired", help="Desired image file (ψN), the view to reach.", dir_okay=False
        ),
    ] = None,  # fmt: skip
    task: Annotated[
        str | None,
        typer.Option("--task", help="Task name (default: the config's task.name, or 'task')."),
    ] = None,
    rotate_image: Annotated[
        list[str] | None,
        typer.Option(
            "--rotate-image",
            help="INDEX:DEGREES — replace path image INDEX (1 … N-1) by its in-plane rotation "
            "(experiment B); repeatable. Overrides plan.rotate_images.",
        ),
    ] = None,
) -> dict:
    import dataclasses

    from vismem.config import load_config
    from vismem.stages import plan_path

    cfg = load_config(common.config)
    if rotate_image:
        plan = dataclasses.replace(cfg.plan, rotate_images=tuple(rotate_image))
        plan.validate("--rotate-image")
        cfg = cfg.replace("plan", plan)
    out = plan_path.run(
        cfg,
        common.workspace,
        initial=initial,
        desired=desired,
        intrinsics=common.intrinsics,
        fov_deg=common.fov_deg,
        task=task,
        overwrite=common.overwrite,
    )
    return plan_path.summary(out)
