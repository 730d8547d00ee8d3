"""Build the image graph (features.h5, graph.h5): interest points of every base image, robust
matching of the candidate pairs (descriptors, ratio test, robust homography) and an edge for
each pair that passes the edge rule, weighted by 1 / inliers. With --images DIR and no base in
the workspace yet, the folder is first ingested as `capture-base --images` does."""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated

import typer

from vismem.cli.common import IMAGE_OPTIONS, Common, refuse_image_options, stage_command


@stage_command(takes=("config", *IMAGE_OPTIONS), result_key="graph")
def command(
    common: Common,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            "-j",
            help="Processes for extraction and matching (config graph.jobs).",
            min=1,
        ),
    ] = None,
    executor: Annotated[
        str | None,
        typer.Option(
            "--executor",
            help="Where extraction and matching run: local (this machine, --jobs processes) or "
            "dask (a dask.distributed cluster; config graph.executor).",
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="With --executor dask: the scheduler's address, tcp://HOST:PORT (without it, "
            "a cluster of --jobs processes is started on this machine for the run).",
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
) -> dict:
    import time

    from vismem.config import load_config
    from vismem.errors import BadInput
    from vismem.stages import build_graph

    t0 = time.perf_counter()
    refuse_image_options(common)
    cfg = load_config(common.config)
    g = cfg.graph
    if jobs is not None:
        g = replace(g, jobs=jobs)
    if executor is not None:
        if executor not in ("local", "dask"):
            raise BadInput(f"--executor {executor}: expected local or dask.")
        g = replace(g, executor=executor)
    if scheduler is not None:
        g = replace(g, scheduler=scheduler)
    if g.scheduler and g.executor != "dask":
        raise BadInput(
            f"--scheduler {g.scheduler} goes with --executor dask (the local executor runs on "
            "this machine)."
        )
    if pairs is not None:
        modes = ("auto", "exhaustive", "retrieval", "sequential")
        if pairs not in modes:
            raise BadInput(f"--pairs {pairs}: expected one of {', '.join(modes)}.")
        g = replace(g, pairs=pairs)
    cfg = cfg.replace("graph", g)
    out = build_graph.run(
        cfg,
        common.workspace,
        images_dir=common.images_dir,
        intrinsics=common.intrinsics,
        fov_deg=common.fov_deg,
        skip_bad=common.skip_bad,
        overwrite=common.overwrite,
    )
    return build_graph.summary(out, time.perf_counter() - t0)
