"""What every vismem command shares: its options, logging, and error → exit-code mapping.

Exit codes: 0 success; 1 the task itself failed (:class:`TaskFailed`); 2 bad
input (:class:`BadInput`, usage errors); 3 an internal error (a bug: rerun with
``--debug`` for the traceback and report it).
"""

from __future__ import annotations

import json
import logging
import shlex
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from vismem import artefacts, progress
from vismem.errors import TaskFailed, VismemError
from vismem.log import logger

WorkspaceOpt = Annotated[
    Path,
    typer.Option(
        "--workspace", "-w", help="Workspace folder holding the artefacts (created if missing)."
    ),
]
ConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--config",
        "-c",
        help="YAML config file; keys it omits keep their defaults (README).",
        dir_okay=False,
    ),
]
OverwriteOpt = Annotated[
    bool, typer.Option("--overwrite", help="Replace this stage's existing output artefact.")
]
JsonOpt = Annotated[
    bool,
    typer.Option(
        "--json", help="Print exactly one JSON summary object on stdout; human output on stderr."
    ),
]
VerboseOpt = Annotated[bool, typer.Option("--verbose", "-v", help="Log debug messages.")]
QuietOpt = Annotated[
    bool, typer.Option("--quiet", "-q", help="Only warnings and errors; no progress bars.")
]
# The camera intrinsics of images read from files (capture-base, build-graph --images,
# plan-path --initial/--desired): one declaration so the three commands agree.
IntrinsicsOpt = Annotated[
    Path | None,
    typer.Option(
        "--intrinsics",
        help="YAML with fx, fy, cx, cy in pixels (optionally per image under 'images:').",
        dir_okay=False,
    ),
]
FovOpt = Annotated[
    float | None,
    typer.Option(
        "--fov-deg",
        help="Horizontal field of view for K without --intrinsics (default 60, warned).",
        min=1.0,
        max=179.0,
    ),
]
SkipBadOpt = Annotated[
    bool, typer.Option("--skip-bad", help="Skip (and list) images that fail to decode.")
]
DebugOpt = Annotated[
    bool, typer.Option("--debug", help="Show the Python traceback of an error (for bug reports).")
]


def _setup_logging(verbose: bool, quiet: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    logger.handlers[:] = [handler]
    logger.propagate = False
    logger.setLevel(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO)


def _paragraph(prefix: str, message: str) -> str:
    return textwrap.fill(
        f"{prefix}{message}", width=100, break_long_words=False, break_on_hyphens=False
    )


def execute(
    work: Callable[[], dict],
    *,
    json_out: bool,
    verbose: bool = False,
    quiet: bool = False,
    debug: bool = False,
    result_key: str | None = None,
) -> None:
    """Run a stage and turn its outcome into output and an exit code.

    ``work`` returns the stage's JSON summary. Under ``--json`` that summary is
    the only thing on stdout; otherwise the path under ``result_key`` is
    printed on stdout (so shell scripts can chain stages) and the rest of the
    summary is logged on stderr.
    """
    _setup_logging(verbose, quiet)
    artefacts.command_line = shlex.join(["vismem", *sys.argv[1:]])
    progress.set_enabled(not (json_out or quiet))
    try:
        summary = work()
    except VismemError as e:
        typer.echo(_paragraph("error: ", str(e)), err=True)
        if json_out and isinstance(e, TaskFailed):
            typer.echo(json.dumps({**e.summary, "error": str(e)}))
        if debug:
            raise
        raise typer.Exit(e.exit_code) from None
    except KeyboardInterrupt:
        typer.echo("interrupted: nothing half-written was left behind.", err=True)
        raise typer.Exit(130) from None
    except Exception as e:  # a bug, not bad input: say so instead of hiding it
        if debug:
            raise
        typer.echo(
            _paragraph(
                "internal error: ",
                f"{type(e).__name__}: {e}. This is a bug in vismem; rerun with --debug "
                "for the traceback and report it.",
            ),
            err=True,
        )
        raise typer.Exit(3) from None
    if json_out:
        typer.echo(json.dumps(summary))
        return
    for key, value in summary.items():
        if key not in ("stage", result_key):
            logger.info("%s: %s", key, value)
    if result_key and result_key in summary:
        typer.echo(summary[result_key])
