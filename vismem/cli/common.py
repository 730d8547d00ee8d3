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
import math
import shlex
import signal
import sys
import textwrap
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from vismem import artefacts, progress
from vismem.errors import BadInput
from vismem.log import logger


def workspace_path(value: str | Path) -> Path:
    """``-w``: an empty string would silently be the current folder."""
    if isinstance(value, Path):
        return value
    if not value.strip():
        raise typer.BadParameter("an empty path is not a workspace; give a folder name.")
    return Path(value)


WorkspaceOpt = Annotated[
    Path,
    typer.Option(
        "--workspace",
        "-w",
        help="Workspace folder holding the artefacts (created if missing).",
        parser=workspace_path,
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


#: a message is one paragraph: at most this many characters (a value shown in it is a hint)
MAX_MESSAGE = 1500


def _paragraph(prefix: str, message: str) -> str:
    message = " ".join(message.split())
    if len(message) > MAX_MESSAGE:
        message = message[: MAX_MESSAGE - 3] + "..."
    return textwrap.fill(
        f"{prefix}{message}", width=100, break_long_words=False, break_on_hyphens=False
    )


class Terminated(BaseException):
    """SIGTERM, turned into an exception so that it unwinds like Ctrl-C: temporary files are
    removed and the previous artefacts stay in place."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _context():
    """The running command's click context (typer 0.29 vendors click as typer._click)."""
    try:
        from typer._click.globals import get_current_context
    except ImportError:
        from click import get_current_context
    return get_current_context(silent=True)


def _stage_name() -> str:
    ctx = _context()
    return ctx.info_name if ctx is not None and ctx.info_name else "vismem"


def _check_finite_options() -> None:
    """A NaN or an infinity given for a number on the command line passes typer's range
    checks (every comparison with NaN is false) and poisons the results: refuse it."""
    from vismem.errors import BadInput

    ctx = _context()
    if ctx is None:
        return
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if isinstance(value, float) and not math.isfinite(value):
            flag = param.opts[0] if param.opts else param.name
            raise BadInput(f"{flag} {value}: expected a finite number.")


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
    summary is logged on stderr. On failure, ``--json`` prints
    ``{"stage": ..., "error": {"code": N, "message": ...}}`` (a failed task adds its summary).
    What is a bug and what is not is decided by :func:`vismem.failures.classify`.
    """
    from vismem.imageio import printable

    _setup_logging(verbose, quiet)

    # stored as text in every artefact: an argument that is not UTF-8 is shown escaped
    artefacts.command_line = printable(shlex.join(["vismem", *sys.argv[1:]]))
    progress.set_enabled(not (json_out or quiet))
    stage = _stage_name()
    # a file-size limit (ulimit -f) kills the process by default; ignored, the write fails
    # with EFBIG and is reported like a full disk. Restored afterwards: a caller running
    # commands in-process (tests, notebooks) keeps its own handlers
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum, handler in ((signal.SIGXFSZ, signal.SIG_IGN), (signal.SIGTERM, _on_sigterm)):
            previous[signum] = signal.signal(signum, handler)
    try:
        _run_stage(work, stage, json_out, debug, result_key)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _run_stage(work, stage: str, json_out: bool, debug: bool, result_key: str | None) -> None:
    from vismem.failures import classify

    def fail(code: int, message: str, extra: dict | None = None) -> None:
        typer.echo(_paragraph("error: " if code != 3 else "internal error: ", message), err=True)
        if json_out:
            error = {"code": code, "message": " ".join(message.split())[:MAX_MESSAGE]}
            typer.echo(json.dumps({**(extra or {}), "stage": stage, "error": error}))

    try:
        _check_finite_options()
        summary = work()
    except KeyboardInterrupt:
        typer.echo("interrupted: nothing half-written was left behind.", err=True)
        raise typer.Exit(130) from None
    except Terminated:
        typer.echo("terminated: nothing half-written was left behind.", err=True)
        raise typer.Exit(143) from None
    except Exception as e:
        known = classify(e)
        if debug:
            raise
        if known is None:  # a bug, not bad input: say so instead of hiding it
            fail(
                3,
                f"{type(e).__name__}: {e}. This is a bug in vismem; rerun with --debug for the "
                "traceback and report it.",
            )
            raise typer.Exit(3) from None
        fail(known.exit_code, str(known), getattr(known, "summary", None))
        raise typer.Exit(known.exit_code) from None
    if json_out:
        typer.echo(json.dumps(summary))
        return
    for key, value in summary.items():
        if key not in ("stage", result_key):
            logger.info("%s: %s", key, value)
    if result_key and result_key in summary:
        typer.echo(summary[result_key])
