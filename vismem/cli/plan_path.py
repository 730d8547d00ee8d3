"""Extract the image path between an initial and a desired image (paths/<task>.h5): real
images with --initial/--desired, or the config's simulated task rendered in the base's world."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vismem.cli.common import (
    ConfigOpt,
    DebugOpt,
    FovOpt,
    IntrinsicsOpt,
    JsonOpt,
    OverwriteOpt,
    QuietOpt,
    VerboseOpt,
    WorkspaceOpt,
    execute,
)


def command(
    workspace: WorkspaceOpt,
    config: ConfigOpt = None,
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
    intrinsics: IntrinsicsOpt = None,
    fov_deg: FovOpt = None,
    overwrite: OverwriteOpt = False,
    json_out: JsonOpt = False,
    verbose: VerboseOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
) -> None:
    def work() -> dict:
        import dataclasses

        from vismem.config import load_config
        from vismem.stages import plan_path

        cfg = load_config(config)
        if rotate_image:
            plan = dataclasses.replace(cfg.plan, rotate_images=tuple(rotate_image))
            plan.validate("--rotate-image")
            cfg = cfg.replace("plan", plan)
        out = plan_path.run(
            cfg,
            workspace,
            initial=initial,
            desired=desired,
            intrinsics=intrinsics,
            fov_deg=fov_deg,
            task=task,
            overwrite=overwrite,
        )
        return plan_path.summary(out)

    execute(
        work, json_out=json_out, verbose=verbose, quiet=quiet, debug=debug, result_key="artefact"
    )
