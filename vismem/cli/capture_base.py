"""Make the image base (base.h5): render the simulated scene's base views from --config, or
read a folder of real photographs with --images."""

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
    SkipBadOpt,
    VerboseOpt,
    WorkspaceOpt,
    execute,
)


def command(
    workspace: WorkspaceOpt,
    config: ConfigOpt = None,
    images: Annotated[
        Path | None,
        typer.Option(
            "--images",
            help="Folder of real images (png, jpg, tif, bmp, webp; colour, grey or 16-bit), "
            "sorted by name; names are file stems. Without it, the config's scene is rendered.",
            file_okay=False,
        ),
    ] = None,
    intrinsics: IntrinsicsOpt = None,
    fov_deg: FovOpt = None,
    skip_bad: SkipBadOpt = False,
    overwrite: OverwriteOpt = False,
    json_out: JsonOpt = False,
    verbose: VerboseOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
) -> None:
    def work() -> dict:
        from vismem.config import load_config
        from vismem.errors import BadInput
        from vismem.stages import capture_base

        if images is not None:
            if config is not None:
                raise BadInput("--images and --config are exclusive: give one source of images.")
            out = capture_base.run_folder(
                workspace,
                images,
                intrinsics=intrinsics,
                fov_deg=fov_deg,
                skip_bad=skip_bad,
                overwrite=overwrite,
            )
        else:
            if intrinsics is not None or fov_deg is not None or skip_bad:
                raise BadInput("--intrinsics, --fov-deg and --skip-bad go with --images DIR.")
            out = capture_base.run_simulated(load_config(config), workspace, overwrite=overwrite)
        return capture_base.summary(out)

    execute(work, json_out=json_out, verbose=verbose, quiet=quiet, debug=debug, result_key="base")
