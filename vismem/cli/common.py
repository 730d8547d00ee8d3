"""What every vismem command shares: its options, logging, and error → exit-code mapping.

Each shared option is declared once here; a command module declares only its own options and
gets the shared ones through :func:`stage_command`.

Exit codes: 0 success; 1 the task itself failed (:class:`TaskFailed`); 2 bad
input (:class:`BadInput`, usage errors); 3 an internal error (a bug: rerun with
``--debug`` for the traceback and report it).
"""

from __future__ import annotations

import inspect
import json
import logging
import shlex
import sys
import textwrap
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from vismem import artefacts, progress
from vismem.errors import BadInput, TaskFailed, VismemError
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
ImagesOpt = Annotated[
    Path | None,
    typer.Option(
        "--images",
        help="Folder of real images (png, jpg, tif, bmp, webp; colour, grey or 16-bit), "
        "sorted by name; names are file stems.",
        file_okay=False,
    ),
]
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


@dataclass(frozen=True)
class Common:
    """The shared options' values, handed to a command as its first argument.

    An option the command does not take keeps the default here (None or False).
    """

    workspace: Path
    config: Path | None = None
    images_dir: Path | None = None
    intrinsics: Path | None = None
    fov_deg: float | None = None
    skip_bad: bool = False
    overwrite: bool = False
    json_out: bool = False
    verbose: bool = False
    quiet: bool = False
    debug: bool = False


# The one declaration of each shared option: (name, annotation, default), in the order --help
# lists them; a command's own options go after the first ``_LEADING``.
_SHARED = (
    ("workspace", WorkspaceOpt, inspect.Parameter.empty),
    ("config", ConfigOpt, None),
    ("images_dir", ImagesOpt, None),
    ("intrinsics", IntrinsicsOpt, None),
    ("fov_deg", FovOpt, None),
    ("skip_bad", SkipBadOpt, False),
    ("overwrite", OverwriteOpt, False),
    ("json_out", JsonOpt, False),
    ("verbose", VerboseOpt, False),
    ("quiet", QuietOpt, False),
    ("debug", DebugOpt, False),
)
_LEADING = 2
#: the shared options every command takes; the others are opted into by name
ALWAYS = ("workspace", "overwrite", "json_out", "verbose", "quiet", "debug")
#: a folder of images read from files and their camera (capture-base, build-graph)
IMAGE_OPTIONS = ("images_dir", "intrinsics", "fov_deg", "skip_bad")


def refuse_image_options(common: Common) -> None:
    """The image-reading options describe the folder of --images: refuse them without it."""
    if common.images_dir is not None:
        return
    if common.intrinsics is not None or common.fov_deg is not None or common.skip_bad:
        raise BadInput("--intrinsics, --fov-deg and --skip-bad go with --images DIR.")


def stage_command(
    *, takes: tuple[str, ...] = (), result_key: str | None = None
) -> Callable[[Callable[..., dict]], Callable[..., None]]:
    """Turn ``fn(common, **own_options) -> summary`` into a typer command.

    The command's parameters are ``fn``'s own (all but the first) plus the shared options
    of :data:`ALWAYS` and ``takes``, declared once in :data:`_SHARED`; its body runs ``fn``
    under :func:`execute`. typer calls a command with keyword arguments only, so the
    merged signature needs no positional order.
    """
    unknown = set(takes) - {name for name, _, _ in _SHARED}
    if unknown:
        raise ValueError(f"not shared options: {sorted(unknown)}")
    wanted = set(ALWAYS) | set(takes)
    shared = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=ann, default=default)
        for name, ann, default in _SHARED
        if name in wanted
    ]

    def decorate(fn: Callable[..., dict]) -> Callable[..., None]:
        own = list(inspect.signature(fn, eval_str=True).parameters.values())[1:]
        clash = {p.name for p in own} & {p.name for p in shared}
        if clash:
            raise ValueError(f"{fn.__module__} redeclares shared options {sorted(clash)}")
        own = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own]
        lead = sum(1 for name, _, _ in _SHARED[:_LEADING] if name in wanted)

        def command(**kwargs) -> None:
            common = Common(**{p.name: kwargs.pop(p.name) for p in shared})
            execute(
                lambda: fn(common, **kwargs),
                json_out=common.json_out,
                verbose=common.verbose,
                quiet=common.quiet,
                debug=common.debug,
                result_key=result_key,
            )

        command.__signature__ = inspect.Signature([*shared[:lead], *own, *shared[lead:]])
        command.__doc__ = fn.__doc__
        command.__module__ = fn.__module__
        command.__qualname__ = command.__name__ = fn.__name__
        return command

    return decorate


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
