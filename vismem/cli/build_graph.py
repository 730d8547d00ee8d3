"""Build the image graph (features.h5, graph.h5): interest points of every base image, robust
matching of the candidate pairs (descriptors, ratio test, robust homography) and an edge for
each pair that passes the edge rule, weighted by 1 / inliers. With --images DIR and no base in
the workspace yet, the folder is first ingested as `capture-base --images` does."""

from __future__ import annotations

from dataclasses import replace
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
            help="Folder of real images to ingest first (as capture-base --images) when the "
            "workspace has no base.h5 yet.",
            file_okay=False,
        ),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            "-j",
            help="Processes for extraction and matching (config graph.jobs).",
            min=1,
        ),
    ] = None,
    pairs: Annotated[
        str | None,
        typer.Option(
            "--pairs",
            help="Candidate pairs: exhaustive, retrieval (top-k retrieved images per image), "
            "sequential (a window over the names) or auto (config graph.pairs).",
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
        import time

        from vismem.config import load_config
        from vismem.errors import BadInput
        from vismem.stages import build_graph

        t0 = time.perf_counter()
        if images is None and (intrinsics is not None or fov_deg is not None or skip_bad):
            raise BadInput("--intrinsics, --fov-deg and --skip-bad go with --images DIR.")
        cfg = load_config(config)
        g = cfg.graph
        if jobs is not None:
            g = replace(g, jobs=jobs)
        if pairs is not None:
            modes = ("auto", "exhaustive", "retrieval", "sequential")
            if pairs not in modes:
                raise BadInput(f"--pairs {pairs}: expected one of {', '.join(modes)}.")
            g = replace(g, pairs=pairs)
        cfg = cfg.replace("graph", g)
        out = build_graph.run(
            cfg,
            workspace,
            images_dir=images,
            intrinsics=intrinsics,
            fov_deg=fov_deg,
            skip_bad=skip_bad,
            overwrite=overwrite,
        )
        return build_graph.summary(out, time.perf_counter() - t0)

    execute(work, json_out=json_out, verbose=verbose, quiet=quiet, debug=debug, result_key="graph")
