"""The ``vismem`` command: one subcommand per pipeline stage (one module each)."""

from __future__ import annotations

import importlib

import typer

from vismem import __version__

app = typer.Typer(
    name="vismem",
    help=(
        "Robot motion control from a visual memory (Remazeilles, Chaumette, Gros, ICRA 2004): "
        "build an image graph from a base of views, extract an image path between an initial "
        "and a desired image, and servo a camera along it. Each stage reads and writes HDF5 "
        "artefacts in a workspace folder."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

#: (subcommand, module defining ``command``), in pipeline order
COMMANDS = [
    ("capture-base", "vismem.cli.capture_base"),
    ("build-graph", "vismem.cli.build_graph"),
    ("index", "vismem.cli.index"),
    ("plan-path", "vismem.cli.plan_path"),
    ("servo-sim", "vismem.cli.servo_sim"),
    ("report", "vismem.cli.report"),
]

for _name, _module in COMMANDS:
    try:
        _mod = importlib.import_module(_module)
    except ModuleNotFoundError as _e:  # a stage not written yet
        if _e.name != _module:
            raise
        continue
    app.command(_name, help=_mod.__doc__, no_args_is_help=True)(_mod.command)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"vismem {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    pass


def main() -> None:
    import sys

    try:
        app()
    except SystemExit as e:
        # a usage error found by the option parser (a missing option, a bad value) exits from
        # inside click's handler: under --json, print the failure object there too
        usage = e.__context__
        if "--json" in sys.argv[1:] and e.code == 2 and hasattr(usage, "format_message"):
            import json

            ctx = getattr(usage, "ctx", None)
            stage = getattr(ctx, "info_name", None) or "vismem"
            message = " ".join(str(usage.format_message()).split())
            print(json.dumps({"stage": stage, "error": {"code": 2, "message": message}}))
        raise
