"""Write the report (report/index.html, figures beside it): the paper's Fig. 3-8 regenerated
from this workspace's artefacts, the methods compared, and what was run (with --study,
experiment A over the batches too). Prints its path."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vismem.cli.common import Common, stage_command


@stage_command(result_key="report")
def command(
    common: Common,
    task: Annotated[
        str | None,
        typer.Option(
            "--task",
            help="Task to report (paths/<task>.h5, runs/<task>/); default: the workspace's "
            "only unrotated task, or the first by name.",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Report folder (default WS/report); replaced as a whole, atomically.",
            file_okay=False,
        ),
    ] = None,
    rotated_task: Annotated[
        str | None,
        typer.Option(
            "--rotated-task",
            help="Experiment B's task for Fig. 8; default: <task>-rotated, else a task whose "
            "path has rotated images and the same image names.",
        ),
    ] = None,
    study: Annotated[
        Path | None,
        typer.Option(
            "--study",
            help="The CSV of experiment A's study (make compare writes docs/EXPERIMENT-A.csv): "
            "adds the section 'Experiment A over the batches', its paired ratios and threshold "
            "sweeps computed from it by the analysis make compare uses.",
            dir_okay=False,
        ),
    ] = None,
) -> dict:
    from vismem.stages import report

    index = report.run(
        common.workspace,
        task,
        out,
        rotated_task=rotated_task,
        study=study,
        overwrite=common.overwrite,
    )
    return report.summary(index)
