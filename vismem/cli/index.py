"""Build the retrieval index (index.h5) from features.h5, or answer queries with --query: each
query descriptor votes for the images of its k nearest base descriptors (Euclidean; Hamming for
binary descriptors) and the images are ranked by votes, ties by name. Queries never change the
workspace."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vismem.cli.common import Common, stage_command


@stage_command(takes=("config",), result_key="index")
def command(
    common: Common,
    images: Annotated[
        list[Path] | None,
        typer.Argument(help="With --query: the query image files.", dir_okay=False),
    ] = None,
    query: Annotated[
        bool,
        typer.Option(
            "--query",
            help="Rank the base images for each query image given after it (read-only).",
        ),
    ] = False,
    top: Annotated[
        int, typer.Option("--top", help="With --query: how many ranked images to list.", min=1)
    ] = 5,
) -> dict:
    from vismem.errors import BadInput
    from vismem.stages import index as stage

    if query:
        if not images:
            raise BadInput("--query needs at least one image file after it.")
        if common.config is not None or common.overwrite:
            raise BadInput(
                "--query reads the index as built (its features and vote settings); "
                "--config and --overwrite go with building it."
            )
        results = stage.query(common.workspace, list(images), top=top)
        if not common.json_out:
            for q in results:
                ranked = ", ".join(f"{r['image']} ({r['votes']})" for r in q["results"])
                typer.echo(f"{q['query']}: {ranked or 'no vote'}")
            return {"stage": "index"}
        return {"stage": "index", "queries": results}
    if images:
        raise BadInput(
            f"unexpected argument {images[0]}: image files are queries; put --query before them."
        )
    from vismem.config import load_config

    out = stage.run(load_config(common.config), common.workspace, overwrite=common.overwrite)
    return stage.summary(out)
